"""``pnp plan``: plan a grasp and a placement for a scene, build the motion, write the plan file
when ``--out`` is given.

::

    pnp plan --scene NAME [--target X,Y,YAW] [--alpha A] [--method joint|sequential|sampling]
             [--json] [--out PLAN.json] [--seed S] [--starts N] [--weights PATH]

Nothing is written without ``--out`` (the working directory is left as it was).

Without ``--target`` the scene's own target is used. The readable output is a table of F, H,
F * H, feasibility, iterations and time, then the motion's phases; a progress line goes to
stderr while the solver iterates. ``--json`` prints one object (``feasible``, ``method``,
``p_grasp``, ``p_place``, ``p_joint``, ``iterations``, ``time_s``, ``violations``, ``reason``,
``infeasibility`` (null for a feasible plan, else the binding constraint of the best start:
``constraint``, ``value``, ``unit``, ``at``, ``remedies``, ``message``), ``cautions`` (what to
know about a feasible plan: ``kind``, ``value``, ``threshold``, ``message``; the table's
``caution`` row), ``restored``, ...,
plus ``motion_ok``, ``motion_reason``, ``motion_time_s`` (seconds to build the whole
motion: lines, joint paths, time parameterisation; null when no motion was attempted),
``motion_timings`` (seconds per step, adding up to ``motion_time_s``), ``motion_methods`` (how
each joint path was found: ``direct``, ``via``, ``rrtconnect``), ``motion_careful`` (carried
at half speed: the plan has a ``low_grasp_confidence`` caution) and ``out``). Without a plan the
table's ``why`` row names the binding constraint, its value and what to change.

Exit codes:

* 0: a feasible plan and its motion (plan file written with ``--out``);
* 2: bad input (unknown scene or method, malformed ``--target``, target outside the place
  region, ``alpha <= 0``, missing weights): one line ``error: FIELD: ...`` on stderr;
* 3: an internal error (``app.cli``);
* 4: no feasible plan (with ``--out`` the plan file is still written, with ``motion: null`` and
  the reason);
* 5: a feasible plan whose motion could not be built (with ``--out`` the plan file is written,
  ``motion: null``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys

from app.errors import InputError

__all__ = ["EXIT_MOTION_FAILED", "EXIT_NO_PLAN", "parse_target", "register"]

EXIT_NO_PLAN = 4
EXIT_MOTION_FAILED = 5


def parse_target(text: str) -> tuple[float, float, float]:
    """``"X,Y,YAW"`` (metres, metres, radians) -> a tuple; InputError('target') otherwise."""
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != 3:
        raise InputError(
            "target", f"expected X,Y,YAW (three comma-separated numbers), got {text!r}"
        )
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        raise InputError(
            "target", f"expected X,Y,YAW (three comma-separated numbers), got {text!r}"
        ) from None
    if not all(math.isfinite(v) for v in vals):
        raise InputError("target", f"must be finite numbers, got {text!r}")
    return vals  # type: ignore[return-value]


def _progress(item, enabled: bool) -> None:
    if not enabled:
        return
    print(
        f"\r{item.stage:<10} iteration {item.iteration:>4}  best F {item.best_F:.3f}  "
        f"H {item.best_H:.3f}  feasible {int(item.feasible.sum())}/{len(item.feasible)}  "
        f"{item.elapsed_s:6.1f} s",
        end="",
        file=sys.stderr,
        flush=True,
    )


def _cmd_plan(args: argparse.Namespace) -> int:
    from app.planning.planner import METHODS, PlanRequest
    from app.types import SE2

    # Cheap validation first: nothing is rendered or loaded before the request makes sense.
    if args.method not in METHODS:
        raise InputError("method", f"unknown method {args.method!r}; one of {list(METHODS)}")
    if not (math.isfinite(args.alpha) and args.alpha > 0):
        raise InputError("alpha", f"must be a finite number > 0, got {args.alpha}")
    if args.starts is not None and args.starts < 1:
        raise InputError("starts", f"must be >= 1, got {args.starts}")
    target = parse_target(args.target) if args.target is not None else None

    from app.pipeline import (
        capture_digest,
        load_grasp_model,
        load_planning_inputs,
        load_scene_task,
        pick_id,
    )

    _, _, task = load_scene_task(args.scene)
    if task is not None:
        t = SE2(*target) if target is not None else task.target
        PlanRequest(t, float(args.alpha), args.method).validate(task.place_region)
    model = load_grasp_model(args.weights)

    from app.plan_file import write_plan
    from app.planning.motion import build_motion_or_next
    from app.planning.planner import JointPlanner, PlannerConfig, PlanResult

    inputs = load_planning_inputs(args.scene, seed=args.seed)
    t = SE2(*target) if target is not None else inputs.task.target
    request = PlanRequest(t, float(args.alpha), args.method)
    request.validate(inputs.planning_scene.place_region)
    kw = {"seed": args.seed}
    if args.starts is not None:
        kw["n_starts"] = args.starts
    planner = JointPlanner(model, PlannerConfig(**kw))
    show = not args.no_progress
    result = None
    for item in planner.iterate(inputs.planning_scene, request):
        if isinstance(item, PlanResult):
            result = item
        else:
            _progress(item, show)
    if show:
        print(file=sys.stderr)
    assert result is not None

    motion_result = None
    choice = None
    if result.feasible:
        choice = build_motion_or_next(result, inputs.planning_scene)
        result, motion_result = choice.plan, choice.motion  # an alternative where it had none
        motion_ok = choice.success
        motion_reason = "" if choice.success else choice.reason
    else:
        motion_ok, motion_reason = False, "no motion for an infeasible plan"
    out = None
    if args.out:
        pf = write_plan(
            args.out,
            scene=inputs.entry.name,
            scene_kind=inputs.entry.kind,
            capture_digest=capture_digest(inputs.capture),
            pick_id=pick_id(inputs),
            result=result,
            motion=motion_result.motion if motion_result is not None else None,
            motion_reason=motion_reason,
        )
        out = str(pf.path)

    summary = result.summary()
    summary.update(
        {
            "scene": inputs.entry.name,
            "motion_ok": bool(motion_ok),
            "motion_reason": motion_reason,
            "motion_duration_s": (
                motion_result.motion.duration if motion_ok and motion_result else None
            ),
            "motion_time_s": (
                float(motion_result.timings["total"]) if motion_result is not None else None
            ),
            "motion_timings": (
                {k: float(v) for k, v in motion_result.timings.items() if k != "total"}
                if motion_result is not None
                else {}
            ),
            "motion_methods": dict(motion_result.path_methods) if motion_result else {},
            "motion_careful": bool(motion_result.careful) if motion_result else False,
            # which plan the motion is of: 0 the best, k its k-th alternative (the plans before
            # it had none: motion_tried says why); None without a motion
            "motion_alternative": choice.alternative if choice is not None else None,
            "motion_tried": list(choice.tried) if choice is not None else [],
            "out": out,
        }
    )
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        _print_table(summary, motion_result)
    if not result.feasible:
        return EXIT_NO_PLAN
    return 0 if motion_ok else EXIT_MOTION_FAILED


def _print_table(s: dict, motion_result) -> None:
    rows = [
        ("scene", s["scene"]),
        ("method", s["method"]),
        ("target", ", ".join(f"{v:.3f}" for v in s["target"]) + f"  (alpha {s['alpha']:g})"),
        ("F (grasp)", f"{s['p_grasp']:.4f}"),
        ("H (place)", f"{s['p_place']:.4f}"),
        ("F * H", f"{s['p_joint']:.4f}"),
        ("feasible", "yes" if s["feasible"] else "no"),
    ]
    why = s.get("infeasibility")
    if why:
        rows.append(("why", why["message"]))
    elif not s["feasible"]:
        rows.append(("why", s["reason"]))
    if s.get("restored"):
        rows.append(("restored", "a near miss, restored to a feasible plan"))
    rows += [("caution", c["message"]) for c in s.get("cautions", [])]
    rows += [
        ("x_p", ", ".join(f"{v:.3f}" for v in s["x_p"])),
        ("iterations", str(s["iterations"])),
        ("time", f"{s['time_s']:.2f} s"),
        ("starts", f"{s['n_feasible_starts']}/{s['n_starts']} feasible"),
        ("motion", "ok" if s["motion_ok"] else f"none: {s['motion_reason']}"),
        *(
            [
                (
                    "alternative",
                    f"the best plan had none ({s['motion_tried'][0]}): this is the "
                    f"next feasible plan, alternative {s['motion_alternative']}",
                )
            ]
            if s.get("motion_alternative")
            else []
        ),
        (
            "motion time",
            "-" if s["motion_time_s"] is None else f"{s['motion_time_s']:.2f} s to build",
        ),
        ("plan file", s["out"] or "(not written)"),
    ]
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k:<{width}}  {v}")
    bad = {k: v for k, v in s["violations"].items() if v > 1e-4}
    if bad:
        print("violations: " + ", ".join(f"{k} {v:.4f}" for k, v in bad.items()))
    if s["motion_ok"] and motion_result is not None:
        phases = ", ".join(
            f"{seg.phase} {seg.trajectory.duration:.1f} s" for seg in motion_result.motion.segments
        )
        careful = ""
        if motion_result.careful:
            careful = " (careful carry, half speed: low grasp confidence)"
        print(f"motion {motion_result.motion.duration:.1f} s{careful}: {phases}")


def register(subparsers, parser_class=argparse.ArgumentParser) -> None:
    """Add ``pnp plan`` to the top-level parser's ``subparsers``."""
    p = subparsers.add_parser(
        "plan",
        help="plan a grasp and a placement, build the motion, write the plan file (--out)",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("--scene", required=True, help="a shipped scene name or a scene/capture path")
    p.add_argument("--target", default=None, help="X,Y,YAW placement target (default: the scene's)")
    p.add_argument("--alpha", type=float, default=1.0, help="weight of the target (> 0)")
    p.add_argument("--method", default="joint", help="joint | sequential | sampling")
    p.add_argument(
        "--out", default=None, help="plan file to write (default: none; nothing is written)"
    )
    p.add_argument("--seed", type=int, default=0, help="render and planner seed")
    p.add_argument("--starts", type=int, default=None, help="solver starts (default 32)")
    p.add_argument("--weights", default=None, help="grasp model weights (default: shipped)")
    p.add_argument("--no-progress", action="store_true", help="no progress line on stderr")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_plan)
