"""Summarise a merged grasp dataset for the data card: per object, outcomes, slip and shift.

    .venv/bin/python scripts/grasp_data_summary.py data/grasps/run3 [--json]

Prints the trials and success rate per object, the count per outcome reason, and for the
trials that were carried (lifted and held at the end of the lift) the percentiles of the slip
(end of lift to end of carry) and of the shift (planned grasp to end of carry) in the palm
frame; for a mining run (``pnp grasp mine``) also the planner's mean F against the observed
success rate; for data made with the trials' release, per object how many of the grasps that
held through the carry the open hand let go of.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from app.sim.grasp_dataset import load_dataset


def summarize(data: dict[str, np.ndarray]) -> dict:
    names = data["view_object"][data["view_index"]]
    label = data["label"].astype(bool)
    per_object = {
        str(n): {"trials": int((names == n).sum()), "success": float(label[names == n].mean())}
        for n in sorted(set(names.tolist()))
    }
    reasons = [str(r) for r in data["reasons"]]
    counts = {r: int((data["reason"] == i).sum()) for i, r in enumerate(reasons)}
    carried = data["carried"].astype(bool)
    out = {
        "trials": len(label),
        "views": len(data["view_object"]),
        "successes": int(label.sum()),
        "success_rate": float(label.mean()) if len(label) else 0.0,
        "per_object": per_object,
        "reasons": {k: v for k, v in counts.items() if v},
        "carried": int(carried.sum()),
    }
    q = (50, 90, 99)
    for key in ("slip_m", "slip_deg", "grasp_shift_m", "grasp_shift_deg"):
        if key in data and carried.any():
            out[f"{key}_p50_p90_p99"] = [float(v) for v in np.percentile(data[key][carried], q)]
    if "p_grasp" in data and len(label):
        out["mean_predicted_F"] = float(data["p_grasp"].mean())
    if "release_ran" in data:
        ran = data["release_ran"].astype(bool)
        released = data["released"].astype(bool)
        out["release"] = {
            str(n): {
                "ran": int((ran & (names == n)).sum()),
                "released": int((released & (names == n)).sum()),
            }
            for n in sorted(set(names[ran].tolist()))
        }
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", help="dataset folder (or its grasps.npz)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    s = summarize(load_dataset(Path(args.data)))
    if args.json:
        print(json.dumps(s, indent=2))
        return 0
    print(
        f"{s['trials']} trials over {s['views']} views, {s['successes']} successes "
        f"({100 * s['success_rate']:.1f} %)"
    )
    if "mean_predicted_F" in s:
        print(f"planner's mean predicted F {s['mean_predicted_F']:.3f}")
    print("| object | trials | success |\n| --- | ---: | ---: |")
    for n, d in s["per_object"].items():
        print(f"| {n} | {d['trials']} | {100 * d['success']:.1f} % |")
    print("outcomes: " + ", ".join(f"{k} {v}" for k, v in s["reasons"].items()))
    print(f"carried: {s['carried']}")
    for key in ("slip_m", "slip_deg", "grasp_shift_m", "grasp_shift_deg"):
        k = f"{key}_p50_p90_p99"
        if k in s:
            unit = 1000.0 if key.endswith("_m") else 1.0
            vals = " / ".join(f"{unit * v:.1f}" for v in s[k])
            print(f"{key} (p50 / p90 / p99, {'mm' if unit > 1 else 'deg'}): {vals}")
    if "release" in s:
        print("| object | held through the carry | let go of (released) |\n| --- | ---: | ---: |")
        for n, d in s["release"].items():
            print(f"| {n} | {d['ran']} | {d['released']} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
