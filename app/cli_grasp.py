"""``pnp grasp ...``: the simulated grasp dataset and the learned grasp model.

``register(subparsers)`` adds the ``grasp`` command group to the top-level ``pnp`` parser:

* ``pnp grasp gen --out DIR --trials N --workers W --seed S [--json]``: generate (or resume) a
  dataset of simulated Reflex grasp trials and merge it into ``DIR/grasps.npz``.

Also runnable on its own: ``python -m app.cli_grasp grasp gen ...``.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from app.errors import PnpError

__all__ = ["main", "register"]


def _cmd_gen(args: argparse.Namespace) -> int:
    from app.sim.grasp_dataset import DatasetConfig, generate_dataset

    if args.trials < 1:
        raise PnpError(f"--trials: must be >= 1, got {args.trials}")
    if args.workers < 1:
        raise PnpError(f"--workers: must be >= 1, got {args.workers}")
    config = DatasetConfig() if args.chunk is None else DatasetConfig(chunk_trials=args.chunk)
    summary = generate_dataset(
        Path(args.out),
        args.trials,
        workers=args.workers,
        seed=args.seed,
        config=config,
        progress=not args.no_progress,
    )
    if args.json:
        print(json.dumps(summary.to_dict(), indent=2))
        return 0
    print(
        f"{summary.n_trials} trials over {summary.n_views} views -> {summary.path}\n"
        f"positives {summary.n_positive} ({100 * summary.positive_rate:.1f} %), "
        f"chunks {summary.chunks_total} ({summary.chunks_skipped} already on disk), "
        f"{summary.wall_s:.0f} s, {summary.trials_per_hour:.0f} trials/hour"
    )
    width = max(len(k) for k in summary.per_object)
    for name, d in summary.per_object.items():
        print(f"  {name:<{width}}  {d['trials']:>7d} trials  {100 * d['positive_rate']:5.1f} %")
    print("outcomes: " + ", ".join(f"{k} {v}" for k, v in summary.reasons.items()))
    return 0


def register(subparsers, parser_class: type[argparse.ArgumentParser] | None = None) -> None:
    """Add ``grasp gen`` (and the other ``grasp`` commands) to ``pnp``'s subparsers."""
    kw = {} if parser_class is None else {"parser_class": parser_class}
    grasp = subparsers.add_parser("grasp", help="simulated grasp data and the grasp model")
    gsub = grasp.add_subparsers(dest="grasp_command", required=True, **kw)

    p = gsub.add_parser("gen", help="generate (or resume) a simulated grasp dataset")
    p.add_argument("--out", required=True, help="output folder (chunks, manifest, grasps.npz)")
    p.add_argument("--trials", type=int, required=True, help="number of grasp trials")
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--chunk", type=int, default=None, help="trials per chunk file (default 100)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_gen)


def main(argv: Sequence[str] | None = None) -> int:
    """Stand-alone entry point (``python -m app.cli_grasp grasp gen ...``)."""
    parser = argparse.ArgumentParser(prog="pnp")
    sub = parser.add_subparsers(dest="command", required=True)
    register(sub)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except PnpError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
