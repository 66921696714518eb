#!/usr/bin/env bash
# Copy every complete paper run and branch (never a checkpoint; tables compressed) into REPO/bench/results/paper-quick/
# with its `lsf bench maze` JSON and PNG, and every complete scratch:3 crawl run of the comparison
# into REPO/bench/results/compare-crawl-quick/, and print what it added: commit those by hand;
# then finish.sh beside this one makes the results that need them all.
# usage: collect.sh [REPO]   (default /work/main; uses REPO's own lsf, which only reads)
set -u
RUNS=${RUNS:-$HOME/lsf-runs}
REPO=${1:-/work/main}
PY=$REPO/.venv/bin/python
LSF=$REPO/.venv/bin/lsf
D=$REPO/bench/results/paper-quick
C=$REPO/bench/results/compare-crawl-quick
mkdir -p "$D" "$C"

status() {  # "complete ..." for a finished run file, else what it is
  (cd "$REPO" && "$PY" -c "import sys; from experiments.run.status import run_status
print(run_status(sys.argv[1]))" "$1")
}

archive() {  # SRC DST: the run file with its tables compressed, values unchanged
  # (experiments.run.runfile.archive: the repository keeps no file over 5 MB)
  (cd "$REPO" && "$PY" -c "import sys; from pathlib import Path
from experiments.run.runfile.archive import archive_copy
archive_copy(Path(sys.argv[1]), Path(sys.argv[2]))" "$1" "$2")
}

for f in "$RUNS"/paper-quick/maze-s?.h5 "$RUNS"/paper-quick/maze-s?-mixed.h5 \
    "$RUNS"/paper-quick/branches/*.h5; do
  [ -e "$f" ] || continue
  name=$(basename "$f" .h5)
  [ -e "$D/$name.h5" ] && continue
  status=$(status "$f")
  case $status in complete*) ;; *) echo "$name: $status"; continue ;; esac
  archive "$f" "$D/$name.h5" || continue
  # paths relative to REPO: the JSON names its run file as the repository holds it
  (cd "$REPO" && "$LSF" bench maze "bench/results/paper-quick/$name.h5" --json \
    --out "bench/results/paper-quick/$name.json" > /dev/null) \
    && echo "added $D/$name.h5 .json .png"
done
for f in "$RUNS"/compare-crawl-quick/crawl-scratch-3dof-s?.h5; do
  [ -e "$f" ] || continue
  name=$(basename "$f")
  [ -e "$C/$name" ] && continue
  status=$(status "$f")
  case $status in complete*) archive "$f" "$C/$name" && echo "added $C/$name" ;;
    *) echo "$name: $status" ;; esac
done
