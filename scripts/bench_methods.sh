#!/usr/bin/env bash
# Reproduce the README's benchmark table: joint vs sequential vs sampling on 100 generated scenes.
# Resumable: rerunning skips the runs already stored in runs/bench-100/runs/.
# Outputs: runs/bench-100/{summary.json,results.md,success_rates.png,p_place.png,reliability.png,
# scenes/,runs/}. Then the grasp replay (floating-hand trials of the executed grasps):
#   OMP_NUM_THREADS=1 .venv/bin/python scripts/replay_grasps.py runs/bench-100 --workers 2
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PY:-.venv/bin/python}"
exec "$PY" -m app.cli bench --generate 100 --seed 0 --workers "${WORKERS:-2}" \
  --out runs/bench-100 "$@"
