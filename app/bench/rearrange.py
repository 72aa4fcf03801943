"""The rearrangement benchmark: ``K`` chained tasks per generated scene (``pnp bench
--rearrange K``).

Tasks of a scene (:func:`sequence_tasks`), the objects picked as the single-task benchmark picks
them (presets of :data:`app.bench.scenes.PICK_TYPES`; the two flankers of the gap are never
moved):

* ``gap``: the scene's own task, the pick object into the gap (the single-task benchmark's run);
* ``refill``: the first other graspable object (in id order) to where the pick object stands;
* ``third`` (and on, for ``K > 3``): the next one to where the previous one stands.

The other objects a sequence moves are those an operator could ask for: the camera sees them
(a perceived cluster lies mostly on their pixels) and they stand as far from the robot base's
axis as the arm can grasp them (:data:`PICK_DISTANCE`, 0.47-0.85 m), not in the far corners of
the reach or next to the base, where a low object has no grasp the arm reaches.

Each target but the first is occupied by an object that an earlier task of the chain moves, and
the file lists the tasks in reverse (``third``, ``refill``, ``gap``) with ``order: auto``, so the
planner must find the order. Targets are the objects' poses (x, y; the yaw of the footprint's
long axis, the planner's object frame); every pick is by point (the object's pose at half its
height: the nearest perceived cluster). The place region of a sequence is the whole reach
(``x`` 0.42..0.82, ``|y|`` <= 0.45: the generator's) instead of the gap's side. A scene with
fewer than ``K - 1`` such objects is not eligible (counted, not run).

Per scene one record ``OUT/runs/<scene>__rearrange<K>__s<seed>.json`` (resumable, format
``pnp-bench-rearrange/1``): the order, per task (role, pick, feasible, p_grasp, p_place, p_joint,
grasp/place success in the shared world, failure kind), whole-sequence success (every task
placed and nothing else disturbed) and times. ``summary.json`` and ``results.md``: rates with
Wilson 95 % intervals, failure kinds per task, and, with ``reference`` (a single-task benchmark
folder), the single-task joint place success on the same scenes.
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import sys
import time
import traceback
from collections import Counter
from collections.abc import Collection
from dataclasses import replace
from pathlib import Path
from typing import Any

from app.bench.failures import release_failure
from app.bench.runner import BenchConfig, _init_worker, _planner
from app.bench.scenes import PICK_TYPES, _long_axis_offset, _wrap_half
from app.bench.stats import wilson_interval
from app.scenes.spec import SceneSpec, load_scene
from app.types import PlaceRegion

__all__ = [
    "PICK_DISTANCE",
    "REARRANGE_FORMAT",
    "ROLES",
    "in_pick_zone",
    "rearrange_benchmark",
    "run_sequence_scene",
    "sequence_scene",
    "sequence_tasks",
]

REARRANGE_FORMAT = "pnp-bench-rearrange/1"
ROLES = ("gap", "refill", "third")
#: The place region of a sequence: the generator's reach (x 0.42..0.82, |y| <= 0.45).
REACH_REGION = PlaceRegion((0.42, -0.45), (0.82, 0.45))
#: How far from the robot base's axis (m) the objects a sequence moves stand: where the arm has
#: grasps for every pick preset. In the benchmark of commit 5f0d942 (the whole reach, x
#: 0.42..0.82 and |y| <= 0.45, corners 0.93 m away) every pick beyond 0.88 m or within 0.46 m
#: had no plan or no motion, and picks up to 0.84 m were placed.
PICK_DISTANCE = (0.47, 0.85)


def in_pick_zone(x: float, y: float) -> bool:
    """Whether a pose at ``(x, y)`` is within :data:`PICK_DISTANCE` of the base's axis."""
    return PICK_DISTANCE[0] <= math.hypot(x, y) <= PICK_DISTANCE[1]


def _role(i: int) -> str:
    return ROLES[i] if i < len(ROLES) else f"chain{i}"


def sequence_scene(spec: SceneSpec) -> SceneSpec:
    """``spec`` with the whole reach as its place region (the objects unchanged)."""
    return replace(spec, place_region=REACH_REGION, source=None)


def sequence_tasks(
    spec: SceneSpec, k: int, alpha: float = 10.0, seen: Collection[str] | None = None
) -> dict | None:
    """The task file's document of ``k`` chained tasks on ``spec`` (see the module docstring),
    listed in reverse, with ``roles`` (per listed task) and ``picks`` (object ids) beside the
    tasks; None when the scene has fewer than ``k - 1`` movable objects besides the pick.

    Args:
        seen: the ids of the objects the camera sees (None: every object); the other objects a
            sequence moves are chosen among these (the scene's own pick is always the first).
    """
    from app.objects.library import build_object

    ids = list(spec.object_ids)
    pick = spec.object(spec.pick)
    flankers = set(ids[:2])  # the generator places the two flankers first
    movable = [
        o
        for o in spec.objects
        if o.id != spec.pick
        and o.id not in flankers
        and o.spec.name in PICK_TYPES
        and in_pick_zone(float(o.pose.x), float(o.pose.y))
        and (seen is None or o.id in seen)
    ]
    movable.sort(key=lambda o: o.id)
    if len(movable) < k - 1:
        return None
    chain = [pick, *movable[: k - 1]]

    def point(o) -> list[float]:
        h = float(build_object(o.spec).extent[2])
        return [float(o.pose.x), float(o.pose.y), 0.5 * h + spec.table.height]

    tasks, roles = [], []
    t = spec.target
    tasks.append({"pick": {"point": point(pick)}, "target": [t.x, t.y, t.yaw], "alpha": alpha})
    roles.append(_role(0))
    for i in range(1, k):
        o, prev = chain[i], chain[i - 1]
        yaw = _wrap_half(float(o.pose.yaw) + _long_axis_offset(o.spec))
        tasks.append(
            {
                "pick": {"point": point(o)},
                "target": [float(prev.pose.x), float(prev.pose.y), yaw],
                "alpha": alpha,
            }
        )
        roles.append(_role(i))
    return {
        "tasks": tasks[::-1],
        "order": "auto",
        "roles": roles[::-1],
        "picks": [o.id for o in chain][::-1],
    }


def run_file(out: Path, scene: str, k: int, seed: int) -> Path:
    return Path(out) / "runs" / f"{scene}__rearrange{k}__s{seed}.json"


def run_sequence_scene(scene_path: Path, k: int, config: BenchConfig) -> dict[str, Any]:
    """Render, perceive, plan the ``k`` tasks, execute them in one world; the record."""
    import torch

    from app.bench.failures import classify_failure
    from app.errors import InputError
    from app.pipeline import _inputs_of, object_ids, run_rearrangement
    from app.planning.rearrange import OrderError, parse_sequence
    from app.scenes.catalog import SceneEntry

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    spec = sequence_scene(load_scene(scene_path))
    rec: dict[str, Any] = {
        "format": REARRANGE_FORMAT,
        "scene": spec.name,
        "scene_file": str(scene_path),
        "k": int(k),
        "seed": int(config.seed),
        "alpha": float(config.alpha),
        "status": "error",
        "success": False,
        "order": None,
        "tasks": [],
        "reason": "",
    }
    try:
        entry = SceneEntry(spec.name, "simulated", Path(scene_path))
        capture = load_capture_spec(spec, config.seed)
        inputs = _inputs_of(entry, capture, spec)
        seen = {i for i in object_ids(inputs) if i is not None}
        doc = sequence_tasks(spec, k, float(config.alpha), seen=seen)
        if doc is None:
            rec["status"] = "not_eligible"
            rec["reason"] = (
                f"fewer than {k - 1} movable objects besides the pick that the camera sees "
                f"within the pick zone"
            )
            return rec
        roles, picks = doc.pop("roles"), doc.pop("picks")
        rec["tasks"] = [
            {"task": i, "role": r, "pick_id": p, "target": t["target"]}
            for i, (r, p, t) in enumerate(zip(roles, picks, doc["tasks"], strict=True))
        ]
        sequence = parse_sequence(doc)
        planner = _planner(config)
        run = run_rearrangement(inputs, sequence, planner, seed=config.seed)
        s = run.summary()
        rec["order"] = s["order"]
        rec["dependencies"] = s["dependencies"]
        outcome = run.outcome
        by_task = {row["task"]: row for row in s["tasks"]}
        executed = {}
        if outcome is not None:
            for st, o in zip(run.plan.steps, outcome.tasks, strict=False):
                executed[st.task] = o
        for t in rec["tasks"]:
            row = by_task[t["task"]]
            o = executed.get(t["task"])
            t.update(
                {
                    "perceived_pick_id": row["pick_id"],
                    "planned": bool(row["planned"]),
                    "step": row.get("step"),
                    "feasible": row.get("feasible"),
                    "motion_ok": row.get("motion_ok"),
                    "p_grasp": row.get("p_grasp"),
                    "p_place": row.get("p_place"),
                    "p_joint": row.get("p_joint"),
                    "update_ms": row.get("update_ms"),
                    "executed": o is not None,
                    "grasp_success": bool(o is not None and o.grasp_success),
                    "place_success": bool(o is not None and o.grasp_success and o.place_success),
                    "success": bool(o is not None and o.success),
                    "failure": _task_failure(row, o, classify_failure),
                    "on_target_at_open": None if o is None else o.on_target_at_open,
                    "upright_at_open": None if o is None else o.upright_at_open,
                    "fingers_blocked": [] if o is None else list(o.fingers_blocked),
                    "reason": (
                        o.reason
                        if o is not None
                        else row.get("reason") or row.get("motion_reason") or ""
                    ),
                }
            )
        rec["status"] = "executed" if outcome is not None else "not_executed"
        rec["success"] = bool(s["success"])
        rec["untouched_undisturbed"] = (
            None if outcome is None else bool(outcome.untouched_undisturbed)
        )
        rec["reason"] = outcome.reason if outcome is not None else "a task has no plan or motion"
        rec["plan_time_s"] = s["planning_time_s"]
    except (InputError, OrderError) as e:  # the tasks cannot be planned on what was seen
        kind = "order_cycle" if isinstance(e, OrderError) else "pick_not_perceived"
        rec["status"] = kind
        rec["reason"] = str(e)
        for t in rec["tasks"]:
            t.update({"planned": False, "failure": kind, "reason": str(e)})
    except Exception as e:  # recorded, the benchmark goes on
        rec["status"] = "error"
        rec["reason"] = f"{type(e).__name__}: {e}"
        rec["traceback"] = traceback.format_exc(limit=8)
    finally:
        rec["time_s"] = time.perf_counter() - t0
    return rec


def load_capture_spec(spec: SceneSpec, seed: int):
    """Render ``spec`` (a scene not in the catalogue) with the simulated camera."""
    from app.sim.render import render_scene

    return render_scene(spec, seed=seed)


def _task_failure(row: dict, outcome, classify) -> str:
    if not row.get("planned"):
        return "not_planned"
    if not row.get("feasible"):
        return "infeasible"
    if row.get("motion_ok") is False:
        return "no_motion"
    if outcome is None:
        return "not_executed"
    return str(classify(outcome))


def _run_and_store(job: tuple[str, int, str, BenchConfig]) -> dict[str, Any]:
    from app.bench.records import write_json_atomic

    scene_path, k, out, config = job
    rec = run_sequence_scene(Path(scene_path), k, config)
    write_json_atomic(run_file(Path(out), rec["scene"], k, config.seed), rec)
    return rec


def _rate(n_ok: int, n: int) -> dict[str, Any]:
    lo, hi = wilson_interval(n_ok, n) if n else (0.0, 1.0)
    return {"n": n, "successes": n_ok, "rate": (n_ok / n) if n else None, "ci95": [lo, hi]}


def summarize(records: list[dict], k: int, reference: Path | None = None) -> dict[str, Any]:
    """Rates over the eligible scenes (every listed task counts; unplanned ones fail), and the
    place success of the tasks that were executed (``task_place_success_executed``)."""
    runs = [r for r in records if r["status"] != "not_eligible"]
    tasks = [t for r in runs for t in r["tasks"]]
    executed = [t for t in tasks if t.get("executed")]
    out: dict[str, Any] = {
        "k": k,
        "scenes": len(records),
        "eligible": len(runs),
        "not_eligible": len(records) - len(runs),
        "errors": sum(r["status"] == "error" for r in runs),
        "pick_not_perceived": sum(r["status"] == "pick_not_perceived" for r in runs),
        "order_cycles": sum(r["status"] == "order_cycle" for r in runs),
        "sequence_success": _rate(sum(bool(r["success"]) for r in runs), len(runs)),
        "task_grasp_success": _rate(sum(bool(t.get("grasp_success")) for t in tasks), len(tasks)),
        "task_place_success": _rate(sum(bool(t.get("place_success")) for t in tasks), len(tasks)),
        # A failed task ends its sequence: the tasks after it are never executed.
        "task_place_success_executed": _rate(
            sum(bool(t.get("place_success")) for t in executed), len(executed)
        ),
        "task_feasible": _rate(
            sum(bool(t.get("feasible")) and t.get("motion_ok") is not False for t in tasks),
            len(tasks),
        ),
        "reordered": sum(r["order"] is not None and r["order"] != sorted(r["order"]) for r in runs),
        "by_role": {},
        "failures": dict(Counter(t.get("failure", "error") for t in tasks)),
    }
    for role in sorted({t["role"] for t in tasks}, key=lambda x: (x not in ROLES, x)):
        ts = [t for t in tasks if t["role"] == role]
        out["by_role"][role] = {
            "place_success": _rate(sum(bool(t.get("place_success")) for t in ts), len(ts)),
            "failures": dict(Counter(t.get("failure", "error") for t in ts)),
            "release_failures": sum(
                release_failure(
                    t.get("failure", "error"), t.get("on_target_at_open"), t.get("upright_at_open")
                )
                for t in ts
            ),
            "fingers_blocked": sum(bool(t.get("fingers_blocked")) for t in ts),
        }
    updates = [
        v for t in tasks if t.get("update_ms") for v in t["update_ms"].values() if v is not None
    ]
    if updates:
        u = sorted(updates)
        out["update_ms"] = {
            "n": len(u),
            "median": u[len(u) // 2],
            "p95": u[min(len(u) - 1, math.ceil(0.95 * len(u)) - 1)],
            "max": u[-1],
        }
    if reference is not None:
        ref = []
        for r in runs:
            p = Path(reference) / "runs" / f"{r['scene']}__joint__s{r['seed']}.json"
            try:
                ref.append(bool(json.loads(p.read_text())["place_success"]))
            except (OSError, ValueError, KeyError):
                continue
        out["reference"] = {
            "folder": str(reference),
            "single_task_place_success": _rate(sum(ref), len(ref)),
        }
    return out


def results_markdown(s: dict[str, Any]) -> str:
    def pct(r: dict) -> str:
        if r["rate"] is None:
            return "-"
        lo, hi = r["ci95"]
        return (
            f"{100 * r['rate']:.0f} % [{100 * lo:.0f}, {100 * hi:.0f}] ({r['successes']}/{r['n']})"
        )

    lines = [
        f"# Rearrangement benchmark, K = {s['k']}",
        "",
        f"{s['eligible']} eligible scenes of {s['scenes']} ({s['not_eligible']} with fewer than "
        f"{s['k'] - 1} movable objects besides the pick), {s['errors']} errors, "
        f"{s['pick_not_perceived']} with a pick object not perceived (no cluster within 0.10 m), "
        f"{s['order_cycles']} with a cycle of targets; "
        f"{s['reordered']} sequences planned in another order than listed.",
        "",
        "| measure | rate [95 % CI] |",
        "|---|---:|",
        f"| sequence success (every task placed, nothing else disturbed) | "
        f"{pct(s['sequence_success'])} |",
        f"| per-task feasible (plan and motion) | {pct(s['task_feasible'])} |",
        f"| per-task grasp success | {pct(s['task_grasp_success'])} |",
        f"| per-task place success | {pct(s['task_place_success'])} |",
        f"| per-task place success of the tasks executed (a failed task ends its sequence) | "
        f"{pct(s['task_place_success_executed'])} |",
    ]
    for role, v in s["by_role"].items():
        lines.append(f"| place success, task `{role}` | {pct(v['place_success'])} |")
    if "reference" in s:
        lines.append(
            f"| single-task joint place success, same scenes (`{s['reference']['folder']}`) | "
            f"{pct(s['reference']['single_task_place_success'])} |"
        )
    lines += ["", "Failure kinds per task:", ""]
    kinds = sorted({k for v in s["by_role"].values() for k in v["failures"]})
    lines.append("| task | " + " | ".join(kinds) + " |")
    lines.append("|---|" + "---:|" * len(kinds))
    for role, v in s["by_role"].items():
        lines.append(
            f"| {role} | " + " | ".join(str(v["failures"].get(k, 0)) for k in kinds) + " |"
        )
    lines += [
        "",
        "The release (`toppled` although upright, or `placed_off_target` although on target, when "
        "the hand began to open; tasks with a finger stopped while opening): "
        + "; ".join(
            f"{role} {v.get('release_failures', 0)}, {v.get('fingers_blocked', 0)}"
            for role, v in s["by_role"].items()
        )
        + ".",
    ]
    if "update_ms" in s:
        u = s["update_ms"]
        lines += [
            "",
            f"SDF updates: {u['n']}, median {u['median']:.1f} ms, 95th percentile "
            f"{u['p95']:.1f} ms, max {u['max']:.1f} ms.",
        ]
    return "\n".join(lines) + "\n"


def rearrange_benchmark(
    scene_paths: list[Path],
    out: Path,
    k: int,
    config: BenchConfig,
    reference: Path | None = None,
) -> dict[str, Any]:
    """Run the ``k``-task sequence of every scene (resuming from ``out/runs``); the summary
    (also written to ``out/summary.json`` and ``out/results.md``)."""
    from tqdm import tqdm

    from app.bench.records import write_json_atomic
    from app.errors import InputError

    if not isinstance(k, int) or k < 2:
        raise InputError("--rearrange", f"must be an integer >= 2 (tasks per scene), got {k}")
    config.validate()
    t0 = time.perf_counter()
    out = Path(out)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    records: dict[str, dict] = {}
    jobs = []
    names = []
    for p in scene_paths:
        name = load_scene(p).name
        names.append(name)
        try:
            rec = json.loads(run_file(out, name, k, config.seed).read_text())
        except (OSError, ValueError):
            rec = None
        if not isinstance(rec, dict) or rec.get("format") != REARRANGE_FORMAT:
            rec = None
        if rec is not None:
            records[name] = rec
        else:
            jobs.append((str(p), k, str(out), config))
    bar = tqdm(total=len(jobs), desc="rearrange", file=sys.stderr, disable=not config.progress)
    try:
        if config.workers == 1 or len(jobs) <= 1:
            for j in jobs:
                r = _run_and_store(j)
                records[r["scene"]] = r
                bar.update(1)
        else:
            ctx = mp.get_context("spawn")
            with ctx.Pool(min(config.workers, len(jobs)), initializer=_init_worker) as pool:
                for r in pool.imap_unordered(_run_and_store, jobs):
                    records[r["scene"]] = r
                    bar.update(1)
    finally:
        bar.close()
    ordered = [records[n] for n in names if n in records]
    s = summarize(ordered, k, reference)
    s.update({"seed": config.seed, "alpha": config.alpha, "wall_s": time.perf_counter() - t0})
    s["runs_run"] = len(jobs)
    write_json_atomic(out / "summary.json", s)
    (out / "results.md").write_text(results_markdown(s), encoding="utf-8")
    s["files"] = {"results_md": str(out / "results.md"), "summary_json": str(out / "summary.json")}
    return s
