"""How repeatable the held-out types' trial labels are, and what ROC-AUC they allow.

For each held-out object type and ``--views`` new views (settled, rendered, size-jittered by
``--size-jitter`` as the shipped run's sampled trials), the dataset's unguided grasps of the view
(the sampler's first 10, as ``pnp grasp gen`` tries them) are each carried ``--repeats`` times,
every carry with its own heading and turn direction. Reports the share of grasps whose carries
all agree, the model's ROC-AUC against the first carry's label, and the ROC-AUC of the other
carries' hold rate as the predictor of the first: what a predictor would reach if the carry's
direction were the labels' only noise (an upper bound: the same cloud seen from other true
poses is noise this does not measure).

    .venv/bin/python scripts/bench_grasp_labels.py [--views 40] [--repeats 3] [--seed 123]
        [--weights W] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.sim.grasp_dataset import DatasetConfig, _sample_view, _view_grasps
from app.sim.grasp_trials import run_trial

COMPANION = Path(__file__).resolve().parents[1] / "app/planning/weights/grasp_model_heldout.pt"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--views", type=int, default=40, help="views per held-out object")
    parser.add_argument("--repeats", type=int, default=3, help="carries per grasp (>= 2)")
    parser.add_argument("--size-jitter", type=float, default=0.2)
    parser.add_argument("--seed", type=int, default=123)
    parser.add_argument("--weights", default=None, help="default: the shipped companion")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    if args.views < 1 or args.repeats < 2:
        parser.error("--views must be >= 1 and --repeats >= 2")
    torch.set_num_threads(1)

    from app.pipeline import load_grasp_model
    from app.planning.grasp_metrics import roc_auc

    weights = Path(args.weights) if args.weights else COMPANION
    model = load_grasp_model(weights)
    heldout = list(model.meta.get("heldout_objects") or DatasetConfig().heldout_objects)
    config = DatasetConfig(open_hand="per_grasp", size_jitter=args.size_jitter)
    rng = np.random.default_rng(args.seed)
    labels: list[list[bool]] = []
    predicted: list[float] = []
    objects: list[str] = []
    t0 = time.perf_counter()
    for name in heldout:
        done = 0
        while done < args.views:
            view = _sample_view(name, config, rng)
            chosen = None if view is None else _view_grasps(view, 10, rng, config)
            if chosen is None:
                continue
            T, pre, _, flex, _ = chosen
            scorer = model.for_object(view["cloud"])
            with torch.no_grad():
                theta = scorer.theta_from_world(torch.as_tensor(T), torch.as_tensor(pre))
                p = scorer.success(theta).double().numpy()
            for j in range(len(pre)):
                trial = replace(
                    config.trial, drives=replace(config.trial.drives, proximal_open=flex[j])
                )
                held = [
                    bool(
                        run_trial(
                            view["model"].collision,
                            view["T_world_obj"],
                            T[j],
                            float(pre[j]),
                            trial,
                            object_friction=view["friction"],
                            object_density=view["model"].density,
                            carry_heading=float(rng.uniform(0.0, 2.0 * math.pi)),
                            carry_turn_sign=float(rng.choice((-1.0, 1.0))),
                        ).success
                    )
                    for _ in range(args.repeats)
                ]
                labels.append(held)
                predicted.append(float(p[j]))
                objects.append(name)
            done += 1
            print(f"{name}: {done}/{args.views} views, {len(labels)} grasps", file=sys.stderr)

    L = np.asarray(labels, dtype=np.float64)
    P = np.asarray(predicted)
    names = np.asarray(objects)

    def measures(m: np.ndarray) -> dict:
        first, others = L[m, 0], L[m, 1:].mean(axis=1)
        two_class = 0.0 < first.mean() < 1.0
        return {
            "grasps": int(m.sum()),
            "first_carry_success_rate": float(first.mean()),
            "all_carries_agree": float(np.mean(L[m].min(axis=1) == L[m].max(axis=1))),
            "model_roc_auc": roc_auc(first, P[m]) if two_class else math.nan,
            "other_carries_roc_auc": roc_auc(first, others) if two_class else math.nan,
        }

    out = {
        "overall": measures(np.ones(len(P), dtype=bool)),
        "objects": {n: measures(names == n) for n in heldout},
        "views_per_object": args.views,
        "repeats": args.repeats,
        "weights": str(weights),
        "seconds": time.perf_counter() - t0,
    }
    if args.json:
        print(json.dumps(out))
        return 0
    print(
        "| held-out object | grasps | held (first carry) | all carries agree | model ROC-AUC "
        "| other carries' ROC-AUC |"
    )
    print("|---|---:|---:|---:|---:|---:|")
    for n, d in [*out["objects"].items(), ("all", out["overall"])]:
        print(
            f"| {n} | {d['grasps']} | {d['first_carry_success_rate']:.1%} "
            f"| {d['all_carries_agree']:.1%} | {d['model_roc_auc']:.3f} "
            f"| {d['other_carries_roc_auc']:.3f} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
