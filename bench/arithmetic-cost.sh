#!/usr/bin/env bash
# What the pinned arithmetic (lsf/arithmetic.py) costs on this machine: `lsf bench episode`
# (QuickStep, compiled loop, its three fixed-seed episodes) PAIRS times pinned and PAIRS times
# with LSF_ARITHMETIC=native (OPENBLAS_CORETYPE unset), interleaved, the order swapped every
# pair (the host is noisy); each JSON's meta.arithmetic says which kernels it ran. Writes OUT:
# per episode the fastest learner and CPU seconds of each and their ratio, native over pinned,
# with the returns.
# Meaningful on an AVX-512 machine only: elsewhere pinned and native are the same kernels.
# usage: bench/arithmetic-cost.sh [PAIRS] [OUT]   (default 8, bench/results/arithmetic-cost.json)
set -eu
PAIRS=${1:-8}
OUT=${2:-bench/results/arithmetic-cost.json}
REPO=$(cd "$(dirname "$0")/.." && pwd)
LSF=$REPO/.venv/bin/lsf
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
one() {  # one MODE I: one lsf bench episode, pinned (MODE pinned) or native: the kernels the
  # libraries pick by themselves (a pinning the environment sets, as some hosts do, removed)
  local env=()
  [ "$1" = native ] && env=(-u OPENBLAS_CORETYPE -u NPY_DISABLE_CPU_FEATURES LSF_ARITHMETIC=native)
  env "${env[@]}" "$LSF" bench episode --step-function quick --loop c --json \
    --out "$TMP/$1-$2.json" > /dev/null 2> "$TMP/$1-$2.log" || { cat "$TMP/$1-$2.log"; exit 1; }
}
for i in $(seq 1 "$PAIRS"); do
  if [ $((i % 2)) = 1 ]; then one pinned "$i"; one native "$i"
  else one native "$i"; one pinned "$i"; fi
done
"$REPO/.venv/bin/python" - "$TMP" "$OUT" "$PAIRS" <<'EOF'
import json, sys
from pathlib import Path
tmp, out, pairs = Path(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3])
runs = {m: [json.loads((tmp / f"{m}-{i}.json").read_text()) for i in range(1, pairs + 1)]
        for m in ("pinned", "native")}
episodes = {}
for name in [e["name"] for e in runs["pinned"][0]["episodes"]]:
    rec = {}
    for m, rs in runs.items():
        es = [e for r in rs for e in r["episodes"] if e["name"] == name]
        rec[m] = {"learner_s_min": min(e["seconds"]["learner"] for e in es),
                  "cpu_s_min": min(e["cpu_s"] for e in es),
                  "returns": sorted({e["return"] for e in es})}
    rec["native_over_pinned"] = {
        k: rec["native"][f"{k}_s_min"] / rec["pinned"][f"{k}_s_min"] for k in ("learner", "cpu")}
    episodes[name] = rec
res = {"about": "lsf bench episode --step-function quick --loop c, pinned and "
                "LSF_ARITHMETIC=native interleaved; fastest of each (bench/arithmetic-cost.sh)",
       "pairs": pairs, "episodes": episodes,
       "arithmetic": {m: rs[0]["meta"]["arithmetic"] for m, rs in runs.items()},
       "meta": {k: v for k, v in runs["pinned"][0]["meta"].items() if k != "arithmetic"}}
out.write_text(json.dumps(res, indent=1) + "\n")
for name, rec in episodes.items():
    r = rec["native_over_pinned"]
    print(f"{name:20s} native/pinned: learner {r['learner']:.3f}, CPU {r['cpu']:.3f}")
print(f"results written to {out}")
EOF
