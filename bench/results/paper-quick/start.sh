#!/usr/bin/env bash
# Start (or resume) the whole compute of compute.sh in the background, at the start of a session:
# makes RUNS/code, a checkout of REPO at the runs' fixed commit with its own venv, RUNS/code-clamp
# (the same commit and one patch: the clamp branches' --duration-range) and RUNS/code-mixed (the
# mixed-schedule runs' commit), if they are not there (a new machine), then runs compute.sh from
# RUNS/code, niced, logging to RUNS/pipeline.log. Does nothing if the pipeline is already
# running. Each run resumes from its checkpoint; on a new machine the finished ones come back
# from REPO and are skipped, the others start from scratch (deterministic: the same run).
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
checkout() {  # DIR BRANCH COMMIT [PATCH]: a clone of REPO at COMMIT (+ PATCH) with its venv
  local dir=$1 log=$RUNS/setup-$(basename "$1").log
  [ -x "$dir/.venv/bin/lsf" ] && return
  [ -d "$dir" ] || git clone -q "$REPO" "$dir"
  (cd "$dir" && git checkout -q -B "$2" "$3" && { [ -z "${4:-}" ] || git am -q "$4"; } \
    && make setup > "$log" 2>&1)
  echo "made $dir at $(cd "$dir" && git rev-parse --short HEAD) (set-up log: $log)"
}
checkout "$CODE" paper-runs "$COMMIT"
checkout "$CLAMP" clamp-runs "$COMMIT" "$REPO/bench/results/paper-quick/duration-range-d2566e8.patch"
checkout "$MIXED" mixed-runs "$MIXED_COMMIT"
# on a new machine, the finished runs and branches come back from REPO (collect.sh put them
# there): each lsf command of compute.sh then skips its finished run rather than redo it
P=$RUNS/paper-quick
mkdir -p "$P/branches" "$RUNS/compare-crawl-quick"
for f in "$REPO"/bench/results/paper-quick/maze-s*.h5 \
    "$REPO"/bench/results/compare-crawl-quick/crawl-scratch-3dof-s?.h5; do
  [ -e "$f" ] || continue
  case $(basename "$f") in
    *-b3500-*) to=$P/branches ;; crawl-*) to=$RUNS/compare-crawl-quick ;; *) to=$P ;;
  esac
  [ -e "$to/$(basename "$f")" ] || [ -e "$to/$(basename "$f").ckpt" ] \
    || { cp "$f" "$to/" && echo "restored $to/$(basename "$f") from $REPO"; }
done
# the script itself from REPO, copied once: a running bash script must not change under it
cp "$REPO/bench/results/paper-quick/compute.sh" "$RUNS/pipeline.sh"
cd "$RUNS"
RUNS=$RUNS CODE=$CODE nohup nice -n 10 bash "$RUNS/pipeline.sh" >> "$RUNS/pipeline.log" 2>&1 &
echo "started the pipeline (pid $!): tail $RUNS/pipeline.log, $RUNS/paper-quick/maze-s*.log"
