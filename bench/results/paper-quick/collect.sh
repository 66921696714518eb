#!/usr/bin/env bash
# Copy every complete paper run and branch (never a checkpoint) into REPO/bench/results/paper-quick/
# with its `lsf bench maze` JSON and PNG, and print what it added: commit those by hand.
# usage: collect.sh [REPO]   (default /work/main; uses REPO's own lsf, which only reads)
set -u
RUNS=${RUNS:-$HOME/lsf-runs}
REPO=${1:-/work/main}
PY=$REPO/.venv/bin/python
LSF=$REPO/.venv/bin/lsf
D=$REPO/bench/results/paper-quick
mkdir -p "$D"
for f in "$RUNS"/paper-quick/maze-s?.h5 "$RUNS"/paper-quick/branches/*.h5; do
  [ -e "$f" ] || continue
  name=$(basename "$f" .h5)
  [ -e "$D/$name.h5" ] && continue
  status=$(cd "$REPO" && "$PY" -c "import sys; from experiments.run.status import run_status
print(run_status(sys.argv[1]))" "$f")
  case $status in complete*) ;; *) echo "$name: $status"; continue ;; esac
  cp "$f" "$D/$name.h5"
  (cd "$REPO" && "$LSF" bench maze "$D/$name.h5" --json --out "$D/$name.json" > /dev/null) \
    && echo "added $D/$name.h5 .json .png"
done
