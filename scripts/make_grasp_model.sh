#!/usr/bin/env bash
# Regenerate the grasp weights from nothing: the sampled trials, three rounds of the planner's
# own grasps (each mined with the model of the round before) and the two models trained on all
# of it (docs/GRASP_DATA_CARD.md, "The shipped run").
#
#   bash scripts/make_grasp_model.sh                     # about 80 minutes on a fast machine
#   OPEN_HAND=straight bash scripts/make_grasp_model.sh  # every trial opening the hand straight
#
# OPEN_HAND=per_grasp (the default): every trial opens the hand as the robot does (straight or
# spread per grasp, chosen on the view's points and their unseen side: README, "The open
# hand"), releases spread as it does and fails a release that throws or shoves the object
# (`knocked`), into data/grasps/run7-pg3, mineB-pg3, mineD-pg3, mineE-pg3; round 1 is mined with
# the shipped weights (commit bedc07f, read from git); the models are written to runs/w-pg3/
# (WEIGHTS_DIR=DIR: to DIR), to be benchmarked against the shipped ones before they replace
# them. Made 2026-12-25 and not shipped: they placed no more objects than the shipped weights
# (docs/GRASP_DATA_CARD.md, "The -pg3 sets").
# The shipped weights are this script's per_grasp steps as they were at commit bedc07f (the
# open hand chosen on the observed points alone, data run6-pg2, mineB-pg2, mineD-pg2,
# mineE-pg2, round 1 mined with the weights of commit db34d52): run that commit's script in a
# checkout of it to remake them.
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
# The main model trains on every object type; its companion keeps the default held-out
# types (sugar_box, tomato_soup_can) out, for the held-out measures and tests.
"$PNP" grasp train --data "${data[@]}" --out "$final" --epochs 12 --threads 2 --heldout "" --json
"$PNP" grasp train --data "${data[@]}" --out "$final_heldout" --epochs 12 --threads 2 --json
