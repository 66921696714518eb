#!/usr/bin/env bash
# The compute behind these files (issues 18 and 20) on one 2-core machine, as two lanes of one
# core each, in this order: (A) the paper run of seed 0, its four maze branches (its stage
# snapshot lives only on the machine that ran it) and its clamp branch (learning, durations
# clamped to 0.2-8 s), seed 2, its frozen branch, the comparison's scratch:3 runs of seeds 0 and
# 2, seed 4, its frozen branch; (B) seed 1, its four branches and its clamp branch, the
# comparison's scratch:3 run of seed 1, seed 3, its frozen branch. Then, beyond the issues, the
# paper's remedy: seed 0 (A) and seed 1 (B) with the mixed schedule. A lane goes on when its own
# run is done, so neither core waits for the other's run (seed 1's maze episodes run to the 60 s
# time-out, seed 0's end sooner). The scratch runs (~2 h each) come before seeds 3 and 4 (~6 h
# each): since 2026-12-24 the machine has been replaced between sessions (180 min), which loses
# a run that has not finished; a scratch run finishes within one session, a paper run needs the
# machine to stay for two or three.
# Every step is an lsf command that resumes from its checkpoint or skips a finished run, so this
# script is idempotent: rerun it at the start of every session (it stops with the session).
# Everything runs from a fixed checkout and its venv (d2566e8 for these files; CODE), whose
# workers no refactor reaches. start.sh beside this one makes that checkout on a new machine
# and starts this script from it, niced, in the background (bash start.sh).
# The finished files come into the repository with collect.sh beside this one.
set -u
RUNS=${RUNS:-$HOME/lsf-runs}
CODE=${CODE:-$RUNS/code}
CLAMP=${CLAMP:-$RUNS/code-clamp}
MIXED=${MIXED:-$RUNS/code-mixed}
cd "$CODE" || exit 1
LSF=.venv/bin/lsf
P=$RUNS/paper-quick
B=$P/branches
C=$RUNS/compare-crawl-quick
BSEED=100   # the one branch seed (all modes of a source differ in nothing but the mode)
mkdir -p "$B" "$C"

stamp() { echo "[$(date -u +%FT%TZ)] $*"; }

paper() {  # paper SEED: the paper run of one seed, on one core
  "$LSF" reproduce --seeds "$1" --step-function quick --preset paper --jobs 1 \
    --out "$P" --figures "$P/figures-s$1" >> "$P/reproduce-s$1.log" 2>&1
}

restored() {  # restored FILE: a complete run file without its checkpoint, as start.sh brings
  # back from the repository on a new machine (collect.sh commits no checkpoint); the lsf of
  # d2566e8 and 32c2bcb would restart such a file from episode 0 on --resume, so it is skipped
  [ -e "$1" ] && [ ! -e "$1.ckpt" ] && "$CODE/.venv/bin/python" -c "import sys
from pathlib import Path
from experiments.jobs import episode_rows
saved = episode_rows(Path(sys.argv[1]))
sys.exit(0 if saved and saved[1] == saved[0].get('episodes') else 1)" "$1"
}

branch() {  # branch SEED MODE [SUFFIX OPTION...]: 500 maze episodes from maze-sSEED's snapshot
  # at 3500; with SUFFIX (a clamp branch), from CLAMP, with the lsf options after it
  local seed=$1 mode=$2 name=maze-s$1-b3500-$2${3:-} dir=$CODE
  shift 2
  if [ $# -gt 0 ]; then dir=$CLAMP; shift; fi
  local out=$B/$name.h5
  if restored "$out"; then
    echo "$out: complete (restored from the repository, no checkpoint): nothing to run"
  elif [ -e "$out" ] || [ -e "$out.ckpt" ]; then
    (cd "$dir" && .venv/bin/lsf run maze --resume --out "$out" --seed "$BSEED" \
      --step-function quick --maze-primitives "$mode" "$@")
  else
    (cd "$dir" && .venv/bin/lsf run maze --branch "$P/maze-s$seed.h5" --from-episode 3500 \
      --seed "$BSEED" --maze-primitives "$mode" "$@" --out "$out")
  fi >> "$B/$name.log" 2>&1
}

# clamp SEED: the learning branch of SEED, its durations' clamp 0.2-8 s, not 1-8 s (seed 0's
# turns ran 135-230 deg per execution at the 1 s clamp, against the 45 deg aim); from CLAMP,
# d2566e8 with --duration-range only (duration-range-d2566e8.patch)
clamp() { branch "$1" learning -d0.2-8 --duration-range 0.2,8; }

scratch() {  # the comparison's scratch:3 crawl run of one seed (lsf compare skips a finished
  # one); the two lanes may run two of these at once: each has its own run file and log, and
  # the compare.* tables each writes in C are redone by finish.sh from all three
  "$LSF" compare crawl --agents scratch:3 --seeds "$1" --episodes 1000 --step-function quick \
    --jobs 1 --out "$C" >> "$C/compare-s$1.log" 2>&1
}

# mixed SEED: the paper's remedy (paper §4.3, docs/maze.md §11) after the issues' compute: the
# paper run of SEED again from episode 0 with --primitive-schedule mixed, from MIXED (32c2bcb):
# the same seed and stream, so its rows equal the paper run's up to turn-left's first chained
# episode (1503) and the two differ in the schedule only; resumed from its checkpoint, or started
mixed() {
  if restored "$P/maze-s$1-mixed.h5"; then
    echo "$P/maze-s$1-mixed.h5: complete (restored from the repository): nothing to run"
    return
  fi
  (cd "$MIXED" && .venv/bin/lsf run maze --resume --seed "$1" --step-function quick \
    --preset paper --primitive-schedule mixed --out "$P/maze-s$1-mixed.h5") \
    >> "$P/maze-s$1-mixed.log" 2>&1
}

stamp "pipeline from $(git rev-parse --short HEAD)"
modes() { for m in learning frozen fixed reselect; do branch "$1" "$m" || return; done; }
( paper 0 && modes 0 && clamp 0 && paper 2 && branch 2 frozen && scratch 0 && scratch 2 \
  && paper 4 && branch 4 frozen && stamp "lane A complete" && mixed 0 \
  && stamp "lane A: mixed run of seed 0 complete" ) &
( paper 1 && modes 1 && clamp 1 && scratch 1 && paper 3 && branch 3 frozen \
  && stamp "lane B complete" && mixed 1 && stamp "lane B: mixed run of seed 1 complete" ) &
wait
stamp "pipeline stopped (each lane says above whether it completed)"
