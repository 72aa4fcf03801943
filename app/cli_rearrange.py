"""``pnp rearrange``: plan a sequence of pick-and-place tasks on one scene, each on the scene the
previous ones leave, and execute the whole sequence in one simulated world.

::

    pnp rearrange --scene NAME --tasks FILE [--json] [--out DIR] [--seed S] [--starts N]
                  [--weights PATH] [--no-simulate]

The task file (YAML or JSON, :mod:`app.sequence_file`): ``{"tasks": [{"pick": {"index": i} |
{"point": [x, y, z]}, "target": [x, y, yaw], "alpha": a}, ...], "order"?: "auto" | "given"}``.
The table prints per task (in planning order) ``feasible``, ``p_grasp``, ``p_place``,
``p_joint`` and ``success`` (executed in simulation), then the overall ``order``, ``success``
and ``time_s``; ``--json`` prints the same as one object (plus the dependencies, the scene
updates' times, the reasons). ``--out DIR`` writes ``DIR/sequence.json`` (the sequence plan,
``pnp-sequence/2``, with its content hash) and, per planned task, ``DIR/step<k>.json`` (a
``pnp-plan/2`` plan file of that task, made on the scene the earlier tasks leave).

Exit codes: 0 every task planned and (simulated scenes) the sequence succeeded in simulation;
2 bad input (the task file's field is named: ``tasks[1].target: ...``; a cycle of targets);
4 a task has no feasible plan; 5 a task's plan has no motion; 6 the simulated sequence failed.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from app.errors import InputError

__all__ = ["register"]

EXIT_NO_PLAN = 4
EXIT_NO_MOTION = 5
EXIT_SIM_FAILED = 6


def _progress(ev) -> None:
    it = ev.iterate
    print(
        f"\rtask {ev.task} (step {ev.step}) {it.stage:<8} iteration {it.iteration:>4}  "
        f"best F {it.best_F:.3f}  H {it.best_H:.3f}  {it.elapsed_s:6.1f} s",
        end="",
        file=sys.stderr,
        flush=True,
    )


def _fmt(v, digits: int = 3) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "NO"
    return f"{v:.{digits}f}"


def _cmd_rearrange(args: argparse.Namespace) -> int:
    from app.pipeline import load_grasp_model, load_planning_inputs, run_rearrangement
    from app.planning.planner import JointPlanner, PlannerConfig
    from app.sequence_file import read_task_file, write_sequence

    if args.starts is not None and args.starts < 1:
        raise InputError("starts", f"must be >= 1, got {args.starts}")
    sequence = read_task_file(args.tasks)  # cheap validation before rendering anything
    model = load_grasp_model(args.weights)
    inputs = load_planning_inputs(args.scene, seed=args.seed)
    kw = {"seed": args.seed}
    if args.starts is not None:
        kw["n_starts"] = args.starts
    planner = JointPlanner(model, PlannerConfig(**kw))
    show = not args.no_progress
    run = run_rearrangement(
        inputs,
        sequence,
        planner,
        seed=args.seed,
        simulate=not args.no_simulate,
        progress=_progress if show else None,
    )
    if show:
        print(file=sys.stderr)
    s = run.summary()
    s["scene"] = inputs.entry.name
    s["out"] = None
    if args.out:
        from app.plan_file import write_plan

        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        write_sequence(out / "sequence.json", run.document)
        for st in run.plan.steps:
            if st.result is None:
                continue
            write_plan(
                out / f"step{st.step}.json",
                scene=inputs.entry.name,
                scene_kind=inputs.entry.kind,
                capture_digest=run.document["capture_digest"],
                pick_id=run.pick_ids[st.request.pick],
                result=st.result,
                motion=st.motion.motion if st.motion is not None and st.motion.success else None,
                motion_reason="" if st.motion is None else st.motion.reason,
            )
        s["out"] = str(out / "sequence.json")
    if args.json:
        print(json.dumps(s, indent=2))
    else:
        _print_table(s)
    if not run.plan.feasible:
        failed = next(st for st in run.plan.steps if not st.ok)
        no_plan = failed.result is None or not failed.result.feasible
        return EXIT_NO_PLAN if no_plan else EXIT_NO_MOTION
    if s["success"] is False:
        return EXIT_SIM_FAILED
    return 0


def _print_table(s: dict) -> None:
    rows = [
        ["step", "task", "pick", "target", "feasible", "p_grasp", "p_place", "p_joint", "success"]
    ]
    by_task = {t["task"]: t for t in s["tasks"]}
    for tid in s["order"]:
        t = by_task[tid]
        planned = t["planned"]
        rows.append(
            [
                str(t.get("step", "-")),
                str(tid),
                f"{t['pick']}" + (f" ({t['pick_id']})" if t.get("pick_id") else ""),
                ", ".join(f"{v:.3f}" for v in t["target"]),
                _fmt(t["feasible"] and t["motion_ok"] is not False) if planned else "-",
                _fmt(t.get("p_grasp")) if planned else "-",
                _fmt(t.get("p_place")) if planned else "-",
                _fmt(t.get("p_joint")) if planned else "-",
                _fmt(t["success"]),
            ]
        )
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for r in rows:
        print("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip())
    print(f"order    {s['order']} ({s['order_mode']})")
    for c in s["conflicts"]:
        print(f"conflict {c}")
    if s["needed_order"] is not None:
        print(f"needed   {s['needed_order']}")
    for t in s["tasks"]:
        if t["planned"] and not t["feasible"]:
            print(f"task {t['task']}: {t['reason']}")
        elif t["planned"] and t["motion_ok"] is False:
            print(f"task {t['task']}: no motion: {t['motion_reason']}")
        for c in t.get("cautions", []):
            print(f"task {t['task']}: {c['message']}")
    print(f"success  {_fmt(s['success'])}" + (f" ({s['sim_reason']})" if s["sim_reason"] else ""))
    print(f"time_s   {s['time_s']:.1f}")
    print(f"sequence {s['content_hash'][:12]}  plan file {s['out'] or '(not written)'}")


def register(subparsers, parser_class=argparse.ArgumentParser) -> None:
    """Add ``pnp rearrange`` to the top-level parser's ``subparsers``."""
    p = subparsers.add_parser(
        "rearrange",
        help="plan a sequence of pick-and-place tasks and execute it in one simulated world",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("--scene", required=True, help="a shipped scene name or a scene/capture path")
    p.add_argument("--tasks", required=True, help="the task file (.yaml / .json)")
    p.add_argument("--out", default=None, help="folder for the sequence plan files")
    p.add_argument("--seed", type=int, default=0, help="render and planner seed")
    p.add_argument("--starts", type=int, default=None, help="solver starts per task")
    p.add_argument("--weights", default=None, help="grasp model weights (default: shipped)")
    p.add_argument("--no-simulate", action="store_true", help="plan only, do not execute")
    p.add_argument("--no-progress", action="store_true", help="no progress line on stderr")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_rearrange)
