#!/usr/bin/env bash
# The results of the book's chapter "Course-scale results", end to end. Each step
# skips what is already complete under runs/, and each block (a training and
# the evaluations of its checkpoints) skips itself when all of its results are
# committed under data/ with today's simulator fingerprint, so the script can
# be run again after an interruption, or split over several sessions that
# start without runs/ (commit data/course_eval/<task> after each block). Heavy
# jobs run one at a time (they would halve each other on 2 cores).
#
#   bash scripts/course_results.sh              # everything below, about 4.7 h on 2 cores
#   bash scripts/course_results.sh cube_in_box  # one task's results only (about 3 h)
#   bash scripts/course_results.sh sort_cans    # (about 1.7 h)
#   bash scripts/course_results.sh collect      # only copy finished results into data/
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
export UAF_SCALE=course OMP_WAIT_POLICY="${OMP_WAIT_POLICY:-PASSIVE}" MUJOCO_GL="${MUJOCO_GL:-egl}"
# the project's environment (bash scripts/bootstrap.sh env makes it)
[[ -x .venv/bin/uaf ]] && export PATH="$PWD/.venv/bin:$PATH"
command -v uaf >/dev/null || { echo "uaf not found: run bash scripts/bootstrap.sh env first" >&2; exit 1; }

use() {  # task: set the folders of one task
  TASK=$1
  DS=runs/course/$TASK
  TR=runs/course/train/$TASK
  EV=runs/course/eval/$TASK
  OUT=data/course_eval/$TASK
  ENC=runs/course/encoder/$TASK
}
current() {  # name...: every named result is committed under data/ with today's simulator fingerprint
  python scripts/stale_results.py --check "${@/#/$OUT/}"
}
needed() {  # name...: some named result still has to be made. A block (a training and the
  # evaluations of its checkpoints) is skipped when all of its results are committed and current,
  # so a re-make can be split over several sessions that start without runs/ (commit data/ after
  # each block).
  if current "$@" >/dev/null; then echo "[course_results] $TASK: committed and current, skipped: $*"; return 1; fi
}
encoder() {  # the task's frozen encoder and its feature cache (uaf encoder; it resumes)
  [[ -f $ENC/encoder.json && -f $ENC/features/cam_right_active.npy ]] ||
    uaf encoder --dataset "$DS" --out "$ENC" --scale course --no-progress $([[ -d $ENC ]] && echo --resume)
}
record() {  # [extra flags]
  local n; n=$(python -c "from uaf_mini.scale import get_scale; print(get_scale('course').episodes['$TASK'])")
  [[ -f $DS/meta/uaf_episodes.jsonl && $(wc -l <"$DS/meta/uaf_episodes.jsonl") -ge $n ]] ||
    uaf record --task "$TASK" --scale course --root "$DS" $([[ -d $DS ]] && echo --resume) "$@"
}
train() {  # name policy [extra flags]
  local name=$1 p=$2; shift 2
  [[ -f $TR/$name/summary.json ]] || uaf train --policy "$p" --dataset "$DS" --scale course --seed 0 \
    --out "$TR/$name" --no-progress $([[ -d $TR/$name ]] && echo --resume) "$@"
}
evaluate() {  # name checkpoint trials [extra flags]
  local name=$1 ck=$2 n=$3; shift 3
  [[ -f $EV/$name/summary.json ]] || uaf eval --checkpoint "$ck" --task "$TASK" --scale course \
    --trials "$n" --out "$EV/$name" --no-progress "$@"
}
one_policy() {  # name policy trials [train flags]: unless current, train one policy, evaluate its
  # final checkpoint on the evaluation seeds and collect (a block of its own)
  local name=$1 p=$2 n=$3; shift 3
  needed "$name" || return 0
  record
  if [[ " $* " == *" --encoder "* ]]; then encoder; fi
  train "$name" "$p" "$@"
  evaluate "$name" "$TR/$name/final" "$n"
  collect
}
ckpt() {  # run step: the checkpoint folder of a run after that many steps (final/ for its last step)
  local last
  last=$(python -c "import json,sys; print(json.load(open(sys.argv[1]))['steps'])" "$TR/$1/summary.json" \
    2>/dev/null || echo none)
  if [[ $last == "$2" ]]; then echo "$TR/$1/final"; else echo "$TR/$1/checkpoints/$(printf %06d "$2")"; fi
}
manifest_of() {  # summary.json -> manifest.json beside it (command, scale, seeds, code version, machine, ...)
  python - "$1" "$2" <<'EOF'
import json, sys
m = json.load(open(sys.argv[1])).get("manifest")
if m:  # runs made before summaries carried a manifest keep their hand-written manifest.json
    open(sys.argv[2], "w").write(json.dumps(m, indent=1) + "\n")
EOF
}
dataset_manifest() {  # uaf_recording.json -> manifest.json beside the committed dataset metadata
  python - "$1" "$2" <<'EOF'
import json, sys
r = json.load(open(sys.argv[1]))
flags = " --keep-failed" if r.get("keep_failed") else ""
command = r.get("command") or (  # datasets recorded before the command was stored: as this script runs it
    f"uaf record --task {r['task']} --scale {r['scale']} --root runs/{r['scale']}/{r['task']} --seed {r['seed']}"
    + flags)
m = {
    "command": command,
    "scale": r["scale"],
    "seeds": f"episode_seed({r['seed']}, take) = {r['seed']} * 100003 + take",
    "code_version": r.get("uaf_mini_version"),
    "machine": r.get("machine", "not recorded (made before recordings stored their machine)"),
    "wall_time_s": r.get("last_run_wall_time_s"),
    "sim_fingerprint": r.get("sim_fingerprint"),
    "libraries": r.get("libraries", "not recorded (made before recordings stored library versions)"),
}
open(sys.argv[2], "w").write(json.dumps(m, indent=1) + "\n")
EOF
}
SHOWN_VIDEOS=" A WA-P expert A_native privileged A_enc "  # the evaluations whose GIFs the chapter shows
collect() {  # copies every finished result of both tasks into data/; leaves the current task selected
  local t d r n keep=${TASK:-}
  for t in cube_in_box sort_cans; do
    use $t
    [[ -d $EV ]] || continue
    mkdir -p "$OUT"
    if [[ -f $DS/meta/uaf_episodes.jsonl ]]; then  # the master dataset's own metadata (not its frames)
      # (a file an earlier recording had, such as its list of skipped takes, goes with it)
      rm -rf "${OUT:?}/dataset" && mkdir -p "$OUT/dataset"
      for f in info.json uaf_recording.json uaf_episodes.jsonl uaf_skipped_takes.jsonl; do
        [[ -f $DS/meta/$f ]] && cp "$DS/meta/$f" "$OUT/dataset/"
      done
      dataset_manifest "$DS/meta/uaf_recording.json" "$OUT/dataset/manifest.json"
    fi
    for d in "$EV"/*/; do
      [[ -f $d/summary.json ]] || continue
      n=$(basename "$d"); rm -rf "${OUT:?}/$n"; mkdir -p "$OUT/$n"
      cp "$d"/summary.json "$d"/eval.json "$d"/trials.jsonl "$d"/trials.csv "$OUT/$n/"
      manifest_of "$d/summary.json" "$OUT/$n/manifest.json"
      [[ -d $d/videos && $SHOWN_VIDEOS == *" $n "* ]] && cp -r "$d"/videos "$OUT/$n/"
      [[ -d $d/trajectories ]] && cp -r "$d"/trajectories "$OUT/$n/"
    done
    if [[ -f $ENC/encoder.json ]]; then  # the encoder's record (not its weights or maps)
      mkdir -p "$OUT/encoder" && cp "$ENC/encoder.json" "$ENC/log.csv" "$OUT/encoder/"
      manifest_of "$ENC/encoder.json" "$OUT/encoder/manifest.json"
    fi
    for r in "$TR"/*/; do
      [[ -f $r/summary.json ]] || continue
      n=$(basename "$r"); mkdir -p "$OUT/train/$n"
      cp "$r"/run.json "$r"/summary.json "$r"/log.csv "$OUT/train/$n/"
      manifest_of "$r/summary.json" "$OUT/train/$n/manifest.json"
    done
  done
  # the committed copies name files relative to the checkout, not by this machine's absolute paths
  # (grep -l exits 1 where no file names one; that is not a failure of the collection)
  { find data/course_eval -type f \( -name '*.json' -o -name '*.jsonl' -o -name '*.csv' \) \
    -exec grep -l "$PWD/" {} + 2>/dev/null || true; } | xargs -r sed -i "s#$PWD/##g"
  [[ -n $keep ]] && use "$keep"
  return 0
}
case "${1:-all}" in
  collect) collect; exit 0 ;;
  all | cube_in_box | sort_cans) ;;
  *) echo "usage: bash scripts/course_results.sh [cube_in_box | sort_cans | collect]" >&2; exit 2 ;;
esac
WHICH=${1:-all}

cube_results() {

# cube_in_box: the cube starts in the course region (two 6 x 12 cm patches, one per hand; see
# uaf_mini.sim.scene.CUBE_REGIONS), and failed takes are not recorded. The results of the former
# 10 x 40 cm patch, in data/course_eval/former_region/, were made by this script at commit 309717d
# (git show 309717d:scripts/course_results.sh lists their commands).
# The blocks run from the quickest and most telling to the longest: the operator, the vision-free
# policy, the encoder recipe, then the end-to-end policies (about 3 h in all on 2 cores).
use cube_in_box
if needed expert expert@held_out; then  # the operator: the ceiling, and the held-out strip nearer the robot
  evaluate expert expert 50
  evaluate expert@held_out expert 50 --cube-region held_out
  collect
fi
# rung 2 of the diagnostic ladder: no camera, the cube's initial pose given (uaf_mini.learn.privileged)
# (an interrupted run resumes from its newest checkpoint, as every training run does)
if needed privileged privileged@held_out; then
  record
  train privileged privileged
  evaluate privileged "$TR/privileged/final" 50
  evaluate privileged@held_out "$TR/privileged/final" 50 --cube-region held_out
  collect
fi
# lever (a) of the recipe: a frozen encoder trained once on this dataset's frames (pretext target: the
# cube's start position; uaf_mini.learn.encoder), then A on its cached maps, batch 32. The step count of the
# recipe (ON_CACHED_MAPS in uaf_mini/learn/presets.py) was chosen on the selection seeds, from checkpoints of
# one 10 000-step run; the chosen checkpoint is then evaluated on the evaluation seeds. (With a constant
# learning rate and a batch order that depends on (seed, step) only, the k-step checkpoint of this run
# is the final policy of a k-step run.)
SELECTION=(2000 3000 4000 5000 6000 8000 10000)
sel_names=(); for k in "${SELECTION[@]}"; do sel_names+=("A_enc@${k}_selection"); done
if needed "${sel_names[@]}" A_enc A_enc@held_out A_enc@2000 A_enc@5000 A_enc@10000; then
  record
  encoder
  train A_enc A --encoder "$ENC" --steps 10000
  for k in "${SELECTION[@]}"; do
    evaluate "A_enc@${k}_selection" "$(ckpt A_enc "$k")" 20 --seed-set selection --no-video
  done
  K=$(python -c "from uaf_mini.learn.presets import get_preset; print(get_preset('course', cached_maps=True).steps)")
  evaluate A_enc "$(ckpt A_enc "$K")" 50
  evaluate A_enc@held_out "$(ckpt A_enc "$K")" 50 --cube-region held_out
  evaluate A_enc@2000 "$TR/A_enc/checkpoints/002000" 20    # the learning curve on the evaluation seeds
  evaluate A_enc@5000 "$TR/A_enc/checkpoints/005000" 20
  evaluate A_enc@10000 "$TR/A_enc/final" 50
  collect
fi
# WA-P on the same cached maps: the sensor comparison of Table I with the encoder recipe
one_policy WA-P_enc WA-P 50 --encoder "$ENC"
# end to end, the course preset (48x64 images), with its learning curve and the held-out strip
if needed A A@held_out A@1000 A@2000; then
  record
  train A A
  evaluate A "$TR/A/final" 50
  evaluate A@held_out "$TR/A/final" 50 --cube-region held_out
  evaluate A@1000 "$TR/A/checkpoints/001000" 20
  evaluate A@2000 "$TR/A/checkpoints/002000" 20
  collect
fi
one_policy WA-P WA-P 50  # the paper's richest camera set, end to end
if needed A_native A_native@1000 A_native@2000; then  # A on the native 96x128 images
  record
  train A_native A --image-downsample 1
  evaluate A_native "$TR/A_native/final" 50
  evaluate A_native@1000 "$TR/A_native/checkpoints/001000" 20
  evaluate A_native@2000 "$TR/A_native/checkpoints/002000" 20
  collect
fi
}

cans_results() {
use sort_cans
# the careful operator (three drop slots per box, a low release, a carry height that clears the
# placed cans; see uaf_mini.teleop.operator) completes nearly every take, so failed takes are skipped
# as for the cube. The results made before it, with every take kept, are no longer made by this script.
if needed expert; then
  evaluate expert expert 20
  collect
fi
# the encoder recipe first (lever (a)): the task's frozen encoder (pretext: the cans' start positions
# and colours), then A and WA-P on its cached maps with the recipe's step count
one_policy A_enc A 20 --encoder "$ENC"
one_policy WA-P_enc WA-P 20 --encoder "$ENC"
# end to end, the course preset
one_policy A A 20
one_policy WA-P WA-P 20
}

[[ $WHICH == sort_cans ]] || cube_results
[[ $WHICH == cube_in_box ]] || cans_results
echo "course results complete ($WHICH)"
