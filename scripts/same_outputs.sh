#!/usr/bin/env bash
# Does a change of the code change any result? Runs the same smoke pipeline with the code of
# REF (a commit, in a temporary git worktree) and with the working tree, then compares every
# output file (scripts/compare_outputs.py): two recordings, an ACT, a privileged and an encoder
# + cached-map training, and four evaluations (three policies and the operator).
#
#   bash scripts/same_outputs.sh REF [OUT]     # OUT: where both outputs go (default: runs/same_outputs)
#
# About 4 min per side on 2 cores. Exits 1 if any output differs.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
REF=${1:?usage: bash scripts/same_outputs.sh REF [OUT]}
OUT=${2:-runs/same_outputs}
PY="$PWD/.venv/bin/python"
[[ -x $PY ]] || { echo "no .venv: run bash scripts/bootstrap.sh env first" >&2; exit 2; }
git rev-parse --verify -q "$REF^{commit}" >/dev/null || { echo "$REF is not a commit of this repository" >&2; exit 2; }
OUT=$(mkdir -p "$OUT" && cd "$OUT" && pwd)
export MUJOCO_GL=${MUJOCO_GL:-egl} UAF_SCALE=smoke PYTHONHASHSEED=0

pipeline() {  # CODE_DIR OUT_DIR: the smoke pipeline with the package of CODE_DIR
  local code=$1 out=$2
  rm -rf "$out"; mkdir -p "$out"
  (
    cd "$code"
    export PYTHONPATH="$code"
    u() { "$PY" -m uaf_mini.cli "$@" >>"$out/run.log" 2>&1; }
    u record --task cube_in_box --root "$out/ds" --episodes 2
    u record --task sort_cans --root "$out/dsc" --episodes 1
    u train --policy A --dataset "$out/ds" --out "$out/A" --steps 4 --batch-size 4 --threads 1 --no-progress
    u train --policy privileged --dataset "$out/ds" --out "$out/priv" --steps 4 --no-progress
    u encoder --dataset "$out/ds" --out "$out/enc" --steps 3 --batch-size 4 --no-progress
    u train --policy WA-P --dataset "$out/ds" --encoder "$out/enc" --out "$out/WAPe" --steps 4 --batch-size 4 \
      --threads 1 --no-progress
    u eval --checkpoint "$out/A/final" --task cube_in_box --out "$out/eval_A" --trials 3 --batch 2 --no-progress
    u eval --checkpoint expert --task cube_in_box --out "$out/eval_X" --trials 2 --batch 2 --no-progress
    u eval --checkpoint "$out/priv/final" --task cube_in_box --out "$out/eval_P" --trials 2 --batch 2 --no-progress
    u eval --checkpoint "$out/WAPe/final" --task cube_in_box --out "$out/eval_W" --trials 2 --batch 2 --no-progress
  )
  rm -f "$out/run.log.tmp"
}

WT=$(mktemp -d "${TMPDIR:-/tmp}/uaf-ref.XXXXXX")
trap 'git worktree remove --force "$WT" >/dev/null 2>&1 || true' EXIT
git worktree add -q --detach "$WT" "$REF"
echo "[same_outputs] $REF"; pipeline "$WT" "$OUT/old"
echo "[same_outputs] working tree"; pipeline "$PWD" "$OUT/new"
mv "$OUT/old/run.log" "$OUT/old.log"; mv "$OUT/new/run.log" "$OUT/new.log"
"$PY" scripts/compare_outputs.py "$OUT/old" "$OUT/new"
