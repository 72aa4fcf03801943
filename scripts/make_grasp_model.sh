#!/usr/bin/env bash
# Regenerate the grasp weights from nothing: the sampled trials, three rounds of the planner's
# own grasps (each mined with the model of the round before) and the two models trained on all
# of it (docs/GRASP_DATA_CARD.md, "Shipped weights").
#
#   bash scripts/make_grasp_model.sh                      # the shipped weights, about 90 minutes
#   OPEN_HAND=per_grasp bash scripts/make_grasp_model.sh  # trials with the per-grasp open hand
#
# OPEN_HAND=straight (the default) remakes the shipped weights: every trial opens the hand
# straight (run5, mineB, mineD, mineE), round 1 mined with the weights shipped before them
# (commit 1273f83, read from git), the models written to app/planning/weights/. Since
# 2026-12-20 the trials release spread, as the robot does; the shipped weights' trials released
# straight, so a remake labels their wedged grasps (mugs, mostly) as let go of.
# OPEN_HAND=per_grasp makes the same steps with every trial opening the hand as the robot
# does (straight or spread per grasp: README, "The open hand") and failing a release that
# throws or shoves the object (`knocked`, since 2026-12-20), into data/grasps/*-pg2 and
# runs/*-pg2.pt, round 1 mined with the weights shipped now; the models go to runs/ (benchmark
# them with `bash scripts/bench_methods.sh --weights runs/w-pg2-all.pt` before shipping). The
# *-pg sets and runs/w-pg-all.pt were made the same way before the `knocked` label.
#
# Every step is skipped when its output exists and every data step resumes, so an interrupted
# run goes on where it stopped. The models are trained on 2 threads: a rerun gives models of the
# same quality, not the same bits (and from the second round on, other mined grasps).
set -euo pipefail
cd "$(dirname "$0")/.."
PNP="${PNP:-.venv/bin/pnp}"
OPEN_HAND="${OPEN_HAND:-straight}"
W=app/planning/weights
mkdir -p runs

case "$OPEN_HAND" in
  straight)
    S=""
    run=data/grasps/run5
    [ -f runs/w-run3-mineA.pt ] || git show 1273f83:$W/grasp_model.pt > runs/w-run3-mineA.pt
    first=runs/w-run3-mineA.pt
    final=$W/grasp_model.pt
    final_heldout=$W/grasp_model_heldout.pt
    ;;
  per_grasp)
    S="-pg2"
    run=data/grasps/run6-pg2
    [ -f runs/w-5BDE.pt ] || cp $W/grasp_model.pt runs/w-5BDE.pt
    first=runs/w-5BDE.pt
    final=runs/w-pg2-all.pt
    final_heldout=runs/w-pg2-heldout.pt
    ;;
  *)
    echo "OPEN_HAND must be straight or per_grasp, got '$OPEN_HAND'" >&2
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
