"""``pnp simulate`` and ``pnp bench``: run plans in SAPIEN, and benchmark the planners.

``register(subparsers)`` adds two top-level commands to the ``pnp`` parser:

* ``pnp simulate PLAN.json [--json] [--record OUT] [--seed S] [--scene PATH]``: read a plan
  file (:mod:`app.plan_file`), check that it was made for its scene's capture (the same capture
  digest, rendered with the plan's seed ``S``), execute its motion in SAPIEN
  (:func:`app.sim.executor.execute_motion`, objects at the capture's settled poses) and print
  the outcome. ``--record OUT`` writes the sampled states (``.json``, or ``.npz``) for replay;
  ``--scene`` points at the scene file of a scene that is not shipped (a generated one).
* ``pnp bench (--scenes DIR | --generate N) --out DIR [--seed S] [--methods joint,...]
  [--workers W] [--ray [ADDRESS]] [--json]``: the benchmark of :mod:`app.bench.runner`
  (resumes from ``DIR``); with ``--ray`` the runs are Ray tasks (:mod:`app.distributed`); with
  ``--rearrange K [--reference DIR]`` the sequence benchmark of :mod:`app.bench.rearrange` (K
  chained tasks per scene, on the local pool).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from app.distributed import add_ray_argument
from app.errors import InputError, PnpError

__all__ = ["register"]


def _table(rows: list[list[str]], header: list[str]) -> str:
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]

    def line(r: list[str]) -> str:
        return "  ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True)).rstrip()

    return "\n".join([line(header), line(["-" * w for w in widths]), *map(line, rows)])


def _yes(b: bool) -> str:
    return "yes" if b else "NO"


# --------------------------------------------------------------------------------------------
# pnp simulate
# --------------------------------------------------------------------------------------------


def _write_recording(path: Path, rec, meta: dict[str, Any]) -> Path:
    import numpy as np

    from app.bench.records import recording_to_dict, write_json_atomic

    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".npz":
        np.savez_compressed(
            path,
            t=np.asarray(rec.t),
            phase=np.asarray(rec.phase),
            arm_q=np.asarray(rec.arm_q),
            hand_q=np.asarray(rec.hand_q),
            object_ids=np.asarray(rec.object_ids),
            T_world_obj=np.asarray(rec.T_world_obj),
            meta=np.asarray(json.dumps(meta)),
        )
        return path
    if path.suffix.lower() != ".json":
        raise InputError("--record", f"write the recording as .json or .npz, got {path.name!r}")
    return write_json_atomic(path, recording_to_dict(rec, **meta))


def simulate_plan(
    plan_path: Path, *, seed: int = 0, scene: str | None = None, record: bool = False
) -> tuple[dict[str, Any], Any]:
    """Check and execute a plan file; ``(summary dict, ExecutionOutcome)``.

    Args:
        plan_path: the plan file.
        seed: the render seed the plan was made with (``pnp plan --seed``); also seeds the
            executor.
        scene: where to find the plan's scene (a name or a scene file path); default the plan's
            scene name in the catalogue.
        record: keep the sampled states (``outcome.recording``).

    Raises:
        InputError / PnpError: a malformed plan file (the field), a plan without a motion (its
            reason), a plan for a recorded scene or without a pick object, one made for another
            scene or capture (the capture digests differ).
    """
    from app.bench.records import outcome_summary
    from app.pipeline import capture_digest, load_capture
    from app.plan_file import read_plan
    from app.scenes.catalog import resolve_scene
    from app.scenes.spec import load_scene
    from app.sim.executor import execute_motion

    plan = read_plan(plan_path)
    if plan.motion is None:
        reason = plan.motion_reason or plan.result.get("reason") or "no motion was built"
        raise PnpError(f"{plan_path}: the plan has no motion to simulate: {reason}")
    entry = resolve_scene(scene if scene is not None else plan.scene)
    if entry.kind != "simulated":
        raise PnpError(
            f"scene {entry.name!r} is a recorded capture: only plans for simulated scenes "
            "(scene files) can be executed in simulation"
        )
    if entry.name != plan.scene:
        raise InputError("scene", f"the plan was made for scene {plan.scene!r}, not {entry.name!r}")
    spec = load_scene(entry.path)
    capture = load_capture(entry, seed=seed)
    digest = capture_digest(capture)
    if digest != plan.capture_digest:
        raise InputError(
            "capture_digest",
            f"the plan was made for another scene or capture: scene {entry.name!r} rendered "
            f"with seed {seed} has capture digest {digest[:12]}..., the plan's is "
            f"{plan.capture_digest[:12]}...; pass the --seed the plan was made with, or plan "
            f"again (`pnp plan {entry.name}`)",
        )
    pick = plan.pick_id or spec.pick
    outcome = execute_motion(
        spec,
        plan.motion,
        pick,
        plan.T_move,
        truth=capture.truth,
        record=record,
        seed=seed,
    )
    summary = {
        "plan": str(plan_path),
        "scene": entry.name,
        "pick": pick,
        "method": plan.method,
        "seed": int(seed),
        **outcome_summary(outcome),
    }
    return summary, outcome


def _cmd_simulate(args: argparse.Namespace) -> int:
    plan_path = Path(args.plan)
    record = Path(args.record) if args.record else None
    if record is not None and record.suffix.lower() not in (".json", ".npz"):
        raise InputError("--record", f"write the recording as .json or .npz, got {record.name!r}")
    summary, outcome = simulate_plan(
        plan_path, seed=args.seed, scene=args.scene, record=record is not None
    )
    if record is not None and outcome.recording is not None:
        meta = {"plan": str(plan_path), "scene": summary["scene"], "pick": summary["pick"]}
        summary["recording"] = str(_write_recording(record, outcome.recording, meta))
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    print(f"simulated {plan_path} in scene {summary['scene']} (pick {summary['pick']})")
    rows = [
        ["grasp", _yes(summary["grasp_success"]), f"lift {summary['lift_m']:.3f} m"],
        [
            "place",
            _yes(summary["place_success"]),
            f"position error {1000 * summary['position_error_m']:.1f} mm, "
            f"yaw error {summary['yaw_error_deg']:.1f} deg, tilt {summary['tilt_deg']:.1f} deg",
        ],
        ["collision-free", _yes(summary["collision_free"]), f"{len(summary['contacts'])} contacts"],
        [
            "others undisturbed",
            _yes(summary["others_undisturbed"]),
            f"max displacement {1000 * summary['max_other_displacement_m']:.1f} mm",
        ],
    ]
    if summary["release_shift_m"] is not None:
        blocked = summary["fingers_blocked"]
        rows.append(
            [
                "release (every finger opened)",
                _yes(not blocked),
                f"moved {1000 * summary['release_shift_m']:.1f} mm, turned "
                f"{summary['release_turn_deg']:.1f} deg after the hand began to open"
                + (f"; stopped: finger {', '.join(map(str, blocked))}" if blocked else ""),
            ]
        )
    print(_table(rows, ["check", "ok", "measured"]))
    if summary["contacts"]:
        crow = [
            [c["phase"], c["link"], c["body"], f"{c['impulse']:.3g}", _yes(not c["collision"])]
            for c in summary["contacts"]
        ]
        print(_table(crow, ["phase", "link", "body", "impulse [N s]", "allowed"]))
    print(
        f"{'SUCCESS' if summary['success'] else 'FAILED'}: {summary['reason']}\n"
        f"{summary['sim_time_s']:.2f} s simulated in {summary['wall_time_s']:.2f} s "
        f"({summary['real_time_factor']:.1f}x real time)"
    )
    if "recording" in summary:
        print(f"recording -> {summary['recording']}")
    return 0


# --------------------------------------------------------------------------------------------
# pnp bench
# --------------------------------------------------------------------------------------------


def _cmd_bench(args: argparse.Namespace) -> int:
    from app.bench.runner import BenchConfig, load_scene_dir, run_benchmark, write_scenes
    from app.bench.scenes import generate_scenes
    from app.distributed import RayConfig

    methods = tuple(m.strip() for m in args.methods.split(",") if m.strip())
    config = BenchConfig(
        methods=methods,
        seed=args.seed,
        workers=args.workers,
        ray=RayConfig.from_flag(args.ray),
        weights=Path(args.weights) if args.weights else None,
        progress=not args.no_progress,
        **({"alpha": args.alpha} if args.alpha is not None else {}),
    )
    config.validate()
    if args.rearrange is not None and config.ray is not None:
        raise InputError(
            "--ray", "the sequence benchmark (--rearrange) runs on the local pool: drop --ray"
        )
    if config.ray is not None:
        config.ray.check()  # before the generated scenes are written
    out = Path(args.out)
    if args.generate is not None:
        if args.generate < 1:
            raise InputError("--generate", f"must be >= 1, got {args.generate}")
        scene_paths = write_scenes(generate_scenes(args.generate, args.seed), out / "scenes")
    else:
        scene_paths = [p for _, p in load_scene_dir(Path(args.scenes))]
    if args.rearrange is not None:
        return _bench_rearrange(args, scene_paths, out, config)
    summary = run_benchmark(scene_paths, out, config)
    d = summary.to_dict()
    if args.json:
        print(json.dumps(d, indent=2))
        return 0
    rows = []
    for m, s in d["methods"].items():
        rows.append(
            [
                m,
                str(s["runs"]),
                f"{100 * s['grasp_success_rate']:.0f} %",
                f"{100 * s['place_success_rate']:.0f} %",
                f"{100 * s['success_rate']:.0f} %",
                "-" if s["mean_p_place"] is None else f"{s['mean_p_place']:.3f}",
                "-" if s["median_plan_time_s"] is None else f"{s['median_plan_time_s']:.2f}",
            ]
        )
    print(
        _table(
            rows,
            ["method", "runs", "grasp", "place", "full", "mean p_place", "median plan [s]"],
        )
    )
    print(
        f"{d['n_scenes']} scenes, {d['runs_run']} runs now, {d['runs_resumed']} resumed from "
        f"{out}, {d['wall_s']:.0f} s; infeasible plans count as grasp and place failures"
    )
    print(f"results -> {d['files']['results_md']}", file=sys.stdout)
    return 0


def _bench_rearrange(args: argparse.Namespace, scene_paths, out: Path, config) -> int:
    from app.bench.rearrange import rearrange_benchmark

    ref = Path(args.reference) if args.reference else None
    s = rearrange_benchmark(scene_paths, out, int(args.rearrange), config, reference=ref)
    if args.json:
        print(json.dumps(s, indent=2))
        return 0

    def pct(r: dict) -> str:
        if r["rate"] is None:
            return "-"
        lo, hi = r["ci95"]
        return f"{100 * r['rate']:.0f} % [{100 * lo:.0f}, {100 * hi:.0f}]"

    rows = [
        ["sequence success", str(s["sequence_success"]["n"]), pct(s["sequence_success"])],
        ["task place success", str(s["task_place_success"]["n"]), pct(s["task_place_success"])],
        [
            "task place success (executed)",
            str(s["task_place_success_executed"]["n"]),
            pct(s["task_place_success_executed"]),
        ],
    ]
    for role, v in s["by_role"].items():
        rows.append(
            [f"place success ({role})", str(v["place_success"]["n"]), pct(v["place_success"])]
        )
    print(_table(rows, ["measure", "n", "rate [95 % CI]"]))
    print(
        f"{s['eligible']} eligible scenes of {s['scenes']}, K = {s['k']}, {s['runs_run']} run now, "
        f"{s['wall_s']:.0f} s; results -> {s['files']['results_md']}"
    )
    return 0


# --------------------------------------------------------------------------------------------
# Registration
# --------------------------------------------------------------------------------------------


def register(subparsers: Any, parser_class: type[argparse.ArgumentParser] | None = None) -> None:
    """Add ``simulate`` and ``bench`` to the top-level ``pnp`` sub-parsers (``parser_class``
    is accepted for the registry's signature; these commands have no sub-parsers of their own)."""
    p = subparsers.add_parser(
        "simulate", help="execute a plan file in SAPIEN and judge the outcome"
    )
    p.add_argument("plan", help="a plan file written by `pnp plan --out PLAN.json`")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--record", default=None, help="write the sampled states to OUT.json / .npz")
    p.add_argument(
        "--seed", type=int, default=0, help="the render seed the plan was made with (default 0)"
    )
    p.add_argument(
        "--scene", default=None, help="the plan's scene file, when it is not a shipped scene"
    )
    p.set_defaults(func=_cmd_simulate)

    p = subparsers.add_parser(
        "bench", help="benchmark joint vs sequential vs sampling on simulated scenes"
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--scenes", default=None, help="a folder of scene files (*.yaml)")
    src.add_argument("--generate", type=int, default=None, help="generate N scenes")
    p.add_argument("--out", required=True, help="output folder (resumes from its run files)")
    p.add_argument("--seed", type=int, default=0, help="generation, render, planner seed")
    p.add_argument(
        "--methods", default="joint,sequential,sampling", help="comma-separated planners"
    )
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    add_ray_argument(p, "runs")
    p.add_argument("--alpha", type=float, default=None, help="target precision of every request")
    p.add_argument("--weights", default=None, help="grasp model weights (default: shipped)")
    p.add_argument(
        "--rearrange",
        type=int,
        default=None,
        metavar="K",
        help="benchmark sequences of K chained tasks per scene instead (joint planner)",
    )
    p.add_argument(
        "--reference",
        default=None,
        help="with --rearrange: a single-task benchmark folder to compare place success with",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_bench)


def main(argv: list[str] | None = None) -> int:
    """``python -m app.cli_sim simulate ...`` (the same as ``pnp simulate ...``)."""
    from app.cli import main as pnp_main

    return pnp_main(argv)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
