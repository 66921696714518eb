#!/usr/bin/env bash
# Start (or resume) the whole compute of compute.sh in the background, at the start of a session:
# makes RUNS/code, a checkout of REPO at the runs' fixed commit with its own venv, RUNS/code-clamp
# (the same commit and one patch: the clamp branches' --duration-range) and RUNS/code-mixed (the
# mixed-schedule runs' commit), if they are not there (a new machine), then runs compute.sh from
# RUNS/code, niced, logging to RUNS/pipeline.log. Does nothing if the pipeline is already running. Each run resumes from its checkpoint (or, on a new
# machine, starts from scratch: the runs are deterministic, so a restart is the same run).
# usage: start.sh [REPO]   (default /work/main; RUNS default ~/lsf-runs)
set -eu
RUNS=${RUNS:-$HOME/lsf-runs}
REPO=${1:-/work/main}
COMMIT=d2566e8  # the issues' runs' code: every file here names it (the mixed runs: theirs)
CODE=$RUNS/code
CLAMP=$RUNS/code-clamp  # d2566e8 + duration-range-d2566e8.patch: the clamp branches' code
MIXED_COMMIT=32c2bcb  # the mixed-schedule runs' code (the paper's remedy, after the issues' runs)
MIXED=$RUNS/code-mixed
if pgrep -f "$RUNS/pipeline.sh|$CODE/.venv/bin/|$CLAMP/.venv/bin/|$MIXED/.venv/bin/" > /dev/null; then
  echo "the pipeline or one of its runs is running already (tail $RUNS/pipeline.log)"; exit 0
fi
mkdir -p "$RUNS"
if [ ! -x "$CODE/.venv/bin/lsf" ]; then
  [ -d "$CODE" ] || git clone -q "$REPO" "$CODE"
  (cd "$CODE" && git checkout -q -B paper-runs "$COMMIT" && make setup > "$RUNS/setup.log" 2>&1)
  echo "made $CODE at $(cd "$CODE" && git rev-parse --short HEAD) (set-up log: $RUNS/setup.log)"
fi
if [ ! -x "$CLAMP/.venv/bin/lsf" ]; then
  [ -d "$CLAMP" ] || git clone -q "$REPO" "$CLAMP"
  (cd "$CLAMP" && git checkout -q -B clamp-runs "$COMMIT" \
    && git am -q "$REPO/bench/results/paper-quick/duration-range-d2566e8.patch" \
    && make setup > "$RUNS/setup-clamp.log" 2>&1)
  echo "made $CLAMP at $(cd "$CLAMP" && git rev-parse --short HEAD) (set-up log: $RUNS/setup-clamp.log)"
fi
if [ ! -x "$MIXED/.venv/bin/lsf" ]; then
  [ -d "$MIXED" ] || git clone -q "$REPO" "$MIXED"
  (cd "$MIXED" && git checkout -q -B mixed-runs "$MIXED_COMMIT" \
    && make setup > "$RUNS/setup-mixed.log" 2>&1)
  echo "made $MIXED at $(cd "$MIXED" && git rev-parse --short HEAD) (set-up log: $RUNS/setup-mixed.log)"
fi
# the script itself from REPO, copied once: a running bash script must not change under it
cp "$REPO/bench/results/paper-quick/compute.sh" "$RUNS/pipeline.sh"
cd "$RUNS"
RUNS=$RUNS CODE=$CODE nohup nice -n 10 bash "$RUNS/pipeline.sh" >> "$RUNS/pipeline.log" 2>&1 &
echo "started the pipeline (pid $!): tail $RUNS/pipeline.log, $RUNS/paper-quick/maze-s*.log"
