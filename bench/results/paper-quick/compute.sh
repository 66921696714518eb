#!/usr/bin/env bash
# The compute behind these files (issues 18 and 20) on one 2-core machine, in this order: paper
# runs of seeds 0-1; their maze branches (their stage snapshots live only on the machine that
# ran them); then two lanes, each one core: (A) seed 2, its frozen branch, seed 4, its frozen
# branch; (B) seed 3, its frozen branch, the comparison's scratch:3 runs of seeds 0-2.
# Every step is an lsf command that resumes from its checkpoint or skips a finished run, so this
# script is idempotent: rerun it at the start of every session (it stops with the session).
# Everything runs from a fixed checkout and its venv (d2566e8 for these files; CODE), whose
# workers no refactor reaches. start.sh beside this one makes that checkout on a new machine
# and starts this script from it, niced, in the background (bash start.sh).
# The finished files come into the repository with collect.sh beside this one.
set -u
RUNS=${RUNS:-$HOME/lsf-runs}
CODE=${CODE:-$RUNS/code}
cd "$CODE" || exit 1
LSF=.venv/bin/lsf
P=$RUNS/paper-quick
B=$P/branches
C=$RUNS/compare-crawl-quick
BSEED=100   # the one branch seed (all modes of a source differ in nothing but the mode)
mkdir -p "$B" "$C"

stamp() { echo "[$(date -u +%FT%TZ)] $*"; }

paper() {  # paper runs of the given seeds (comma list), one process per seed up to $2
  "$LSF" reproduce --seeds "$1" --step-function quick --preset paper --jobs "$2" \
    --out "$P" --figures "$P/figures-$3" >> "$P/reproduce-$3.log" 2>&1
}

branch() {  # branch SEED MODE: 500 maze episodes from maze-sSEED's snapshot at 3500
  local seed=$1 mode=$2 out=$B/maze-s$1-b3500-$2.h5
  if [ -e "$out" ] || [ -e "$out.ckpt" ]; then
    "$LSF" run maze --resume --out "$out" --seed "$BSEED" --step-function quick \
      --maze-primitives "$mode"
  else
    "$LSF" run maze --branch "$P/maze-s$seed.h5" --from-episode 3500 --seed "$BSEED" \
      --maze-primitives "$mode" --out "$out"
  fi >> "$B/maze-s$seed-b3500-$mode.log" 2>&1
}

scratch() {  # the comparison's scratch:3 crawl runs (lsf compare skips finished ones)
  "$LSF" compare crawl --agents scratch:3 --seeds "$1" --episodes 1000 --step-function quick \
    --jobs 1 --out "$C" >> "$C/compare-s$1.log" 2>&1
}

stamp "pipeline from $(git rev-parse --short HEAD)"
paper 0,1 2 s01 || exit $?
stamp "paper runs 0-1 complete; branches"
export -f branch stamp; export LSF P B BSEED
printf '%s\n' "0 learning" "1 learning" "0 frozen" "1 frozen" "0 fixed" "1 fixed" \
  "0 reselect" "1 reselect" | xargs -P 2 -L 1 bash -c 'branch "$0" "$1" || exit 255' \
  || exit $?
stamp "branches of 0-1 complete; lanes"
( paper 2 1 s2 && branch 2 frozen && paper 4 1 s4 && branch 4 frozen ) &
( paper 3 1 s3 && branch 3 frozen && scratch 0 && scratch 1 && scratch 2 ) &
wait
stamp "all complete"
