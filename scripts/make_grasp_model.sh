#!/usr/bin/env bash
# Regenerate the grasp weights from nothing: the sampled trials, three rounds of the planner's
# own grasps (each mined with the model of the round before), random shapes, two rounds of
# guided trials (each guided by the companion trained on everything before it) and the two
# models trained on all of it (docs/GRASP_DATA_CARD.md, "The shipped run").
#
#   bash scripts/make_grasp_model.sh                     # about 2 hours on a fast machine
#   OPEN_HAND=straight bash scripts/make_grasp_model.sh  # every trial opening the hand straight
#
# OPEN_HAND=per_grasp (the default): every trial opens the hand as the robot does (straight or
# spread per grasp, chosen on the view's points and their unseen side: README, "The open
# hand"), releases spread as it does and fails a release that throws or shoves the object
# (`knocked`), into data/grasps/run7-pg3, mineB-pg3, mineD-pg3, mineE-pg3, prim7-pg3,
# guide8-pg3, guide9-pg3; round 1 of the mining is mined with the weights of commit bedc07f
# (read from git); the models are written to runs/w-pg3/ (WEIGHTS_DIR=DIR: to DIR), to be
# benchmarked against the shipped ones before they replace them. The weights shipped since
# 2026-12-25 are these steps (docs/GRASP_DATA_CARD.md, "Guided sets").
# OPEN_HAND=straight makes the same steps with every trial opening the hand straight (the data
# of the weights shipped 2026-12-19 .. 2026-12-21: run5, mineB, mineD, mineE, round 1 mined with
# the weights of commit 1273f83), into runs/w-straight-all.pt and runs/w-straight-heldout.pt.
# Those weights' own trials also released straight, which the trials no longer do, so this
# remakes their steps, not their bits.
#
# Every step is skipped when its output exists and every data step resumes, so an interrupted
# run goes on where it stopped. The models are trained on 2 threads: a rerun gives models of the
# same quality, not the same bits (and from the second round on, other mined grasps).
set -euo pipefail
cd "$(dirname "$0")/.."
PNP="${PNP:-.venv/bin/pnp}"
OPEN_HAND="${OPEN_HAND:-per_grasp}"
W=app/planning/weights
mkdir -p runs

case "$OPEN_HAND" in
  per_grasp)
    S="-pg3"
    run=data/grasps/run7-pg3
    [ -f runs/w-pg2.pt ] || git show bedc07f:$W/grasp_model.pt > runs/w-pg2.pt
    first=runs/w-pg2.pt
    final=${WEIGHTS_DIR:-runs/w-pg3}/grasp_model.pt
    final_heldout=${WEIGHTS_DIR:-runs/w-pg3}/grasp_model_heldout.pt
    mkdir -p "$(dirname "$final")"
    ;;
  straight)
    S=""
    run=data/grasps/run5
    [ -f runs/w-run3-mineA.pt ] || git show 1273f83:$W/grasp_model.pt > runs/w-run3-mineA.pt
    first=runs/w-run3-mineA.pt
    final=runs/w-straight-all.pt
    final_heldout=runs/w-straight-heldout.pt
    ;;
  *)
    echo "OPEN_HAND must be per_grasp or straight, got '$OPEN_HAND'" >&2
    exit 2
    ;;
esac
gen=(--open-hand "$OPEN_HAND")

[ -f $run/grasps.npz ] ||
  "$PNP" grasp gen --out $run --trials 40000 --workers 2 --seed 0 --size-jitter 0.2 "${gen[@]}"

[ -f data/grasps/mineB$S/grasps.npz ] ||
  "$PNP" grasp mine --out data/grasps/mineB$S --weights $first --scenes 300 --seed 1 --workers 2 "${gen[@]}"

# Rounds 2 and 3: each mined with the model trained on everything before it (every type).
[ -f runs/w5B$S-all.pt ] ||
  "$PNP" grasp train --data $run data/grasps/mineB$S --out runs/w5B$S-all.pt --epochs 12 --threads 2 --heldout ""
[ -f data/grasps/mineD$S/grasps.npz ] ||
  "$PNP" grasp mine --out data/grasps/mineD$S --weights runs/w5B$S-all.pt --scenes 300 --seed 2 --workers 2 "${gen[@]}"
[ -f runs/w5BD$S-all.pt ] ||
  "$PNP" grasp train --data $run data/grasps/mineB$S data/grasps/mineD$S --out runs/w5BD$S-all.pt --epochs 12 --threads 2 --heldout ""
[ -f data/grasps/mineE$S/grasps.npz ] ||
  "$PNP" grasp mine --out data/grasps/mineE$S --weights runs/w5BD$S-all.pt --scenes 300 --seed 3 --workers 2 "${gen[@]}"

data=($run data/grasps/mineB$S data/grasps/mineD$S data/grasps/mineE$S)
if [ "$OPEN_HAND" = per_grasp ]; then
  # Random boxes and cylinders, then two rounds of guided trials: on new views of every type
  # but the held-out ones, the grasps the companion trained on everything before rates best
  # (docs/GRASP_DATA_CARD.md, "Guided sets"); the second round ranks only the grasps whose
  # hand clears the table as the planner requires.
  trained=(cracker_box mustard_bottle pitcher gelatin_box potted_meat_can bleach_bottle mug
    duplo_2x2 duplo_2x4 duplo_1x2 random_box random_cylinder)
  objects=$(IFS=,; echo "${trained[*]}")
  [ -f data/grasps/prim7$S/grasps.npz ] ||
    "$PNP" grasp gen --out data/grasps/prim7$S --trials 8000 --workers 2 --seed 7 --objects random_box,random_cylinder "${gen[@]}"
  data+=(data/grasps/prim7$S)
  [ -f runs/w-heldout-prim$S.pt ] ||
    "$PNP" grasp train --data "${data[@]}" --out runs/w-heldout-prim$S.pt --epochs 12 --threads 2
  [ -f data/grasps/guide8$S/grasps.npz ] ||
    "$PNP" grasp gen --out data/grasps/guide8$S --trials 6000 --workers 2 --seed 8 --objects "$objects" --guide runs/w-heldout-prim$S.pt "${gen[@]}"
  data+=(data/grasps/guide8$S)
  [ -f runs/w-heldout-guide$S.pt ] ||
    "$PNP" grasp train --data "${data[@]}" --out runs/w-heldout-guide$S.pt --epochs 12 --threads 2
  [ -f data/grasps/guide9$S/grasps.npz ] ||
    "$PNP" grasp gen --out data/grasps/guide9$S --trials 6000 --workers 2 --seed 9 --objects "$objects" --guide runs/w-heldout-guide$S.pt --guide-clear-table "${gen[@]}"
  data+=(data/grasps/guide9$S)
fi
# The main model trains on every object type; its companion keeps the default held-out
# types (sugar_box, tomato_soup_can) out, for the held-out measures and tests.
"$PNP" grasp train --data "${data[@]}" --out "$final" --epochs 12 --threads 2 --heldout "" --json
"$PNP" grasp train --data "${data[@]}" --out "$final_heldout" --epochs 12 --threads 2 --json
