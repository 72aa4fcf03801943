"""Motion benchmark: how long :func:`app.planning.motion.build_motion` takes, per phase.

For every shipped scene (simulated and recorded) and the first ``--generated`` scenes of the
benchmark's generator (``pnp bench --generate N --seed 0``, the scenes of
``scripts/bench_methods.sh``): perceive it, plan it with the joint method (the shipped grasp
model, the planner's defaults), then build the motion ``--repeats`` times and report, per phase,
the median and the 95th percentile over the scenes (each scene's median over its repeats), plus
how each joint path was found. The plans are cached in ``--cache`` (one pickle per scene), so
two versions of the motion code are timed on the same plans; ``--replan`` makes them afresh.

    OMP_NUM_THREADS=1 .venv/bin/python scripts/bench_motion.py [--generated 20] [--repeats 3]
        [--cache .cache/bench_motion] [--replan] [--json]
"""

from __future__ import annotations

import argparse
import json
import pickle
import statistics
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.planning.motion import MotionConfig, build_motion


def _plans(args) -> list[tuple[str, object, object]]:
    """``(name, PlanResult, PlanningScene)`` per scene, from the cache or planned now."""
    from app.bench.runner import write_scenes
    from app.bench.scenes import generate_scenes
    from app.pipeline import load_grasp_model, load_planning_inputs
    from app.planning.planner import JointPlanner, PlanRequest
    from app.scenes.catalog import list_scenes

    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    sources = [(e.name, e.name) for e in list_scenes()]
    tmp = tempfile.TemporaryDirectory()
    if args.generated > 0:
        specs = generate_scenes(args.generated, seed=0)
        paths = write_scenes(specs, Path(tmp.name))
        sources += [(s.name, str(p)) for s, p in zip(specs, paths, strict=True)]
    planner = None
    out = []
    for name, source in sources:
        f = cache / f"{name}.pkl"
        if f.is_file() and not args.replan:
            result, scene = pickle.loads(f.read_bytes())
        else:
            if planner is None:
                planner = JointPlanner(load_grasp_model())
            inputs = load_planning_inputs(source, seed=0)
            scene = inputs.planning_scene
            result = planner.plan(scene, PlanRequest(inputs.task.target, 10.0, "joint"))
            f.write_bytes(pickle.dumps((result, scene)))
        print(f"{name}: plan feasible={result.feasible}", file=sys.stderr)
        if result.feasible:
            out.append((name, result, scene))
    tmp.cleanup()
    return out


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if values else float("nan")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--generated", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--cache", default=".cache/bench_motion")
    parser.add_argument("--replan", action="store_true")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)

    plans = _plans(args)
    config = MotionConfig()
    rows = []
    for name, result, scene in plans:
        build_motion(result, scene, config)  # warm-up (first-call allocations, imports)
        runs = [build_motion(result, scene, config) for _ in range(args.repeats)]
        last = runs[-1]
        phases = sorted({k for r in runs for k in r.timings})
        row = {
            "scene": name,
            "success": bool(last.success),
            "failed_phase": last.failed_phase,
            "reason": last.reason,
            "timings": {k: statistics.median(r.timings.get(k, 0.0) for r in runs) for k in phases},
            "methods": dict(getattr(last, "path_methods", {}) or {}),
            "validity_checks": int(last.validity_checks),
        }
        rows.append(row)
        print(
            f"{name}: {'ok' if row['success'] else 'FAILED ' + row['reason']} "
            f"total {row['timings'].get('total', float('nan')):.3f} s {row['methods']}",
            file=sys.stderr,
        )
    phases = sorted({k for r in rows for k in r["timings"]}, key=lambda k: (k == "total", k))
    summary = {
        k: {
            "median_s": statistics.median(r["timings"].get(k, 0.0) for r in rows),
            "p95_s": _pct([r["timings"].get(k, 0.0) for r in rows], 95),
            "max_s": max(r["timings"].get(k, 0.0) for r in rows),
        }
        for k in phases
    }
    n_ok = sum(r["success"] for r in rows)
    if args.json:
        print(json.dumps({"scenes": rows, "summary": summary, "n_ok": n_ok}, indent=2))
        return 0
    print(f"{len(rows)} feasible plans, {n_ok} motions built, {args.repeats} repeats each\n")
    print("| phase | median (s) | p95 (s) | max (s) |")
    print("|---|---:|---:|---:|")
    for k, v in summary.items():
        print(f"| {k} | {v['median_s']:.3f} | {v['p95_s']:.3f} | {v['max_s']:.3f} |")
    counts: dict[str, int] = {}
    for r in rows:
        for phase, method in r["methods"].items():
            counts[f"{phase}: {method}"] = counts.get(f"{phase}: {method}", 0) + 1
    if counts:
        print("\npaths found by: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
