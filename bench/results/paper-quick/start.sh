#!/usr/bin/env bash
# Start (or resume) the whole compute of compute.sh in the background, at the start of a session:
# makes RUNS/code, a checkout of REPO at the runs' fixed commit with its own venv, if it is not
# there (a new machine), then runs compute.sh from it, niced, logging to RUNS/pipeline.log. Does
# nothing if the pipeline is already running. Each run resumes from its checkpoint (or, on a new
# machine, starts from scratch: the runs are deterministic, so a restart is the same run).
# usage: start.sh [REPO]   (default /work/main; RUNS default ~/lsf-runs)
set -eu
RUNS=${RUNS:-$HOME/lsf-runs}
REPO=${1:-/work/main}
COMMIT=d2566e8  # the runs' code: every file here names it
CODE=$RUNS/code
if pgrep -f "$RUNS/pipeline.sh|$CODE/.venv/bin/" > /dev/null; then
  echo "the pipeline or one of its runs is running already (tail $RUNS/pipeline.log)"; exit 0
fi
mkdir -p "$RUNS"
if [ ! -x "$CODE/.venv/bin/lsf" ]; then
  [ -d "$CODE" ] || git clone -q "$REPO" "$CODE"
  (cd "$CODE" && git checkout -q -B paper-runs "$COMMIT" && make setup > "$RUNS/setup.log" 2>&1)
  echo "made $CODE at $(cd "$CODE" && git rev-parse --short HEAD) (set-up log: $RUNS/setup.log)"
fi
# the script itself from REPO, copied once: a running bash script must not change under it
cp "$REPO/bench/results/paper-quick/compute.sh" "$RUNS/pipeline.sh"
cd "$RUNS"
RUNS=$RUNS CODE=$CODE nohup nice -n 10 bash "$RUNS/pipeline.sh" >> "$RUNS/pipeline.log" 2>&1 &
echo "started the pipeline (pid $!): tail $RUNS/pipeline.log, $RUNS/paper-quick/maze-s*.log"
