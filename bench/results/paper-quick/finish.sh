#!/usr/bin/env bash
# The results of issues 18 and 20 from the files collect.sh brought in, each by the one command
# the issues ask for (run from any directory; uses REPO's own lsf, which only reads the runs):
#   summary.json/.md/.png  lsf bench summary over every run and branch here (the clamp branches
#                          and the mixed-schedule runs counted apart: their variant names them);
#   cost.json              lsf bench cost over the five runs (CPU-hours per stage);
#   docs/figures/paper-quick/fig4-6  lsf plot of the five runs (titles say QuickStep);
#   bench/results/compare-crawl-quick.json/.md/.png  lsf compare crawl: fusion from these runs'
#                          crawl stages, scratch:3 from the run files collected in
#                          bench/results/compare-crawl-quick/.
# A step whose files are not all here yet is skipped, and says which are missing.
# usage: finish.sh [REPO]   (default /work/main; LSF=echo prints the commands only); then read the outputs, write what they show.
set -u
REPO=${1:-/work/main}
LSF=${LSF:-$REPO/.venv/bin/lsf}  # LSF=echo shows the commands
D=bench/results/paper-quick
C=bench/results/compare-crawl-quick
cd "$REPO" || exit 1

run() {  # print a command, then run it (its own output is in the files it writes)
  echo "+ $*"
  "$@" > /dev/null
}

missing() {  # the files of "$@" that are not here
  local f out=""
  for f in "$@"; do [ -e "$f" ] || out="$out $(basename "$f")"; done
  echo "$out"
}

runs=() branches=()
for s in 0 1 2 3 4; do runs+=("$D/maze-s$s.h5"); done
for s in 0 1; do for m in learning frozen fixed reselect; do
  branches+=("$D/maze-s$s-b3500-$m.h5"); done; done
for s in 2 3 4; do branches+=("$D/maze-s$s-b3500-frozen.h5"); done

apart=()  # counted apart from the modes, if here: compute.sh's clamp branches and mixed runs
for f in "$D"/maze-s?-b3500-learning-d*.h5 "$D"/maze-s?-mixed.h5; do
  [ -e "$f" ] && apart+=("$f"); done

lack=$(missing "${runs[@]}" "${branches[@]}")
if [ -z "$lack" ]; then
  run "$LSF" bench summary "${runs[@]}" "${branches[@]}" "${apart[@]}" --out "$D/summary.json" \
    && echo "made $D/summary.json .md .png .pdf"
else
  echo "summary: waiting for$lack"
fi

lack=$(missing "${runs[@]}")
if [ -z "$lack" ]; then
  run "$LSF" bench cost "${runs[@]}" --json --out "$D/cost.json" && echo "made $D/cost.json"
  run "$LSF" plot "${runs[@]}" --fig 4 --fig 5 --fig 6 --out docs/figures/paper-quick \
    && echo "made docs/figures/paper-quick/fig4-6 (.png .pdf)"
else
  echo "cost and Figs. 4-6: waiting for$lack"
fi

scratch=()
for s in 0 1 2; do scratch+=("$C/crawl-scratch-3dof-s$s.h5"); done
lack=$(missing "${runs[@]:0:3}" "${scratch[@]}")
if [ -z "$lack" ]; then
  # lsf compare skips the finished scratch runs there and writes its tables beside them
  run "$LSF" compare crawl --agents fusion,scratch:3 --seeds 0-2 --episodes 1000 \
    --step-function quick --fusion-from "$D/maze-s?.h5" --out "$C" \
    && for e in json md png pdf; do mv "$C/compare.$e" "$C.$e"; done \
    && echo "made $C.json .md .png .pdf"
else
  echo "comparison: waiting for$lack"
fi
