"""Planner benchmark over the shipped scenes: the issue's speed and quality targets.

For every shipped simulated scene: render and perceive it, then plan with each method (32
starts, the shipped grasp model) ``--repeats`` times and report the median plan time, the time to
the first iterate, feasibility and F*H; finally whether joint F*H >= sequential F*H wherever both
are feasible (to 1e-6: the classifier runs in float32, whose products differ in the last digits
with the batch size). Prints a Markdown table (the README quotes it) and, with ``--json``, one
object.

    .venv/bin/python scripts/bench_planner.py [--repeats 3] [--threads 1] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from dataclasses import replace
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.perception import perceive
from app.pipeline import load_capture
from app.planning.planner import JointPlanner, PlannerConfig, PlanningScene, PlanRequest
from app.scenes.catalog import list_scenes

METHODS = ("joint", "sequential", "sampling")
#: Float32 rounding of the classifier: equal plans compare equal within this.
TOLERANCE = 1e-6


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--alpha", type=float, default=10.0)
    parser.add_argument("--weights", default=None, help="grasp model weights (default: shipped)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    from app.pipeline import load_grasp_model

    model = load_grasp_model(args.weights)
    planner = JointPlanner(model)
    # The sequential baseline with twice the placement starts in its second stage (32 rather
    # than grasp_first_rows = 16): how much the baseline gains from them, and whether the joint
    # plan still beats it (it no longer contains it by construction).
    seq32 = JointPlanner(model, replace(PlannerConfig(), n_starts=64, n_grasp_first_starts=32))
    rows = []
    for entry in list_scenes():
        if entry.kind != "simulated":
            continue
        capture = load_capture(entry)
        per = perceive(capture)
        task = capture.task
        scene = PlanningScene.build(
            per.Z_O, per.Z_E, per.table.height, task.place_region, capture.T_world_camera[:3, 3]
        )
        row = {"scene": entry.name, "objects": len(per.objects)}
        for method in METHODS:
            times, firsts, stages, result = [], [], {}, None
            for _ in range(args.repeats):
                result = planner.plan(scene, PlanRequest(task.target, args.alpha, method))
                times.append(result.timings["total"])
                firsts.append(result.timings.get("first_iterate", float("nan")))
                for k in ("grasp_stage", "starts", "solve"):
                    stages.setdefault(k, []).append(result.timings.get(k, 0.0))
            row[method] = {
                "median_time_s": statistics.median(times),
                "median_first_iterate_s": statistics.median(firsts),
                "median_stage_s": {k: statistics.median(v) for k, v in stages.items()},
                "feasible": bool(result.feasible),
                "p_joint": float(result.p_joint),
                "iterations": int(result.iterations),
            }
        r32 = seq32.plan(scene, PlanRequest(task.target, args.alpha, "sequential"))
        row["sequential_32"] = {"feasible": bool(r32.feasible), "p_joint": float(r32.p_joint)}
        j, s = row["joint"], row["sequential"]
        row["joint_ge_sequential"] = (
            None
            if not (j["feasible"] and s["feasible"])
            else j["p_joint"] >= s["p_joint"] - TOLERANCE
        )
        rows.append(row)
        print(f"{entry.name}: done", file=sys.stderr)

    if args.json:
        print(json.dumps({"threads": args.threads, "repeats": args.repeats, "scenes": rows}))
        return 0
    print(f"threads {args.threads}, {args.repeats} repeats, alpha {args.alpha}, 32 starts\n")
    head = "| scene | objects | " + " | ".join(f"{m} time s (first) | {m} F*H" for m in METHODS)
    print(head + " | joint >= sequential | sequential, 32 place starts, F*H |")
    print("|" + "---|" * (4 + 2 * len(METHODS)))
    for r in rows:
        cells = [r["scene"], str(r["objects"])]
        for m in METHODS:
            d = r[m]
            cells.append(f"{d['median_time_s']:.2f} ({d['median_first_iterate_s']:.2f})")
            cells.append(f"{d['p_joint']:.3f}" + ("" if d["feasible"] else " infeasible"))
        flag = r["joint_ge_sequential"]
        cells.append("n/a" if flag is None else ("yes" if flag else "no"))
        d32 = r["sequential_32"]
        cells.append(f"{d32['p_joint']:.3f}" + ("" if d32["feasible"] else " infeasible"))
        print("| " + " | ".join(cells) + " |")
    joint_times = [r["joint"]["median_time_s"] for r in rows]
    print(f"\nmedian joint plan time over scenes: {statistics.median(joint_times):.2f} s")
    print("\njoint plan time per stage, s (grasp stage / placement starts / joint solve):\n")
    for r in rows:
        st = r["joint"]["median_stage_s"]
        print(f"- {r['scene']}: {st['grasp_stage']:.2f} / {st['starts']:.2f} / {st['solve']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
