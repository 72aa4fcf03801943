#!/usr/bin/env bash
# Regenerate the grasp weights from nothing: the sampled trials, three rounds of the planner's
# own grasps (each mined with the model of the round before) and the two models trained on all
# of it (docs/GRASP_DATA_CARD.md, "Shipped weights").
#
#   bash scripts/make_grasp_model.sh                     # the shipped weights, about 2 hours
#   OPEN_HAND=straight bash scripts/make_grasp_model.sh  # every trial opening the hand straight
#
# OPEN_HAND=per_grasp (the default) remakes the shipped weights (since 2026-12-22): every trial
# opens the hand as the robot does (straight or spread per grasp: README, "The open hand"),
# releases spread as it does and fails a release that throws or shoves the object (`knocked`),
# into data/grasps/run6-pg2, mineB-pg2, mineD-pg2, mineE-pg2; round 1 is mined with the weights
# shipped before them (commit db34d52, read from git), the models written to
# app/planning/weights/.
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
    S="-pg2"
    run=data/grasps/run6-pg2
    [ -f runs/w-5BDE.pt ] || git show db34d52:$W/grasp_model.pt > runs/w-5BDE.pt
    first=runs/w-5BDE.pt
    final=$W/grasp_model.pt
    final_heldout=$W/grasp_model_heldout.pt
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
