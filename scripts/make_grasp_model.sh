#!/usr/bin/env bash
# Regenerate the shipped grasp weights from nothing: the sampled trials (run5), three rounds of
# the planner's own grasps (mineB, mineD, mineE, each mined with the model of the round before)
# and the two models trained on all of it (docs/GRASP_DATA_CARD.md, "Shipped weights").
#
#   bash scripts/make_grasp_model.sh            # about 90 minutes on 2 cores
#
# Every step is skipped when its output exists and every data step resumes, so an interrupted
# run goes on where it stopped. Mining round 1 uses the weights shipped before these (commit
# 1273f83, read from git). The models are trained on 2 threads: a rerun gives models of the
# same quality, not the same bits (and from the second round on, other mined grasps).
set -euo pipefail
cd "$(dirname "$0")/.."
PNP="${PNP:-.venv/bin/pnp}"
W=app/planning/weights
mkdir -p runs

[ -f data/grasps/run5/grasps.npz ] ||
  "$PNP" grasp gen --out data/grasps/run5 --trials 40000 --workers 2 --seed 0 --size-jitter 0.2

[ -f runs/w-run3-mineA.pt ] || git show 1273f83:$W/grasp_model.pt > runs/w-run3-mineA.pt
[ -f data/grasps/mineB/grasps.npz ] ||
  "$PNP" grasp mine --out data/grasps/mineB --weights runs/w-run3-mineA.pt --scenes 300 --seed 1 --workers 2

# Rounds 2 and 3: each mined with the model trained on everything before it (every type).
[ -f runs/w5B-all.pt ] ||
  "$PNP" grasp train --data data/grasps/run5 data/grasps/mineB --out runs/w5B-all.pt --epochs 12 --threads 2 --heldout ""
[ -f data/grasps/mineD/grasps.npz ] ||
  "$PNP" grasp mine --out data/grasps/mineD --weights runs/w5B-all.pt --scenes 300 --seed 2 --workers 2
[ -f runs/w5BD-all.pt ] ||
  "$PNP" grasp train --data data/grasps/run5 data/grasps/mineB data/grasps/mineD --out runs/w5BD-all.pt --epochs 12 --threads 2 --heldout ""
[ -f data/grasps/mineE/grasps.npz ] ||
  "$PNP" grasp mine --out data/grasps/mineE --weights runs/w5BD-all.pt --scenes 300 --seed 3 --workers 2

data=(data/grasps/run5 data/grasps/mineB data/grasps/mineD data/grasps/mineE)
# The shipped model trains on every object type; its companion keeps the default held-out
# types (sugar_box, tomato_soup_can) out, for the held-out measures and tests.
"$PNP" grasp train --data "${data[@]}" --out "$W/grasp_model.pt" --epochs 12 --threads 2 --heldout "" --json
"$PNP" grasp train --data "${data[@]}" --out "$W/grasp_model_heldout.pt" --epochs 12 --threads 2 --json
