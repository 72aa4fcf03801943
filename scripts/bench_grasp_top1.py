"""Top-1 grasp success on held-out objects, re-simulated (not predicted).

For each held-out object type of the grasp dataset and ``--poses`` random rest poses and yaws:
settle the object alone on the table in SAPIEN, render one simulated D455 view of it, sample
``--candidates`` grasp candidates from that partial-view cloud (the generator's sampler) plus
samples of the model's MDN prior, score them all with the classifier, and run the single
top-scored grasp as a fresh SAPIEN trial, its hand opened as the robot opens it
(``--open-hand per_grasp``, the default: straight or spread by
:func:`app.planning.arm.open_flex_for` on the view's cloud and its unseen side; ``straight``:
every grasp straight, the hand of the data made before 2026-12-20). Prints the success rate per
object and overall (``--json``: one object).

How repeatable a label is: ``--repeats R`` runs each re-simulated grasp ``R`` times, the first as
above and the others with other carry headings and turn directions (drawn from a generator of
their own, so the first trials and the top-1 rate are those of ``--repeats 1``), and reports the
mean hold rate of the top-1 grasps over the ``R`` carries and the share that held in all of them.
``--top K`` re-simulates the ``K`` best-scored grasps of each view (``R`` times each) and reports
how often the best of them (by its hold rate over the ``R`` carries) holds: what a perfect
re-ranking of the model's ``K`` best would reach.

Ranked as the planner ranks: ``--rank planner`` picks by the planner's grasp objective
(``w_grasp log F + w_prior log prior``, :class:`app.planning.planner.PlannerConfig`, each model
with its own prior) instead of ``F`` alone; ``mean F`` still ranks by the members' mean F.

The grasps the planner may choose: ``--clear-table`` ranks only the candidates whose hand
clears the table as the planner's constraints require (closed and open, the guided trials' rule:
:func:`app.sim.grasp_dataset.clear_of_table`); the views and their candidates are the same as
without it, so the two top-1 rates pair.

How much a gentler carry holds: ``--careful`` carries every re-simulated grasp at the careful
carry (:data:`app.robot.model.CAREFUL_CARRY_LIMITS`, half speed: what the executor does with a
plan the model rates low) instead of the full carry the labels are made with; the same views
and picks.

How much of a failure is the solver's: ``--position-iterations N`` re-simulates the picks with
N PhysX position iterations instead of the trials' (and the executor's) 20, whose contacts let a
held object creep (a held cylinder about 4 mm at 20, under a millimetre at 50); the same views
and picks. A diagnostic: the labels and the executor stay at 20.

Other models on the same views: ``--compare W2 [W3 ...]`` scores the same candidates (the
first model's prior samples among them) with each further model and with the mean F of all of
them, and re-simulates each one's top-1 too (a grasp two of them pick is carried once), so their
top-1 rates are paired with the first model's (``compare`` in the output).

    .venv/bin/python scripts/bench_grasp_top1.py [--poses 25] [--candidates 200] [--seed 1]
        [--open-hand per_grasp|straight] [--repeats 1] [--top 1] [--clear-table] [--careful]
        [--position-iterations 20] [--rank F|planner] [--compare W2 ...]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.sim.grasp_dataset import (
    OPEN_HANDS,
    DatasetConfig,
    _open_flex,
    _sample_view,
    clear_of_table,
)
from app.sim.grasp_trials import run_trial


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--poses", type=int, default=25, help="views per held-out object")
    parser.add_argument("--candidates", type=int, default=200)
    parser.add_argument("--prior-samples", type=int, default=100)
    parser.add_argument("--seed", type=int, default=1, help="differs from the dataset's seed")
    parser.add_argument("--weights", default=None)
    parser.add_argument("--open-hand", choices=OPEN_HANDS, default="per_grasp")
    parser.add_argument("--repeats", type=int, default=1, help="carries per re-simulated grasp")
    parser.add_argument("--top", type=int, default=1, help="best-scored grasps re-simulated")
    parser.add_argument("--compare", nargs="+", default=[], help="further weights, paired")
    parser.add_argument(
        "--clear-table", action="store_true", help="rank only grasps the planner may choose"
    )
    parser.add_argument(
        "--rank",
        choices=("F", "planner"),
        default="F",
        help="rank by F (default) or by the planner's grasp objective (log F and the prior)",
    )
    parser.add_argument("--careful", action="store_true", help="carry at the careful carry")
    parser.add_argument(
        "--position-iterations", type=int, default=None, help="PhysX position iterations"
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    if args.repeats < 1 or args.top < 1:
        parser.error("--repeats and --top must be >= 1")
    if args.position_iterations is not None and args.position_iterations < 1:
        parser.error("--position-iterations must be >= 1")
    torch.set_num_threads(1)

    from app.pipeline import load_grasp_model
    from app.sim.grasp_candidates import sample_candidates

    model = load_grasp_model(Path(args.weights) if args.weights else None)
    heldout = list(model.meta.get("heldout_objects") or DatasetConfig().heldout_objects)
    config = DatasetConfig(open_hand=args.open_hand)
    if args.position_iterations is not None:
        trial = replace(config.trial, position_iterations=args.position_iterations)
        config = replace(config, trial=trial)
    if args.careful:
        from app.robot.model import CAREFUL_CARRY_LIMITS

        config = replace(config, trial=replace(config.trial, carry=CAREFUL_CARRY_LIMITS))
    rng = np.random.default_rng(args.seed)
    rng_more = np.random.default_rng(args.seed + 7919)  # the extra carries' own draws
    results: dict[str, list[bool]] = {}
    predicted: dict[str, list[float]] = {}
    hold_rate: dict[str, list[float]] = {}  # top-1, over the carries
    best_of_top: dict[str, list[float]] = {}  # the best of the top K, over the carries
    reasons: dict[str, int] = {}  # of the top-1 grasps' failed carries
    others = [load_grasp_model(Path(w)) for w in args.compare]
    scorer_names = [str(w) for w in args.compare] + (["mean F"] if others else [])
    compared: dict[str, list[bool]] = {n: [] for n in scorer_names}
    n_clear: list[int] = []  # --clear-table: candidates left per view
    t0 = time.perf_counter()
    for name in heldout:
        results[name], predicted[name] = [], []
        hold_rate[name], best_of_top[name] = [], []
        while len(results[name]) < args.poses:
            view = _sample_view(name, config, rng)
            if view is None:
                continue
            cloud = view["cloud"]
            scorer = model.for_object(cloud)
            cands = sample_candidates(cloud, args.candidates, rng, config.candidates)
            with torch.no_grad():
                theta_c = scorer.theta_from_world(
                    torch.as_tensor(cands.T_world_palm), torch.as_tensor(cands.preshape)
                )
                theta_p = scorer.sample(args.prior_samples, seed=int(rng.integers(1 << 31)))
                theta = torch.cat([theta_c.to(theta_p.dtype), theta_p], 0)
                scorers = [scorer, *(m.for_object(cloud) for m in others)]
                F = [sc.success(theta).double().numpy() for sc in scorers]
                S = [_rank_score(sc, theta, f, args.rank) for sc, f in zip(scorers, F, strict=True)]
            p = F[0]
            if len(F) > 1:  # the members' mean F ranks for "mean F"
                S.append(_rank_score(None, theta, np.mean(F, axis=0), "F"))
            if args.clear_table:
                clear = _clear(scorer, theta, view, config)
                n_clear.append(int(clear.sum()))
                if not clear.any():
                    continue
                S = [np.where(clear, q, -np.inf) for q in S]
            ranked = np.argsort(-S[0], kind="stable")[: args.top]
            carried: dict[int, bool] = {}  # grasp index -> held (its first carry)
            rates = []
            for rank, best in enumerate(ranked):
                held = []
                for r in range(args.repeats):
                    g = rng if (rank == 0 and r == 0) else rng_more
                    trial = _carry(scorer, theta[best], view, config, g)
                    held.append(bool(trial.success))
                    if rank == 0 and not trial.success:
                        reasons[trial.reason] = reasons.get(trial.reason, 0) + 1
                carried[int(best)] = held[0]
                if rank == 0:
                    results[name].append(held[0])
                    predicted[name].append(float(p[best]))
                    hold_rate[name].append(float(np.mean(held)))
                rates.append(float(np.mean(held)))
            best_of_top[name].append(max(rates))
            if others:
                picks = [int(np.argmax(q)) for q in S[1:]]
                for n, i in zip(scorer_names, picks, strict=True):
                    if i not in carried:
                        carried[i] = bool(_carry(scorer, theta[i], view, config, rng_more).success)
                    compared[n].append(carried[i])
            print(
                f"{name}: {len(results[name])}/{args.poses} success={results[name][-1]}"
                f" hold={hold_rate[name][-1]:.2f} best-of-top={best_of_top[name][-1]:.2f}",
                file=sys.stderr,
            )
    from app.bench.stats import wilson_interval

    per = {
        n: {
            "trials": len(v),
            "success_rate": float(np.mean(v)),
            "success_ci95": list(wilson_interval(int(np.sum(v)), len(v))),
            "mean_predicted": float(np.mean(predicted[n])),
            "mean_hold_rate": float(np.mean(hold_rate[n])),
            "held_every_carry": float(np.mean(np.asarray(hold_rate[n]) == 1.0)),
            "best_of_top_hold_rate": float(np.mean(best_of_top[n])),
        }
        for n, v in results.items()
    }
    rates_all = [x for v in hold_rate.values() for x in v]
    best_all = [x for v in best_of_top.values() for x in v]
    allv = [x for v in results.values() for x in v]
    out = {
        "objects": per,
        "overall_success_rate": float(np.mean(allv)),
        "overall_success_ci95": list(wilson_interval(int(np.sum(allv)), len(allv))),
        "trials": len(allv),
        "candidates": args.candidates,
        "prior_samples": args.prior_samples,
        "open_hand": args.open_hand,
        "repeats": args.repeats,
        "top": args.top,
        "mean_hold_rate": float(np.mean(rates_all)),
        "held_every_carry": float(np.mean(np.asarray(rates_all) == 1.0)),
        "best_of_top_hold_rate": float(np.mean(best_all)),
        "top1_failure_reasons": dict(sorted(reasons.items())),
        "clear_table": args.clear_table,
        "careful": args.careful,
        "rank": args.rank,
        "position_iterations": config.trial.position_iterations,
        "clear_candidates_median": float(np.median(n_clear)) if n_clear else None,
        "views_without_clear_candidates": int(sum(n == 0 for n in n_clear)),
        "compare": {n: _paired(allv, v) for n, v in compared.items()},
        "seconds": time.perf_counter() - t0,
    }
    if args.json:
        print(json.dumps(out))
        return 0

    def ci(c) -> str:
        return f"[{c[0]:.0%}, {c[1]:.0%}]"

    print("| held-out object | top-1 trials | re-simulated success (95 % CI) | mean predicted F |")
    print("|---|---|---|---|")
    for n, d in per.items():
        print(
            f"| {n} | {d['trials']} | {d['success_rate']:.0%} {ci(d['success_ci95'])} "
            f"| {d['mean_predicted']:.2f} |"
        )
    print(
        f"| all | {out['trials']} | {out['overall_success_rate']:.0%} "
        f"{ci(out['overall_success_ci95'])} | |"
    )
    for n, d in out["compare"].items():
        print(
            f"{n}: top-1 {d['success_rate']:.0%} {ci(d['success_ci95'])} on the same views "
            f"(wins / losses against the first: {d['wins']} / {d['losses']})"
        )
    if args.repeats > 1 or args.top > 1:
        print(
            f"\nover {args.repeats} carries per grasp: top-1 holds {out['mean_hold_rate']:.0%} of "
            f"them, {out['held_every_carry']:.0%} of the top-1 grasps hold in every one; the "
            f"best of the top {args.top} holds {out['best_of_top_hold_rate']:.0%}; the top-1's "
            f"failed carries: {out['top1_failure_reasons']}"
        )
    return 0


def _rank_score(scorer, theta, F: np.ndarray, rank: str) -> np.ndarray:
    """What picks the top-1 among grasps ``theta`` ``(n, 10)`` of predicted success ``F``
    ``(n,)``: ``F`` itself, or the planner's grasp objective ``w_grasp log F + w_prior log
    prior`` (:class:`app.planning.planner.PlannerConfig`, the scorer's prior)."""
    if rank == "F":
        return F
    from app.planning.planner import PlannerConfig

    c = PlannerConfig()
    with torch.no_grad():
        log_prior = scorer.log_prior(theta).double().numpy()
    return c.w_grasp * np.log(F) + c.w_prior * log_prior


def _clear(scorer, theta, view, config) -> np.ndarray:
    """``(n,)`` whether each grasp ``theta`` ``(n, 10)`` clears the table as the planner
    requires, its hand opened as :func:`_carry` opens it."""
    with torch.no_grad():
        T_palm, s = scorer.world_from_theta(theta.double())
    T, pre = T_palm.numpy(), np.clip(s.numpy(), 0.0, np.pi / 2)
    flex = np.asarray(_open_flex(T, pre, view["cloud"], view["T_world_camera"], config))
    return clear_of_table(T, pre, flex, config.trial.table_height)


def _carry(scorer, theta, view, config, rng):
    """One carry of grasp ``theta`` ``(10,)`` of the view (the script's trial: the robot's open
    hand for it, a heading and turn drawn from ``rng``); the :class:`GraspTrial`."""
    with torch.no_grad():
        T_palm, s = scorer.world_from_theta(theta[None].double())
    preshape = float(np.clip(s[0].item(), 0.0, np.pi / 2))
    flex = _open_flex(
        T_palm.numpy(), np.array([preshape]), view["cloud"], view["T_world_camera"], config
    )[0]
    return run_trial(
        view["model"].collision,
        view["T_world_obj"],
        T_palm[0].numpy(),
        preshape,
        replace(config.trial, drives=replace(config.trial.drives, proximal_open=flex)),
        object_friction=view["friction"],
        object_density=view["model"].density,
        carry_heading=float(rng.uniform(0.0, 2.0 * np.pi)),
        carry_turn_sign=float(rng.choice((-1.0, 1.0))),
    )


def _paired(first: list[bool], other: list[bool]) -> dict:
    from app.bench.stats import wilson_interval

    a, b = np.asarray(first), np.asarray(other)
    return {
        "success_rate": float(b.mean()),
        "success_ci95": list(wilson_interval(int(b.sum()), len(b))),
        "wins": int(np.sum(b & ~a)),
        "losses": int(np.sum(a & ~b)),
    }


if __name__ == "__main__":
    raise SystemExit(main())
