"""Plan quality of the three methods on a fixed set of scenes (planning only, no execution).

Plans the shipped simulated scenes and the first ``--generate`` scenes of the benchmark
(``generate_scenes(N, seed)``, rendered and perceived as :mod:`scripts.bench_alpha` does and
cached in the same ``--cache``) with every method at ``--alpha`` and writes, per scene and
method, the predicted F, H, F * H, feasibility and the plan time as JSON (``--out``). With
``--against OLD.json`` it compares: per method, the plans whose feasibility changed and whose
predicted F * H dropped by more than ``--tol``, the mean F * H of both runs and their solver
iterations. ``--set FIELD=VALUE`` (repeatable) changes one :class:`PlannerConfig` setting,
nested ones by a dotted path (``al.outer_iterations=3``: the joint solve's outer steps), so a
budget can be compared against the defaults' run.

    .venv/bin/python scripts/plan_quality.py --out runs/quality-new.json \\
        [--against runs/quality-old.json] [--generate 20] [--alpha 10] [--set FIELD=VALUE]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from dataclasses import fields, is_dataclass, replace
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench_alpha import _perceived, _scene_files

from app.planning.planner import METHODS, JointPlanner, PlannerConfig, PlanRequest


def compare(old: dict, new: dict, tol: float) -> dict:
    """Per method: scenes whose feasibility changed, whose F * H dropped by more than
    ``tol``, and the mean F * H (over the plans feasible in both runs) of ``old`` and
    ``new``."""
    out = {}
    for m in METHODS:
        lost, gained, dropped, pairs, its = [], [], [], [], []
        for scene, row in new["scenes"].items():
            a, b = old["scenes"].get(scene, {}).get(m), row.get(m)
            if a is None or b is None:
                continue
            if "iterations" in a and "iterations" in b:
                its.append((a["iterations"], b["iterations"]))
            if a["feasible"] and not b["feasible"]:
                lost.append(scene)
            if b["feasible"] and not a["feasible"]:
                gained.append(scene)
            if a["feasible"] and b["feasible"]:
                pairs.append((a["p_joint"], b["p_joint"]))
                if b["p_joint"] < a["p_joint"] - tol:
                    dropped.append(f"{scene} ({a['p_joint']:.4f} -> {b['p_joint']:.4f})")
        out[m] = {
            "lost_feasibility": lost,
            "gained_feasibility": gained,
            "fh_dropped": dropped,
            "mean_fh_old": statistics.mean(p[0] for p in pairs) if pairs else None,
            "mean_fh_new": statistics.mean(p[1] for p in pairs) if pairs else None,
            "n_both_feasible": len(pairs),
            # solver iterations summed over the scenes both runs planned (when both recorded)
            "iterations_old": sum(i[0] for i in its) if its else None,
            "iterations_new": sum(i[1] for i in its) if its else None,
        }
    return out


def configured(base: PlannerConfig, settings: list[str]) -> PlannerConfig:
    """``base`` with each ``FIELD=VALUE`` of ``settings`` (a dotted path into nested
    settings; the value cast to the field's current type); ValueError names a bad one."""
    for item in settings:
        path, sep, text = item.partition("=")
        if not sep:
            raise ValueError(f"--set {item!r}: expected FIELD=VALUE")
        names = path.split(".")
        chain = [base]
        for name in names:
            if not is_dataclass(chain[-1]) or name not in {f.name for f in fields(chain[-1])}:
                raise ValueError(f"--set {item!r}: no setting {path!r}")
            chain.append(getattr(chain[-1], name))
        old = chain[-1]
        if is_dataclass(old) or not isinstance(old, (bool, int, float)):
            raise ValueError(f"--set {item!r}: {path!r} is not a number")
        try:
            if isinstance(old, bool):
                value = text.lower() in ("1", "true", "yes")
            else:
                value = type(old)(text)
        except ValueError:
            raise ValueError(f"--set {item!r}: {path!r} needs a {type(old).__name__}") from None
        for parent, name in zip(reversed(chain[:-1]), reversed(names), strict=True):
            value = replace(parent, **{name: value})
        base = value
    return base


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--generate", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--alpha", type=float, default=10.0)
    parser.add_argument("--scenes-dir", default="runs/scenes-100")
    parser.add_argument("--cache", default="runs/bench-alpha-cache")
    parser.add_argument("--out", required=True)
    parser.add_argument("--against", default=None)
    parser.add_argument("--tol", type=float, default=1e-3, help="F * H drop counted (absolute)")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    args = parser.parse_args()
    try:
        config = configured(PlannerConfig(seed=args.seed), args.set)
    except ValueError as exc:
        parser.error(str(exc))
    torch.set_num_threads(1)

    from app.pipeline import load_grasp_model

    planner = JointPlanner(load_grasp_model(), config)
    files = _scene_files(args.generate, args.seed, Path(args.scenes_dir))
    result: dict = {
        "alpha": args.alpha,
        "generate": args.generate,
        "settings": args.set,
        "scenes": {},
    }
    for p in files:
        item = _perceived(p, args.seed, Path(args.cache))
        if item is None:
            continue
        scene, target = item
        row = {}
        for m in METHODS:
            r = planner.plan(scene, PlanRequest(target, args.alpha, m))
            row[m] = {
                "feasible": bool(r.feasible),
                "p_grasp": float(r.p_grasp),
                "p_place": float(r.p_place),
                "p_joint": float(r.p_joint),
                "time_s": float(r.timings["total"]),
                "iterations": int(r.iterations),
                "n_restored": int(r.n_restored),
            }
        result["scenes"][p.stem] = row
        print(f"{p.stem}: done", file=sys.stderr)
    Path(args.out).write_text(json.dumps(result, indent=1))
    if args.against:
        old = json.loads(Path(args.against).read_text())
        cmp = compare(old, result, args.tol)
        print(json.dumps(cmp, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
