"""Planner trust benchmark: near misses refused, and what raising alpha does (planning only).

Scenes: the shipped simulated scenes and the benchmark's generated ones (``pnp bench --generate
N --seed S``: :func:`app.bench.scenes.generate_scenes`), each rendered and perceived as the
benchmark does (the perceived planning scenes are cached in ``--cache`` to make reruns cheap;
delete the folder to start afresh).

* Near misses: every method plans every scene at the benchmark's alpha (10); a refused plan
  (infeasible) is a *near miss* when its best start is within ``--near-length`` (m) of
  feasibility on every length constraint and ``--near-angle`` (rad) on the angular ones
  (upright, joint limits).
* Alpha sweep: the shipped scenes and the first ``--sweep-scenes`` generated ones, alpha 1 ->
  10 -> 100 -> 1000 with the joint method (and ``--sweep-methods``): a *lost plan* is a feasible
  plan at one alpha and none at a higher one; a *farther* step is a feasible plan whose
  placement (x, y) is more than ``--grow-tol`` farther from the target than the feasible plan
  at the alpha before it; *farther in e*: the same for ``||e||`` (x, y in m and the yaw error
  in rad: the error whose square the target likelihood weighs, ``-log H = alpha / 2
  ||e||^2``), which a plan can lower while its (x, y) moves away by trading yaw error for
  distance.

Prints Markdown tables (``--json``: one object).

    .venv/bin/python scripts/bench_alpha.py [--generate 100] [--seed 0] [--sweep-scenes 20]
"""

from __future__ import annotations

import argparse
import json
import math
import pickle
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.planning.planner import (
    METHODS,
    JointPlanner,
    PlannerConfig,
    PlanningScene,
    PlanRequest,
    PlanResult,
)
from app.types import SE2

ANGULAR = ("upright", "joint_limits")


def _scene_files(n: int, seed: int, folder: Path) -> list[Path]:
    """The shipped simulated scene files, then ``n`` generated ones written to ``folder``."""
    import yaml

    from app.bench.scenes import generate_scenes
    from app.scenes.catalog import list_scenes

    shipped = [e.path for e in list_scenes() if e.kind == "simulated"]
    folder.mkdir(parents=True, exist_ok=True)
    generated = []
    if n > 0:
        for spec in generate_scenes(n, seed):
            p = folder / f"{spec.name}.yaml"
            text = yaml.safe_dump(spec.to_dict(), sort_keys=False, default_flow_style=None)
            p.write_text(text, encoding="utf-8")
            generated.append(p)
    return [Path(p) for p in shipped] + generated


def _perceived(path: Path, seed: int, cache: Path) -> tuple[PlanningScene, SE2] | None:
    """The planning scene and target of a scene file (rendered and perceived, or cached);
    None when perception fails (the benchmark's ``perception_failed``)."""
    from app.errors import PnpError
    from app.pipeline import load_planning_inputs

    key = cache / f"{path.stem}-s{seed}.pkl"
    if key.exists():
        return pickle.loads(key.read_bytes())
    try:
        inputs = load_planning_inputs(str(path), seed=seed)
        out = (inputs.planning_scene, inputs.task.target)
    except PnpError:
        out = None
    cache.mkdir(parents=True, exist_ok=True)
    key.write_bytes(pickle.dumps(out))
    return out


def near_miss(result: PlanResult, length: float, angle: float) -> bool:
    """An infeasible result whose every violation is within ``length`` (m) / ``angle`` (rad)."""
    if result.feasible:
        return False
    return all(v <= (angle if k in ANGULAR else length) for k, v in result.violations.items())


def dense_nearest(
    planner: JointPlanner,
    scene: PlanningScene,
    target: SE2,
    grasps: list[PlanResult],
    limit: float | None = None,
) -> float:
    """Distance (m) to the target of the nearest feasible placement among a dense sampling:
    x, y on a 5 mm grid within ``limit`` (default 0.2 m) of the target, yaws at the target yaw
    and +-0.03 rad, the grasps of ``grasps``, the arm at the placement by IK; feasible by the
    planner's own check. ``inf`` when none is that near."""
    from app.planning.placement import GaussianTargetLikelihood
    from app.planning.planner import _Problem

    c = planner.config
    prob = _Problem(
        scene,
        planner.model.for_object(scene.Z_O),
        GaussianTargetLikelihood(target, 1.0),
        planner.arm,
        c,
    )
    step = 0.005
    a = np.arange(-0.2, 0.2 + 1e-9, step)
    gx, gy = np.meshgrid(a, a, indexing="ij")
    xy = np.column_stack([gx.ravel() + target.x, gy.ravel() + target.y])
    lo, hi = scene.place_region.min, scene.place_region.max
    xy = xy[np.all((xy >= lo) & (xy <= hi), axis=1)]
    d = np.hypot(xy[:, 0] - target.x, xy[:, 1] - target.y)
    keep = d <= (0.2 if limit is None else limit)
    xy, d = xy[keep], d[keep]
    # Nearest first, all grasps and yaws of a distance together: the first feasible is the one.
    rows = [
        (dk, xk, yaw, g)
        for g in grasps
        for yaw in (0.0, -0.03, 0.03)
        for dk, xk in zip(d, xy, strict=True)
    ]
    rows.sort(key=lambda r: r[0])
    for i in range(0, len(rows), 512):
        chunk = rows[i : i + 512]
        xyyaw = torch.tensor([[r[1][0], r[1][1], target.yaw + r[2]] for r in chunk])
        q_g = torch.as_tensor(np.stack([r[3].grasp.q for r in chunk]), dtype=torch.float64)
        s = torch.tensor([[r[3].grasp.preshape] for r in chunk], dtype=torch.float64)
        q_p, ok = planner._place_ik(prob, q_g, xyyaw.to(torch.float64))
        x = torch.cat([q_g, s, q_p], 1)
        worst = torch.stack(list(prob.violations(x).values()), 1).amax(1)
        feas = (ok & (worst <= c.feasibility_tol)).numpy()
        if feas.any():
            return float(min(r[0] for r, f in zip(chunk, feas, strict=True) if f))
    return math.inf


def distance(result: PlanResult, target: SE2) -> float:
    return float(math.hypot(result.place.x_p[0] - target.x, result.place.x_p[1] - target.y))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--generate", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scenes-dir", default="runs/scenes-100")
    parser.add_argument("--cache", default="runs/bench-alpha-cache")
    parser.add_argument("--alpha", type=float, default=10.0, help="alpha of the near-miss count")
    parser.add_argument("--methods", default=",".join(METHODS))
    parser.add_argument("--sweep-scenes", type=int, default=20)
    parser.add_argument("--alphas", default="1,10,100,1000")
    parser.add_argument("--sweep-methods", default="joint")
    parser.add_argument("--near-length", type=float, default=0.005)
    parser.add_argument("--near-angle", type=float, default=0.05)
    parser.add_argument("--grow-tol", type=float, default=0.005)
    parser.add_argument("--perceive-only", action="store_true", help="fill the cache and stop")
    parser.add_argument(
        "--dense", action="store_true", help="the dense-sampling reference on the shipped scenes"
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)

    files = _scene_files(args.generate, args.seed, Path(args.scenes_dir))
    cache = Path(args.cache)
    scenes = {}
    for p in files:
        scenes[p.stem] = _perceived(p, args.seed, cache)
    if args.perceive_only:
        print(f"{sum(v is not None for v in scenes.values())} of {len(files)} scenes perceived")
        return 0

    from app.pipeline import load_grasp_model

    planner = JointPlanner(load_grasp_model(), PlannerConfig(seed=args.seed))
    t0 = time.perf_counter()
    # Near misses at the benchmark's alpha.
    methods = args.methods.split(",")
    near = {m: {"shipped": [], "generated": [], "infeasible": 0, "restored": 0} for m in methods}
    n_shipped = len(files) - args.generate
    for i, (name, item) in enumerate(scenes.items()):
        if item is None:
            continue
        scene, target = item
        group = "shipped" if i < n_shipped else "generated"
        for m in methods:
            r = planner.plan(scene, PlanRequest(target, args.alpha, m))
            near[m]["infeasible"] += int(not r.feasible)
            near[m]["restored"] += int(r.feasible and getattr(r, "restored", False))
            if near_miss(r, args.near_length, args.near_angle):
                worst = max(r.violations, key=r.violations.get)
                near[m][group].append(f"{name} ({worst} {r.violations[worst]:.4f})")
    # The alpha sweep.
    alphas = [float(a) for a in args.alphas.split(",")]
    sweep_names = list(scenes)[: n_shipped + args.sweep_scenes]
    sweep = []
    for m in args.sweep_methods.split(","):
        for name in sweep_names:
            item = scenes[name]
            if item is None:
                continue
            scene, target = item
            row = {"scene": name, "method": m, "feasible": [], "distance": [], "yaw": []}
            for a in alphas:
                r = planner.plan(scene, PlanRequest(target, a, m))
                last = r
                row["feasible"].append(bool(r.feasible))
                row["distance"].append(distance(r, target))
                dyaw = math.remainder(float(r.place.x_p[2]) - target.yaw, 2 * math.pi)
                row["yaw"].append(abs(dyaw))
            row["error"] = [
                math.hypot(d, y) for d, y in zip(row["distance"], row["yaw"], strict=True)
            ]
            lost = farther = farther_e = 0
            for k in range(1, len(alphas)):
                if row["feasible"][k - 1] and not row["feasible"][k]:
                    lost += 1
                if (
                    row["feasible"][k - 1]
                    and row["feasible"][k]
                    and row["distance"][k] > row["distance"][k - 1] + args.grow_tol
                ):
                    farther += 1
                if (
                    row["feasible"][k - 1]
                    and row["feasible"][k]
                    and row["error"][k] > row["error"][k - 1] + args.grow_tol
                ):
                    farther_e += 1
            row["lost"], row["farther"], row["farther_e"] = lost, farther, farther_e
            row["dense"] = None
            if args.dense and sweep_names.index(name) < n_shipped:
                seq = planner.plan(scene, PlanRequest(target, alphas[-1], "sequential"))
                # Only what could be nearer than the plan: the sampling stops at the first.
                limit = row["distance"][-1] + 1e-6
                row["dense"] = dense_nearest(planner, scene, target, [last, seq], limit=limit)
            sweep.append(row)
    elapsed = time.perf_counter() - t0

    out = {
        "generated": args.generate,
        "seed": args.seed,
        "alpha": args.alpha,
        "near_length": args.near_length,
        "near_angle": args.near_angle,
        "near_misses": near,
        "alphas": alphas,
        "sweep": sweep,
        "elapsed_s": elapsed,
    }
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    n_gen = sum(1 for i, v in enumerate(scenes.values()) if v is not None and i >= n_shipped)
    print(
        f"Near misses refused (infeasible, best start within {args.near_length * 1000:g} mm / "
        f"{args.near_angle:g} rad), alpha {args.alpha:g}, {n_shipped} shipped + {n_gen} "
        f"generated scenes (seed {args.seed}):\n"
    )
    print("| method | near misses, shipped | near misses, generated | infeasible | restored |")
    print("|---|---:|---:|---:|---:|")
    for m, v in near.items():
        print(
            f"| {m} | {len(v['shipped'])} | {len(v['generated'])} | {v['infeasible']} | "
            f"{v['restored']} |"
        )
    for m, v in near.items():
        for s in v["shipped"] + v["generated"]:
            print(f"- {m}: {s}")
    steps = " -> ".join(f"{a:g}" for a in alphas)
    print(f"\nAlpha sweep ({steps}), joint: distance of x_p to the target (m) / |yaw error|")
    print("(rad); x: no feasible plan; dense: the nearest feasible placement of a dense sampling")
    print("(5 mm grid, 3 yaws, the last plan's grasp and the sequential plan's):\n")
    head = " | ".join(f"alpha {a:g}" for a in alphas)
    print(f"| scene | method | {head} | lost | farther | farther in e | dense |")
    print("|---|---|" + "---|" * len(alphas) + "---:|---:|---:|---:|")
    for r in sweep:
        cells = " | ".join(
            (f"{d:.3f} / {y:.3f}" if f else f"x ({d:.3f})")
            for f, d, y in zip(r["feasible"], r["distance"], r["yaw"], strict=True)
        )
        dense = "" if r.get("dense") is None else f"{r['dense']:.3f}"
        print(
            f"| {r['scene']} | {r['method']} | {cells} | {r['lost']} | {r['farther']} | "
            f"{r['farther_e']} | {dense} |"
        )
    lost = sum(r["lost"] for r in sweep)
    farther = sum(r["farther"] for r in sweep)
    farther_e = sum(r["farther_e"] for r in sweep)
    print(
        f"\n{len(sweep)} sweeps: {lost} plans lost as alpha rose, {farther} steps farther than "
        f"{args.grow_tol * 1000:g} mm in (x, y), {farther_e} in ||e||; {elapsed:.0f} s of "
        "planning."
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
