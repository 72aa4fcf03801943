"""Planner time of this checkout against another one, interleaved (for a noisy machine).

Two long-lived worker processes, one per checkout (``--base DIR``: another checkout of the
project with its own ``.venv``, e.g. ``git worktree add /tmp/base COMMIT`` with this one's
``.venv`` linked in), each with the shipped scenes perceived and one warm-up plan, take the same
plan requests in turn: every round plans each task in both, the order of the two swapped every
round, so a drift of the machine's speed reaches both alike. Prints per task the median plan
time of each and the median and range of the per-round ratio (this checkout / base), and
whether both gave the same plan (feasibility, F * H to 1e-9). One torch thread.

    .venv/bin/python scripts/bench_planner_ab.py --base /tmp/base [--rounds 8] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: (scene, method, alpha): the 7-object scene at the benchmark's alpha and the page's default,
#: a 5-object scene, and the sequential baseline.
TASKS = (
    ("clutter-7-a", "joint", 10.0),
    ("clutter-5-a", "joint", 10.0),
    ("clutter-7-a", "sequential", 10.0),
    ("clutter-7-a", "joint", 1.0),
)


def _worker() -> int:
    """Serve plan requests ``scene method alpha`` from stdin, one line of
    ``seconds feasible p_joint`` each."""
    import time

    import torch

    torch.set_num_threads(1)
    from app.perception import perceive
    from app.pipeline import load_capture, load_grasp_model
    from app.planning.planner import JointPlanner, PlanningScene, PlanRequest
    from app.scenes.catalog import resolve_scene

    planner = JointPlanner(load_grasp_model(None))
    scenes = {}
    for name in sorted({t[0] for t in TASKS}):
        capture = load_capture(resolve_scene(name))
        per = perceive(capture)
        task = capture.task
        scene = PlanningScene.build(
            per.Z_O, per.Z_E, per.table.height, task.place_region, capture.T_world_camera[:3, 3]
        )
        scenes[name] = (scene, task.target)
        planner.plan(scene, PlanRequest(task.target, 10.0, "joint"))
    print("ready", flush=True)
    for line in sys.stdin:
        name, method, alpha = line.split()
        scene, target = scenes[name]
        t0 = time.perf_counter()
        r = planner.plan(scene, PlanRequest(target, float(alpha), method))
        print(f"{time.perf_counter() - t0:.4f} {int(r.feasible)} {r.p_joint:.12f}", flush=True)
    return 0


def _spawn(checkout: Path) -> subprocess.Popen:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    p = subprocess.Popen(
        [str(checkout / ".venv" / "bin" / "python"), str(Path(__file__).resolve()), "--serve"],
        cwd=checkout,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env=env,
    )
    assert p.stdout is not None and p.stdout.readline().strip() == "ready"
    return p


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", help="the other checkout (with its .venv)")
    parser.add_argument("--rounds", type=int, default=8)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--serve", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.serve:
        sys.path.insert(0, os.getcwd())
        return _worker()
    if not args.base:
        parser.error("--base is required")
    base = Path(args.base).resolve()
    if not (base / ".venv" / "bin" / "python").exists():
        parser.error(f"--base: no .venv/bin/python in {base}")
    workers = {"new": _spawn(ROOT), "base": _spawn(base)}
    times: dict[str, dict[str, list[float]]] = {}
    plans: dict[str, dict[str, str]] = {}
    for i in range(args.rounds):
        for name, method, alpha in TASKS:
            key = f"{name} {method} alpha {alpha:g}"
            order = ("new", "base") if i % 2 == 0 else ("base", "new")
            for who in order:
                p = workers[who]
                p.stdin.write(f"{name} {method} {alpha}\n")
                p.stdin.flush()
                seconds, feasible, p_joint = p.stdout.readline().split()
                times.setdefault(key, {}).setdefault(who, []).append(float(seconds))
                plans.setdefault(key, {})[who] = f"{feasible} {float(p_joint):.9f}"
    for p in workers.values():
        p.stdin.close()
        p.wait()
    rows = []
    for key, d in times.items():
        ratio = [a / b for a, b in zip(d["new"], d["base"], strict=True)]
        rows.append(
            {
                "task": key,
                "new_median_s": statistics.median(d["new"]),
                "base_median_s": statistics.median(d["base"]),
                "ratio_median": statistics.median(ratio),
                "ratio_min": min(ratio),
                "ratio_max": max(ratio),
                "same_plan": plans[key]["new"] == plans[key]["base"],
            }
        )
    if args.json:
        print(json.dumps({"rounds": args.rounds, "base": str(base), "tasks": rows}, indent=1))
        return 0
    print("| task | this checkout s | base s | ratio median [min, max] | same plan |")
    print("|---|---:|---:|---:|---|")
    for r in rows:
        print(
            f"| {r['task']} | {r['new_median_s']:.2f} | {r['base_median_s']:.2f} | "
            f"{r['ratio_median']:.2f} [{r['ratio_min']:.2f}, {r['ratio_max']:.2f}] | "
            f"{'yes' if r['same_plan'] else 'no'} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
