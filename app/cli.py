"""The ``pnp`` command.

Every sub-command prints a readable table by default and one JSON object with ``--json``. User
errors (:class:`app.errors.PnpError`) are printed as one line ``error: ...`` on stderr with exit
code 2, never a traceback. Set ``PNP_DEBUG=1`` to see tracebacks of unexpected errors.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from app.errors import PnpError

__all__ = ["main"]

EXIT_USER_ERROR = 2
EXIT_INTERNAL_ERROR = 3


class _ArgumentParser(argparse.ArgumentParser):
    """argparse that reports usage errors through our error path (exit 2, one line)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.print_usage(sys.stderr)
        print(f"error: {message}", file=sys.stderr)
        raise SystemExit(EXIT_USER_ERROR)


def _print_json(obj: Any) -> None:
    print(json.dumps(obj, indent=2, sort_keys=False))


def _fmt(x: float, digits: int = 3) -> str:
    """A number without a misleading sign on values that round to zero."""
    return f"{0.0 if abs(x) < 0.5 * 10**-digits else x:.{digits}f}"


def _fmt_vec(v: Sequence[float], digits: int = 3) -> str:
    return "[" + ", ".join(_fmt(x, digits) for x in v) + "]"


def _table(rows: list[list[str]], header: list[str]) -> str:
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]
    line = lambda r: "  ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True))  # noqa: E731
    return "\n".join([line(header), line(["-" * w for w in widths]), *map(line, rows)])


# --------------------------------------------------------------------------------------------
# pnp scenes ...
# --------------------------------------------------------------------------------------------


def _cmd_scenes_list(args: argparse.Namespace) -> int:
    from app.scenes.catalog import DEFAULT_SCENE, list_scenes

    entries = list_scenes()
    if args.json:
        _print_json(
            {
                "default": DEFAULT_SCENE,
                "scenes": [{"name": e.name, "kind": e.kind, "path": str(e.path)} for e in entries],
            }
        )
        return 0
    rows = [
        [e.name + (" (default)" if e.name == DEFAULT_SCENE else ""), e.kind, str(e.path)]
        for e in entries
    ]
    print(_table(rows, ["name", "kind", "path"]))
    return 0


def _object_summary(obj: Any) -> dict[str, Any]:
    return {
        "index": int(obj.index),
        "centroid": [float(x) for x in obj.centroid],
        "extent": [float(x) for x in obj.extent],
        "n_points": int(obj.n_points),
    }


def scene_summary(name: str | None, seed: int = 0) -> dict[str, Any]:
    """Load (render or read) a scene, perceive it, and summarise what was found."""
    from app.perception import perceive
    from app.pipeline import load_capture
    from app.scenes.catalog import DEFAULT_SCENE, resolve_scene

    entry = resolve_scene(name or DEFAULT_SCENE)
    capture = load_capture(entry, seed=seed)
    result = perceive(capture)
    pick = None
    if result.pick_index is not None:
        pick = _object_summary(result.objects[result.pick_index])
    corr = capture.pose_correction
    return {
        "scene": entry.name,
        "kind": entry.kind,
        "image": [int(capture.intrinsics.width), int(capture.intrinsics.height)],
        "camera_pose_correction": None if corr is None else corr.to_dict(),
        "objects": [_object_summary(o) for o in result.objects],
        "pick": pick,
        "environment_points": len(result.Z_E),
        "table": {
            "height": float(result.table.height),
            "normal": [float(x) for x in result.table.normal],
            "inlier_rms": float(result.table.inlier_rms),
            "n_inliers": int(result.table.n_inliers),
        },
    }


def _cmd_scenes_show(args: argparse.Namespace) -> int:
    summary = scene_summary(args.name, seed=args.seed)
    if args.json:
        _print_json(summary)
        return 0
    t = summary["table"]
    print(f"scene {summary['scene']} ({summary['kind']}), image {summary['image']}")
    if summary["camera_pose_correction"] is not None:
        print("camera pose corrected: " + summary["camera_pose_correction"]["message"])
    print(
        f"table: height {_fmt(t['height'], 4)} m, normal {_fmt_vec(t['normal'])}, "
        f"RMS {1000 * t['inlier_rms']:.1f} mm over {t['n_inliers']} points"
    )
    pick_index = summary["pick"]["index"] if summary["pick"] else None
    rows = [
        [
            str(o["index"]) + (" (pick)" if o["index"] == pick_index else ""),
            _fmt_vec(o["centroid"]),
            _fmt_vec(o["extent"]),
            str(o["n_points"]),
        ]
        for o in summary["objects"]
    ]
    print(_table(rows, ["object", "centroid [m]", "extent [m]", "points"]))
    if summary["pick"] is None:
        print("no pick object selected in this scene")
    print(f"environment cloud Z_E: {summary['environment_points']} points")
    return 0


def _cmd_scenes_render(args: argparse.Namespace) -> int:
    from app.pipeline import load_capture
    from app.scenes.capture_io import write_capture
    from app.scenes.catalog import resolve_scene

    entry = resolve_scene(args.name)
    capture = load_capture(entry, seed=args.seed)
    out = write_capture(capture, Path(args.out))
    if args.json:
        _print_json({"scene": entry.name, "out": str(out)})
    else:
        print(f"wrote capture of {entry.name} to {out}")
    return 0


def _cmd_scenes_record(args: argparse.Namespace) -> int:
    from app.pipeline import load_capture
    from app.scenes.catalog import resolve_scene
    from app.scenes.realsense import record_db3

    out = Path(args.out)
    if out.suffix != ".db3":
        raise PnpError(f"--out: a RealSense recording must end in .db3, got '{out.name}'")
    entry = resolve_scene(args.name)
    capture = load_capture(entry, seed=args.seed)
    path = record_db3(capture, out)
    if args.json:
        _print_json({"scene": entry.name, "out": str(path)})
    else:
        print(f"recorded {entry.name} to {path}")
    return 0


# --------------------------------------------------------------------------------------------
# Parser
# --------------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = _ArgumentParser(prog="pnp", description="Joint pick-and-place planning workstation")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_ArgumentParser)

    scenes = sub.add_parser("scenes", help="list, inspect, render and record scenes")
    ssub = scenes.add_subparsers(dest="scenes_command", required=True, parser_class=_ArgumentParser)

    p = ssub.add_parser("list", help="list the shipped scenes")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_scenes_list)

    p = ssub.add_parser("show", help="perceive a scene and print what was found")
    p.add_argument(
        "name",
        nargs="?",
        default=None,
        help="a shipped scene name, or a path to a scene file or capture folder "
        "(default: the shipped default scene)",
    )
    p.add_argument("--seed", type=int, default=0, help="render seed of simulated scenes")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_scenes_show)

    p = ssub.add_parser("render", help="render (or copy) a scene as a capture folder")
    p.add_argument("name")
    p.add_argument("--out", required=True, help="output capture folder")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_scenes_render)

    p = ssub.add_parser("record", help="write a scene's capture as a RealSense .db3 recording")
    p.add_argument("name")
    p.add_argument("--out", required=True, help="output file, FILE.db3")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_scenes_record)

    # Command groups in their own modules: app/cli_<group>.py, each with register().
    import importlib

    for group in _COMMAND_GROUPS:
        importlib.import_module(f"app.cli_{group}").register(sub, parser_class=_ArgumentParser)

    return parser


#: Command groups registered from ``app/cli_<group>.py`` (each module's ``register``).
_COMMAND_GROUPS: tuple[str, ...] = ("grasp", "plan", "rearrange", "sim", "serve")


def main(argv: Sequence[str] | None = None) -> int:
    # The solver's tensors are small: one intra-op thread is fastest, and several oversubscribe
    # the cores once worker processes run beside it (measured: 1.3 s vs 30 s for one plan on two
    # busy cores). Set before torch is first imported; OMP_NUM_THREADS overrides.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    parser = build_parser()
    args = parser.parse_args(argv)
    func: Callable[[argparse.Namespace], int] = args.func
    try:
        return func(args)
    except PnpError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        if os.environ.get("PNP_DEBUG"):
            raise
        print(
            f"internal error: {type(exc).__name__}: {exc} (set PNP_DEBUG=1 for a traceback)",
            file=sys.stderr,
        )
        return EXIT_INTERNAL_ERROR


if __name__ == "__main__":
    raise SystemExit(main())
