"""``pnp grasp ...``: the simulated grasp dataset and the learned grasp model.

``register(subparsers)`` adds the ``grasp`` command group to the top-level ``pnp`` parser:

* ``pnp grasp gen --out DIR --trials N --workers W --seed S [--ray [ADDRESS]] [--guide W]
  [--json]``: generate (or resume) a dataset of simulated Reflex grasp trials and merge it into
  ``DIR/grasps.npz``; with ``--ray`` the chunks are Ray tasks (:mod:`app.distributed`); with
  ``--guide`` each view's trials are the grasps that model rates best.
* ``pnp grasp mine --out DIR [--weights W] [--scenes N] [--seed S] [--per-scene K]
  [--workers W] [--json]``: plan generated scenes and try the planner's own grasps as trials
  (:mod:`app.grasp_mining`), merged into ``DIR/grasps.npz`` (resumable).
* ``pnp grasp train --data DIR [DIR ...] --out WEIGHTS [--epochs E] [--seed S] [--split-seed S]
  [--mirror] [--local-points N] [--json]``:
  train the classifier and prior on the datasets' training split.
* ``pnp grasp ensemble --members W1 W2 [...] --out WEIGHTS [--json]``: join trained models into
  one weights file whose F is the mean of theirs.
* ``pnp grasp eval --data DIR [--weights W] [--json] [--plots DIR]``: metrics on the held-out
  objects and the held-out trials (views) of the training objects.
* ``pnp grasp show NAME --out FILE.png [--weights W]``: render a view of library object NAME,
  score grasp candidates sampled from its cloud, and draw the best ones.

Also runnable on its own: ``python -m app.cli_grasp grasp gen ...``.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from app.distributed import RayConfig, add_ray_argument
from app.errors import PnpError

__all__ = ["main", "register"]


def _names(text: str) -> tuple[str, ...]:
    """A comma-separated list of names (``--objects``, ``--heldout``); "" is none."""
    return tuple(n.strip() for n in text.split(",") if n.strip())


def _cmd_gen(args: argparse.Namespace) -> int:
    from app.sim.grasp_dataset import DatasetConfig, generate_dataset

    if args.trials < 1:
        raise PnpError(f"--trials: must be >= 1, got {args.trials}")
    if args.workers < 1:
        raise PnpError(f"--workers: must be >= 1, got {args.workers}")
    kw: dict = {}
    if args.chunk is not None:
        kw["chunk_trials"] = args.chunk
    if args.objects:
        # DatasetConfig names the unknown types and the valid ones.
        objects = _names(args.objects)
        kw["objects"] = objects
        kw["heldout_objects"] = tuple(h for h in DatasetConfig().heldout_objects if h in objects)
    if args.size_jitter is not None:
        kw["size_jitter"] = args.size_jitter
    kw["open_hand"] = args.open_hand
    if args.clutter is not None:
        if not 0.0 <= args.clutter <= 1.0:
            raise PnpError(f"--clutter: must be within [0, 1], got {args.clutter}")
        from app.sim.grasp_clutter import ClutterConfig

        kw["clutter"] = ClutterConfig(share=args.clutter)
    if args.heldout is not None:
        kw["heldout_objects"] = _names(args.heldout)
    if args.guide is not None:
        from app.errors import InputError
        from app.planning.grasp_model import GraspModel
        from app.sim.grasp_dataset import GuideConfig

        try:
            GraspModel.load(args.guide)  # a readable model, before any worker starts
        except InputError as e:
            raise PnpError(f"--guide: {e.message}") from e
        pool = GuideConfig().pool if args.guide_pool is None else args.guide_pool
        if pool < 1:
            raise PnpError(f"--guide-pool: must be >= 1, got {pool}")
        kw["guide"] = GuideConfig(args.guide, pool=pool, clear_table=args.guide_clear_table)
    elif args.guide_pool is not None or args.guide_clear_table:
        flag = "--guide-pool" if args.guide_pool is not None else "--guide-clear-table"
        raise PnpError(f"{flag}: needs --guide")
    config = DatasetConfig(**kw)
    summary = generate_dataset(
        Path(args.out),
        args.trials,
        workers=args.workers,
        seed=args.seed,
        config=config,
        progress=not args.no_progress,
        ray=RayConfig.from_flag(args.ray),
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


def _cmd_mine(args: argparse.Namespace) -> int:
    from app.grasp_mining import MiningConfig, mine

    config = MiningConfig(
        scenes=args.scenes,
        seed=args.seed,
        grasps_per_scene=args.per_scene,
        open_hand=args.open_hand,
        in_scene=args.in_scene,
        workers=args.workers,
    )

    def progress(done: int, total: int) -> None:
        if not args.json:
            print(f"\rscenes {done}/{total}", end="", file=sys.stderr, flush=True)

    summary = mine(Path(args.out), Path(args.weights), config, progress)
    if args.json:
        from dataclasses import asdict

        print(json.dumps(asdict(summary), indent=2))
        return 0
    rate = 100.0 * summary.successes / max(summary.trials, 1)
    print(
        f"\n{summary.trials} trials of the planner's grasps on {summary.scenes} scenes "
        f"({summary.skipped} skipped) -> {summary.dataset}\n"
        f"successes {summary.successes} ({rate:.1f} %), mean predicted F "
        f"{summary.mean_predicted:.3f}, {summary.seconds:.0f} s\n"
        "outcomes: " + ", ".join(f"{k} {v}" for k, v in summary.reasons.items() if v)
    )
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    from app.planning.grasp_model import GraspModelConfig
    from app.planning.grasp_training import TrainConfig
    from app.sim.grasp_dataset import concat_datasets, load_dataset
    from app.sim.grasp_learning import split_dataset, train_on_dataset, with_heldout

    if args.epochs < 1:
        raise PnpError(f"--epochs: must be >= 1, got {args.epochs}")
    if args.local_points < 0:
        raise PnpError(f"--local-points: must be >= 0, got {args.local_points}")
    data = concat_datasets([load_dataset(Path(d)) for d in args.data])
    if args.heldout is not None:
        data = with_heldout(data, _names(args.heldout))
    split = split_dataset(data, seed=args.split_seed)
    config = TrainConfig(
        epochs=args.epochs,
        seed=args.seed,
        num_threads=args.threads,
        mirror=args.mirror,
        model=GraspModelConfig(local_points=args.local_points),
    )

    def progress(p) -> None:
        if not args.json:
            print(
                f"epoch {p.epoch}/{p.epochs}  "
                f"train {p.train_loss:.4f}  val {p.val_loss:.4f}  val AUC {p.val_auc:.3f}  "
                f"{p.seconds:.0f} s",
                file=sys.stderr,
                flush=True,
            )

    model, report = train_on_dataset(data, config, split, progress)
    model.meta["split_seed"] = args.split_seed
    out = Path(args.out)
    model.save(out)
    summary = {
        "out": str(out),
        "train_trials": len(split.train),
        "heldout_trials": len(split.heldout_trials),
        "heldout_object_trials": len(split.heldout_objects),
        "report": report.to_dict(),
    }
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        va = report.val_after.to_dict() if report.val_after else {}
        print(
            f"trained on {len(split.train)} trials ({report.n_train_views} views), best epoch "
            f"{report.best_epoch}/{report.epochs_run}, {report.seconds:.0f} s -> {out}\n"
            f"validation: AUC {va.get('roc_auc')}, accuracy {va.get('accuracy')}, "
            f"temperature {report.temperature:.3f}"
        )
    return 0


def _fmt(v) -> str:
    return "-" if v is None else (f"{v:.3f}" if isinstance(v, float) else str(v))


def _cmd_eval(args: argparse.Namespace) -> int:
    from app.planning.grasp_model import GraspModel
    from app.sim.grasp_dataset import load_dataset
    from app.sim.grasp_learning import evaluate_on_dataset, plot_evaluation, split_dataset

    data = load_dataset(Path(args.data))
    model = GraspModel.load(Path(args.weights))
    metrics, preds = evaluate_on_dataset(model, data, split_dataset(data, seed=args.seed))
    plots = [str(p) for p in plot_evaluation(preds, Path(args.plots))] if args.plots else []
    if args.json:
        print(json.dumps({**metrics, "plots": plots}, indent=2))
        return 0
    keys = ("roc_auc", "accuracy", "brier", "ece", "n", "n_success")
    print("split            " + "  ".join(f"{k:>9}" for k in keys))
    for name, m in metrics.items():
        print(f"{name:<16} " + "  ".join(f"{_fmt(m[k]):>9}" for k in keys))
    for p in plots:
        print(f"wrote {p}")
    return 0


def _cmd_ensemble(args: argparse.Namespace) -> int:
    from app.planning.grasp_model import GraspModel

    if len(args.members) < 2:
        raise PnpError(
            f"--members: an ensemble needs at least 2 weights files, got {len(args.members)}"
        )
    model = GraspModel.ensemble_of([GraspModel.load(Path(w)) for w in args.members])
    model.meta["ensemble_members"] = [str(w) for w in args.members]
    model.save(Path(args.out))
    info = {"out": str(args.out), "members": [str(w) for w in args.members]}
    print(json.dumps(info) if args.json else f"{len(args.members)} members -> {args.out}")
    return 0


def _cmd_show(args: argparse.Namespace) -> int:
    from app.sim.grasp_show import show_object_grasps

    info = show_object_grasps(
        args.name, Path(args.out), weights=Path(args.weights), seed=args.seed, n=args.candidates
    )
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        print(
            f"{info['object']}: {info['n_points']} cloud points, {info['n_candidates']} "
            f"candidates, best predicted success {info['best_success']:.3f} -> {info['out']}"
        )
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
    add_ray_argument(p, "chunks")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--chunk", type=int, default=None, help="trials per chunk file (default 100)")
    p.add_argument(
        "--objects",
        default=None,
        help="comma-separated object types: library presets, random_box, random_cylinder "
        "(default: every preset)",
    )
    p.add_argument(
        "--heldout",
        default=None,
        help="comma-separated held-out presets (default: sugar_box,tomato_soup_can)",
    )
    p.add_argument(
        "--size-jitter",
        type=float,
        default=None,
        help="object variety: each dimension of a view's preset scaled by a factor in "
        "[1 - F, 1 + F] (F <= 0.3; default 0: the presets as they are)",
    )
    p.add_argument(
        "--open-hand",
        choices=("per_grasp", "straight"),
        default="per_grasp",
        help="how each trial opens the hand: as the robot does, straight or spread per grasp "
        "(default), or every trial straight (the datasets made before the per-grasp open hand)",
    )
    p.add_argument(
        "--clutter",
        type=float,
        default=None,
        help="share of views with 1-3 neighbour objects that hide part of the cloud and can "
        "block the hand (default 0: every object alone on the table)",
    )
    p.add_argument(
        "--guide",
        default=None,
        metavar="WEIGHTS",
        help="model-guided trials: each view's trials are the grasps this model rates best "
        "among --guide-pool candidates and 100 samples of its prior (default: the sampler's)",
    )
    p.add_argument(
        "--guide-pool",
        type=int,
        default=None,
        help="with --guide: sampler candidates scored per view (default 200)",
    )
    p.add_argument(
        "--guide-clear-table",
        action="store_true",
        help="with --guide: rank only the grasps whose hand clears the table as the planner "
        "requires (the others it never chooses)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_gen)

    from app.sim.grasp_learning import DEFAULT_WEIGHTS

    p = gsub.add_parser("mine", help="try the planner's own grasps on generated scenes")
    p.add_argument("--out", required=True, help="output folder (scenes, chunks, grasps.npz)")
    p.add_argument("--weights", default=str(DEFAULT_WEIGHTS), help="the planner's weights (.pt)")
    p.add_argument("--scenes", type=int, default=400, help="generated scenes (default 400)")
    p.add_argument("--seed", type=int, default=1, help="scene seed (the benchmark's is 0)")
    p.add_argument("--per-scene", type=int, default=8, help="distinct grasps per scene")
    p.add_argument(
        "--open-hand",
        choices=("per_grasp", "straight"),
        default="per_grasp",
        help="each trial opens the hand as its plan would (default) or straight",
    )
    p.add_argument(
        "--in-scene",
        action="store_true",
        help="try each grasp with the scene's other objects on the table (a hand pressing on "
        "one fails it); default: the pick object alone",
    )
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_mine)

    p = gsub.add_parser("train", help="train the grasp model on a generated dataset")
    p.add_argument(
        "--data",
        required=True,
        nargs="+",
        help="dataset folders (or their grasps.npz), e.g. the sampled trials and a mining run",
    )
    p.add_argument("--out", required=True, help="weights file to write (.pt)")
    p.add_argument(
        "--heldout",
        default=None,
        help="comma-separated object types kept out of training (default: the data's, "
        'sugar_box,tomato_soup_can; "" trains on every type)',
    )
    p.add_argument("--epochs", type=int, default=30)
    p.add_argument(
        "--seed", type=int, default=0, help="seeds the training (weights, batches, validation)"
    )
    p.add_argument(
        "--split-seed",
        type=int,
        default=0,
        help="seeds the held-out trials' views (default 0, as pnp grasp eval's --seed)",
    )
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument(
        "--mirror",
        action="store_true",
        help="also train on each view's mirror images (better held-out ranking of candidates, "
        "worse optimised plans: see README)",
    )
    p.add_argument(
        "--local-points",
        type=int,
        default=0,
        help="occupied cells the classifier also reads in each grasp's palm frame "
        "(default 0: the voxel trunk only)",
    )
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_train)

    p = gsub.add_parser("ensemble", help="join trained grasp models into one (mean F)")
    p.add_argument("--members", nargs="+", required=True, help="weights files (.pt), >= 2")
    p.add_argument("--out", required=True, help="weights file to write (.pt)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_ensemble)

    p = gsub.add_parser("eval", help="evaluate grasp weights on a dataset's held-out splits")
    p.add_argument("--data", required=True, help="dataset folder (or its grasps.npz)")
    p.add_argument("--weights", default=str(DEFAULT_WEIGHTS), help="weights file (.pt)")
    p.add_argument("--seed", type=int, default=0, help="the split's seed (as in train)")
    p.add_argument("--plots", default=None, help="folder for ROC / reliability plots")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_eval)

    p = gsub.add_parser("show", help="draw scored grasp candidates on a library object")
    p.add_argument("name", help="library preset, e.g. mustard_bottle")
    p.add_argument("--out", required=True, help="image file to write (.png)")
    p.add_argument("--weights", default=str(DEFAULT_WEIGHTS), help="weights file (.pt)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--candidates", type=int, default=200)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_show)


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
