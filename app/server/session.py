"""The workstation's one shared session: the loaded scene, the operator's target, the plans and
their simulations, the robot driver. The HTTP API and the viser view are two front ends of the
same :class:`Session`, so every browser client sees the same state.

Planning and simulation run one at a time on a job thread, off the server's event loop; a plan
streams its iterates into its :class:`PlanJob` (and to the listeners) and is cancelled by no
longer consuming :meth:`JointPlanner.iterate`. Commits run on a driver thread.

Commit rule: a plan may go to the driver only when its exact content digest (the SHA-256 of its
plan file content) passed a simulation; a sequence (a rearrangement: several tasks, each planned
on the scene the previous ones leave, :mod:`app.planning.rearrange`) likewise only when its
sequence file's content hash passed a simulation of the whole sequence in one world
(:func:`app.sequence_file.check_commit`), and the driver then runs it task by task.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
import uuid
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from app.errors import InputError, PnpError
from app.server.history import History
from app.server.settings import ServerSettings
from app.types import SE2

__all__ = [
    "CommitRun",
    "ConflictError",
    "EventJob",
    "NotFoundError",
    "PlanJob",
    "SceneConflictError",
    "SceneState",
    "SequenceJob",
    "SequenceSimulationRun",
    "Session",
    "SimulationRun",
    "iterate_event",
    "join_recordings",
    "plan_digest",
    "plan_document",
]

log = logging.getLogger(__name__)

Listener = Callable[[str, dict[str, Any]], None]


class NotFoundError(PnpError):
    """The named plan (or other item) does not exist in this session."""


class ConflictError(PnpError):
    """The request is valid but cannot be done now (a plan is running, no passed simulation)."""


class SceneConflictError(ConflictError, InputError):
    """A value that is valid in general but not with the scene loaded now: a target off its
    table or outside its place region (``field`` names it; HTTP 409, since another scene may
    take it)."""


def _f(v: Any) -> float | None:
    """A JSON-safe float: None for NaN / inf."""
    v = float(v)
    return v if math.isfinite(v) else None


def _fl(a: Any) -> list[float | None]:
    return [_f(v) for v in np.asarray(a, dtype=np.float64).reshape(-1)]


def _wrap(yaw: float) -> float:
    return float((yaw + math.pi) % (2 * math.pi) - math.pi)


# --------------------------------------------------------------------------------------------
# State records
# --------------------------------------------------------------------------------------------


@dataclass
class SceneState:
    """The loaded scene: the pipeline's planning inputs and what the views draw.

    Attributes:
        name, kind: the catalogue entry (``simulated`` or ``recorded``).
        inputs: :class:`app.pipeline.PlanningInputs` (capture, perception, planning scene, spec).
        table_min, table_max: the table's x/y extent (the scene file's, or the cloud's).
        table_height: the table top's z.
    """

    name: str
    kind: str
    inputs: Any
    table_min: tuple[float, float]
    table_max: tuple[float, float]
    table_height: float

    @property
    def region(self):
        return self.inputs.planning_scene.place_region

    @property
    def simulated(self) -> bool:
        return self.inputs.spec is not None and self.inputs.capture.truth is not None

    def to_dict(self) -> dict[str, Any]:
        r = self.region
        t = self.inputs.task.target
        corr = getattr(self.inputs.capture, "pose_correction", None)
        return {
            "name": self.name,
            "kind": self.kind,
            "simulated": self.simulated,
            "table": {
                "min": list(self.table_min),
                "max": list(self.table_max),
                "height": self.table_height,
            },
            "place_region": {"min": list(r.min), "max": list(r.max)},
            "default_target": {"x": t.x, "y": t.y, "yaw": t.yaw},
            "n_object_points": len(self.inputs.planning_scene.Z_O),
            "n_environment_points": len(self.inputs.planning_scene.Z_E),
            "camera_pose_correction": None if corr is None else corr.to_dict(),
            "objects": [object_dict(o) for o in self.inputs.perception.objects],
            "pick": self.pick_dict(),
        }

    def pick_dict(self) -> dict[str, Any] | None:
        """The object to move: its index among the observed objects, size, centroid, and the
        scene object's id where the scene knows it."""
        per = self.inputs.perception
        if per.pick_index is None:
            return None
        from app import pipeline

        return {**object_dict(per.objects[per.pick_index]), "id": pipeline.pick_id(self.inputs)}


@dataclass
class SimulationRun:
    """One simulation of a plan (SAPIEN, :func:`app.sim.executor.execute_motion`)."""

    plan_id: str
    digest: str
    status: str = "queued"  # queued | running | done | failed
    success: bool | None = None
    reason: str = ""
    outcome: dict[str, Any] = field(default_factory=dict)
    recording: Any = field(default=None, repr=False)
    done: threading.Event = field(default_factory=threading.Event, repr=False)

    def to_dict(self) -> dict[str, Any]:
        return {
            "status": self.status,
            "success": self.success,
            "reason": self.reason,
            "digest": self.digest,
            "outcome": self.outcome,
            "recorded_frames": 0 if self.recording is None else len(self.recording.t),
        }


@dataclass
class CommitRun:
    """One commit of a plan to the robot driver."""

    id: int
    plan_id: str
    digest: str
    driver: str
    status: str = "running"  # running | completed | stopped | failed
    reason: str = ""
    phase: str = ""
    progress: float = 0.0
    #: ``plan``, or ``sequence`` (``plan_id`` is then the sequence's id): a sequence runs task
    #: by task, ``step`` (0-based, of ``n_tasks``) in the planned order, ``task`` the running
    #: one's number in the task list.
    kind: str = "plan"
    step: int | None = None
    task: int | None = None
    n_tasks: int = 1
    done: threading.Event = field(default_factory=threading.Event, repr=False)

    def to_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "plan_id": self.plan_id,
            "kind": self.kind,
            "digest": self.digest,
            "driver": self.driver,
            "status": self.status,
            "reason": self.reason,
            "phase": self.phase,
            "progress": self.progress,
            "step": self.step,
            "task": self.task,
            "n_tasks": self.n_tasks,
        }


def object_dict(obj: Any) -> dict[str, Any]:
    """An observed object (:class:`app.perception.pipeline.ObjectCloud`) as JSON."""
    return {
        "index": int(obj.index),
        "centroid": _fl(obj.centroid),
        "extent": _fl(obj.extent),
        "n_points": int(obj.n_points),
    }


def iterate_event(item: Any) -> dict[str, Any]:
    """A :class:`app.planning.planner.PlanIterate` as a JSON-ready dict (one SSE event)."""
    b = int(item.best)
    return {
        "stage": item.stage,
        "iteration": int(item.iteration),
        "best": b,
        "best_cost": _f(item.best_cost),
        "best_F": _f(item.best_F),
        "best_H": _f(item.best_H),
        "best_violation": _f(item.violation[b]),
        "n_feasible": int(np.sum(item.feasible)),
        "n_starts": len(item.cost),
        "elapsed_s": _f(item.elapsed_s),
        "cost": _fl(item.cost),
        "F": _fl(item.F),
        "H": _fl(item.H),
        "violation": _fl(item.violation),
        "best_x": _fl(item.best_x),
    }


def motion_info(mr: Any) -> dict[str, Any]:
    """What the page shows of a :class:`app.planning.motion.MotionResult`: whether it was
    built, the seconds it took (``time_s``, and per step ``timings``, which add up to it) and
    how each joint path was found (``methods``)."""
    return {
        "ok": bool(mr.success),
        "time_s": float(mr.timings.get("total", 0.0)),
        "timings": {k: float(v) for k, v in mr.timings.items() if k != "total"},
        "methods": dict(mr.path_methods),
        "failed_phase": mr.failed_phase,
        "careful": bool(mr.careful),
    }


class EventJob:
    """A job on the job thread whose events are streamed (a plan, a sequence): the events in
    order, the status, the cancel request. Thread-safe; :meth:`wait_events` blocks until there
    is something new.

    ``status``: ``queued`` -> ``running`` -> ``done`` | ``cancelled`` | ``failed``.
    """

    #: What the job is, for messages ("plan", "sequence"), and where its operations are.
    kind = "job"
    path = "/api/jobs"

    def __init__(self, job_id: str) -> None:
        self.id = job_id
        self.created = time.time()
        self.status = "queued"
        self.error = ""
        self.cancel_requested = threading.Event()
        self._events: list[dict[str, Any]] = []
        self._cond = threading.Condition()

    @property
    def finished(self) -> bool:
        return self.status in ("done", "cancelled", "failed")

    def add_event(self, event: str, data: dict[str, Any]) -> None:
        with self._cond:
            self._events.append({"event": event, "data": data})
            self._cond.notify_all()

    def events_since(self, cursor: int) -> tuple[list[dict[str, Any]], bool]:
        """The events from index ``cursor`` on, and whether the job has finished."""
        with self._cond:
            return list(self._events[cursor:]), self.finished

    def wait_events(self, cursor: int, timeout: float) -> tuple[list[dict[str, Any]], bool]:
        """Like :meth:`events_since`, waiting up to ``timeout`` s for a new event."""
        with self._cond:
            if len(self._events) <= cursor and not self.finished:
                self._cond.wait(timeout)
            return list(self._events[cursor:]), self.finished

    def finish(self, status: str) -> None:
        with self._cond:
            self.status = status
            self._cond.notify_all()


class PlanJob(EventJob):
    """One plan request: its events (iterates, then the result), result, motion and digest."""

    kind = "plan"
    path = "/api/plans"

    def __init__(
        self, plan_id: str, scene: str, request: Any, pick: dict[str, Any] | None = None
    ) -> None:
        super().__init__(plan_id)
        self.scene = scene
        self.request = request
        self.pick = pick
        #: The scene state the plan was made in (with its pick), for its simulation.
        self.scene_state: Any = None
        self.result: Any = None
        self.motion: Any = None
        self.motion_reason = ""
        self.motion_info: dict[str, Any] | None = None
        self.digest: str | None = None
        self.plan_doc: dict[str, Any] | None = None
        self.simulation: SimulationRun | None = None
        self.last_iterate: dict[str, Any] | None = None
        self.n_iterates = 0

    def summary(self) -> dict[str, Any]:
        """The plan's result fields (or None before it ends)."""
        if self.result is None:
            return {}
        s = self.result.summary()
        return json.loads(json.dumps(s, default=float).replace("NaN", "null"))

    def to_dict(self) -> dict[str, Any]:
        r = self.request
        return {
            "id": self.id,
            "scene": self.scene,
            "pick": self.pick,
            "status": self.status,
            "error": self.error,
            "method": r.method,
            "alpha": r.alpha,
            "target": {"x": r.target.x, "y": r.target.y, "yaw": r.target.yaw},
            "created": self.created,
            "n_iterates": self.n_iterates,
            "last_iterate": None
            if self.last_iterate is None
            else {k: v for k, v in self.last_iterate.items() if not isinstance(v, list)},
            "result": self.summary() or None,
            "motion": None
            if self.result is None
            else {
                "available": self.motion is not None,
                "reason": self.motion_reason,
                "duration_s": None if self.motion is None else float(self.motion.duration),
                **(self.motion_info or {}),
            },
            "digest": self.digest,
            "simulation": None if self.simulation is None else self.simulation.to_dict(),
        }


# --------------------------------------------------------------------------------------------
# Sequences (a rearrangement: several pick-and-place tasks, each on the scene the last leaves)
# --------------------------------------------------------------------------------------------


def task_row(plan: Any, pick_ids: list[str | None]) -> dict[str, Any]:
    """A planned task (:class:`app.planning.rearrange.TaskPlan`) as JSON: the request, the plan's
    probabilities and verdict, its motion."""
    r = plan.result
    mr = plan.motion
    return {
        **plan.request.to_dict(),
        "pick_id": pick_ids[plan.request.pick] if plan.request.pick < len(pick_ids) else None,
        "step": int(plan.step),
        "planned": True,
        "ok": bool(plan.ok),
        "feasible": bool(r.feasible),
        "p_grasp": _f(r.p_grasp),
        "p_place": _f(r.p_place),
        "p_joint": _f(r.p_joint),
        "reason": r.reason,
        "cautions": [c.to_dict() for c in r.cautions],
        "iterations": int(r.iterations),
        "plan_time_s": _f(r.timings.get("total", 0.0)),
        "x_p": _fl(r.place.x_p),
        "motion": None
        if mr is None
        else {
            **motion_info(mr),
            "reason": mr.reason,
            "duration_s": _f(mr.motion.duration) if mr.success else None,
        },
        "update_ms": {k: _f(v) for k, v in plan.update_ms.items()},
    }


def simulation_outcome(out: Any) -> dict[str, Any]:
    """An :class:`app.sim.executor.ExecutionOutcome` as JSON (what the page shows)."""
    return {
        "success": bool(out.success),
        "grasp_success": bool(out.grasp_success),
        "place_success": bool(out.place_success),
        "collision_free": bool(out.collision_free),
        "others_undisturbed": bool(out.others_undisturbed),
        "lift_m": _f(out.lift_m),
        "position_error_m": _f(out.position_error_m),
        "yaw_error_deg": _f(out.yaw_error_deg),
        "tilt_deg": _f(out.tilt_deg),
        "sim_time_s": _f(out.sim_time_s),
        "wall_time_s": _f(out.wall_time_s),
        "collisions": [c.describe() for c in out.collisions][:10],
        "contacts": [
            {
                "phase": c.phase,
                "link": c.link,
                "body": c.body,
                "kind": c.kind,
                "impulse": _f(c.impulse),
                "t_first": _f(c.t_first),
                "text": c.describe(),
            }
            for c in out.collisions
            if c.collision
        ][:20],
        "reason": out.reason,
    }


def join_recordings(recordings: list[Any], gap_s: float = 0.0) -> Any:
    """The recordings of a sequence's tasks as one (:class:`app.sim.executor.ExecutionRecording`),
    each task's times shifted to start where the previous one ends (``gap_s`` later); None when
    there is none."""
    recs = [r for r in recordings if r is not None and len(r.t)]
    if not recs:
        return None
    ts, t0 = [], 0.0
    for r in recs:
        t = np.asarray(r.t, dtype=np.float64) - float(r.t[0]) + t0
        ts.append(t)
        t0 = float(t[-1]) + max(gap_s, 1e-3)
    return replace(
        recs[0],
        t=np.concatenate(ts),
        phase=tuple(p for r in recs for p in r.phase),
        arm_q=np.concatenate([r.arm_q for r in recs]),
        hand_q=np.concatenate([r.hand_q for r in recs]),
        T_world_obj=np.concatenate([r.T_world_obj for r in recs]),
    )


@dataclass
class SequenceSimulationRun:
    """One simulation of a whole sequence in one SAPIEN world
    (:func:`app.sim.executor.execute_sequence`): its content hash, verdict, per task outcome and
    the joined recording (for the replay)."""

    sequence_id: str
    digest: str
    status: str = "queued"  # queued | running | done | failed
    success: bool | None = None
    reason: str = ""
    tasks: list[dict[str, Any]] = field(default_factory=list)
    outcome: dict[str, Any] = field(default_factory=dict)
    recording: Any = field(default=None, repr=False)
    done: threading.Event = field(default_factory=threading.Event, repr=False)

    def to_dict(self) -> dict[str, Any]:
        return {
            "status": self.status,
            "success": self.success,
            "reason": self.reason,
            "digest": self.digest,
            "tasks": self.tasks,
            "outcome": self.outcome,
            "recorded_frames": 0 if self.recording is None else len(self.recording.t),
        }


class SequenceJob(EventJob):
    """One sequence request: the tasks (as asked and resolved on the scene), its events (the
    order, per task its start, iterates and plan, then the result), the
    :class:`app.planning.rearrange.SequencePlan`, its sequence file document and content hash,
    its simulation."""

    kind = "sequence"
    path = "/api/sequences"

    def __init__(
        self, sequence_id: str, scene: Any, request: Any, tasks: tuple, pick_ids: list
    ) -> None:
        super().__init__(sequence_id)
        self.scene = scene.name
        #: The scene state the sequence was planned in, for its simulation.
        self.scene_state = scene
        self.request = request  # TaskSequence
        self.tasks = tasks  # ResolvedTask per task, in list order
        self.pick_ids = pick_ids
        self.order: list[int] | None = None
        self.started: dict[str, Any] | None = None
        self.rows: dict[int, dict[str, Any]] = {}
        self.current: dict[str, int] | None = None
        self.plan: Any = None
        self.doc: dict[str, Any] | None = None
        self.digest: str | None = None
        self.simulation: SequenceSimulationRun | None = None
        self.last_iterate: dict[str, Any] | None = None
        self.n_iterates = 0

    def task_rows(self) -> list[dict[str, Any]]:
        """Per task in list order: the request, and once planned its result; with the
        simulation's outcome of that task once simulated."""
        sim = {}
        if self.simulation is not None:
            sim = {int(t["task"]): t for t in self.simulation.tasks}
        out = []
        for t in self.tasks:
            row = self.rows.get(t.task) or {
                **t.to_dict(),
                "pick_id": self.pick_ids[t.pick] if t.pick < len(self.pick_ids) else None,
                "planned": False,
            }
            out.append({**row, "simulation": sim.get(t.task)})
        return out

    def to_dict(self) -> dict[str, Any]:
        p = self.plan
        return {
            "id": self.id,
            "scene": self.scene,
            "status": self.status,
            "error": self.error,
            "order_mode": self.request.order,
            "request": self.request.to_dict(),
            "order": self.order,
            "needed_order": None if self.started is None else self.started["needed_order"],
            "dependencies": [] if self.started is None else self.started["dependencies"],
            "conflicts": [] if self.started is None else self.started["conflicts"],
            "tasks": self.task_rows(),
            "current": self.current,
            "created": self.created,
            "n_iterates": self.n_iterates,
            "last_iterate": None
            if self.last_iterate is None
            else {k: v for k, v in self.last_iterate.items() if not isinstance(v, list)},
            "feasible": None if p is None else bool(p.feasible),
            "failed_task": None if p is None else p.failed,
            "time_s": None if p is None else _f(p.time_s),
            "digest": self.digest,
            "simulation": None if self.simulation is None else self.simulation.to_dict(),
        }


def sequence_started_event(ev: Any) -> dict[str, Any]:
    """A :class:`app.planning.rearrange.SequenceStarted` as JSON."""
    return {
        "order": [int(i) for i in ev.order],
        "needed_order": None if ev.needed_order is None else [int(i) for i in ev.needed_order],
        "dependencies": [
            {"before": d.before, "after": d.after, "object": d.obj, "reason": d.reason}
            for d in ev.dependencies
        ],
        "conflicts": list(ev.conflicts),
    }


# --------------------------------------------------------------------------------------------
# Plan content digest
# --------------------------------------------------------------------------------------------


def plan_document(job: PlanJob, scene: SceneState) -> dict[str, Any]:
    """The plan file document (:mod:`app.plan_file`, with its ``content_hash``) of a finished
    plan: what the simulation approves and the commit checks."""
    from app import pipeline
    from app.plan_file import plan_document as make

    return make(
        scene=scene.name,
        scene_kind=scene.kind,
        capture_digest=pipeline.capture_digest(scene.inputs.capture),
        pick_id=pipeline.pick_id(scene.inputs),
        result=job.result,
        motion=job.motion,
        motion_reason=job.motion_reason,
    )


def plan_digest(job: PlanJob) -> str | None:
    """The SHA-256 content hash of the plan's document as it is now (None without one)."""
    from app.plan_file import content_hash

    return None if job.plan_doc is None else content_hash(job.plan_doc)


# --------------------------------------------------------------------------------------------
# The session
# --------------------------------------------------------------------------------------------


class Session:
    """The shared state of the workstation; see the module docstring.

    Args:
        settings: the server settings (planner size, driver, seed).
        history: the SQLite history.
        planner: an already warmed-up :class:`JointPlanner` to reuse (else built by
            :meth:`start`).
        scene_cache: loaded scenes by name, shared between sessions (tests, restarts).
    """

    def __init__(
        self,
        settings: ServerSettings,
        history: History,
        *,
        planner: Any = None,
        scene_cache: dict[str, SceneState] | None = None,
    ) -> None:
        self.settings = settings
        self.history = history
        self.planner = planner
        self.model_note = ""
        self._scene_cache = {} if scene_cache is None else scene_cache
        self._scene: SceneState | None = None
        self.target = SE2(0.0, 0.0, 0.0)
        self.alpha = 1.0
        self.method = "joint"
        self._plans: dict[str, PlanJob] = {}
        self._order: list[str] = []
        self._sequences: dict[str, SequenceJob] = {}
        self._sequence_order: list[str] = []
        #: The rearrangement scene (:func:`app.pipeline.rearrange_scene`) per scene state.
        self._rearrange_scenes: dict[int, Any] = {}
        self._lock = threading.RLock()
        self._listeners: list[Listener] = []
        self._jobs = ThreadPoolExecutor(max_workers=1, thread_name_prefix="pnp-job")
        self._driver_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="pnp-driver")
        self._driver: Any = None
        self._commit: CommitRun | None = None
        self.warmup_s: float | None = None
        #: What :meth:`start` found still running in the history and marked interrupted.
        self.interrupted: Any = None

    # ------------------------------------------------------------------ life cycle

    def planner_config(self):
        from dataclasses import replace

        from app.planning.planner import PlannerConfig

        s = self.settings
        base = PlannerConfig()
        # The settings size the joint solve; everything else is the planner's own defaults
        # (the same as the CLI's).
        al = replace(
            base.al,
            outer_iterations=s.outer_iterations,
            inner=replace(base.al.inner, max_iterations=s.inner_iterations),
        )
        return replace(
            base, n_starts=s.n_starts, n_grasp_samples=s.grasp_samples, al=al, seed=s.seed
        )

    def start(self) -> None:
        """Mark what the last server left running as interrupted, load the grasp model and the
        planner, load the start-up scene, warm the planner up."""
        self.interrupted = self.history.mark_interrupted()
        if self.interrupted.plans or self.interrupted.simulations or self.interrupted.commits:
            log.warning(
                "marked as interrupted (the server stopped under them): plans %s, "
                "simulations %s, commits %s",
                list(self.interrupted.plans),
                list(self.interrupted.simulations),
                list(self.interrupted.commits),
            )
        if self.planner is None:
            self.planner = self._build_planner()
        self.load_scene(self.settings.scene)
        if self.settings.warmup:
            self.warmup()

    def _build_planner(self):
        from app.pipeline import load_grasp_model
        from app.planning.planner import JointPlanner

        try:
            model = load_grasp_model(self.settings.weights)
        except PnpError as exc:
            if not self.settings.allow_untrained:
                raise
            from app.planning.grasp_model import GraspModel

            self.model_note = f"untrained grasp model ({exc})"
            log.warning("planning with an untrained grasp model: %s", exc)
            model = GraspModel()
        return JointPlanner(model, self.planner_config())

    def warmup(self) -> float:
        """A tiny plan on the loaded scene (first-call costs paid at start-up); seconds taken."""
        from app.planning.optim import ALConfig, LBFGSConfig
        from app.planning.planner import JointPlanner, PlanRequest

        t0 = time.perf_counter()
        tiny = replace(
            self.planner.config,
            n_starts=2,
            n_grasp_samples=32,
            al=ALConfig(outer_iterations=1, inner=LBFGSConfig(max_iterations=1)),
        )
        planner = JointPlanner(self.planner.model, tiny)
        planner.arm = self.planner.arm
        with self._lock:
            scene = self.scene
        try:
            planner.plan(scene.inputs.planning_scene, PlanRequest(self.target, self.alpha))
        except PnpError as exc:  # a scene without a reachable grasp still warms the model up
            log.info("warm-up plan found nothing: %s", exc)
        # The motion's time parameterisation: its first call imports TOPP-RA (which imports
        # matplotlib, about half a second), paid here rather than in the first plan's motion.
        from app.planning.transfer import time_parameterize
        from app.robot.model import ARM_ACC_LIMITS, ARM_HOME_Q, ARM_VEL_LIMITS

        q0 = np.asarray(ARM_HOME_Q, dtype=np.float64)
        time_parameterize(
            np.stack([q0, q0 + 0.1]), np.asarray(ARM_VEL_LIMITS), np.asarray(ARM_ACC_LIMITS)
        )
        self.warmup_s = time.perf_counter() - t0
        return self.warmup_s

    def close(self) -> None:
        """Cancel running plans, stop the driver, release the threads."""
        with self._lock:
            jobs: list[EventJob] = [*self._plans.values(), *self._sequences.values()]
        for job in jobs:
            job.cancel_requested.set()
        self._jobs.shutdown(wait=True, cancel_futures=True)
        if self._driver is not None:
            try:
                self._driver.stop()
            except PnpError:
                pass
        self._driver_pool.shutdown(wait=True, cancel_futures=True)
        if self._driver is not None:
            self._driver.close()
            self._driver = None

    # ------------------------------------------------------------------ listeners

    def subscribe(self, listener: Listener) -> None:
        """Call ``listener(kind, payload)`` on every change (from whatever thread made it).

        Kinds: ``scene``, ``target``, ``plan_started``, ``iterate``, ``plan_finished``,
        ``simulation``, ``commit``, ``driver`` (the robot state acknowledged); of sequences
        ``sequence_started``, ``task_planned``, ``sequence_finished``, ``sequence_simulation``.
        """
        self._listeners.append(listener)

    def _emit(self, kind: str, **payload: Any) -> None:
        for fn in list(self._listeners):
            try:
                fn(kind, payload)
            except Exception:  # a broken view must not break planning
                log.exception("session listener failed on %s", kind)

    # ------------------------------------------------------------------ scenes

    @property
    def scene(self) -> SceneState:
        if self._scene is None:
            raise ConflictError("no scene is loaded yet: POST /api/session/scene {'name': ...}")
        return self._scene

    def scenes(self) -> list[dict[str, Any]]:
        from app.scenes.catalog import list_scenes

        current = self._scene.name if self._scene is not None else None
        return [
            {"name": e.name, "kind": e.kind, "current": e.name == current} for e in list_scenes()
        ]

    def _busy_plan(self) -> EventJob | None:
        """The plan or sequence still queued or running (one at a time), or None."""
        with self._lock:
            for pid in reversed(self._order):
                job = self._plans[pid]
                if not job.finished:
                    return job
            for sid in reversed(self._sequence_order):
                seq = self._sequences[sid]
                if not seq.finished:
                    return seq
        return None

    def load_scene(self, name: str) -> SceneState:
        """Load a shipped scene by name (never a path) and make it the session's scene.

        Raises:
            InputError: ``scene``: unknown name, or anything that looks like a path.
            ConflictError: a plan is running.
        """
        from app.scenes.catalog import resolve_scene

        entry = resolve_scene(name, allow_paths=False)
        busy = self._busy_plan()
        if busy is not None:
            raise ConflictError(
                f"{busy.kind} {busy.id} is still {busy.status}: cancel it "
                f"(POST {busy.path}/{busy.id}/cancel) before changing the scene"
            )
        state = self._scene_cache.get(entry.name)
        if state is None:
            state = self._load_state(entry)
            self._scene_cache[entry.name] = state
        with self._lock:
            self._scene = state
            t = state.inputs.task.target
            self.target = SE2(float(t.x), float(t.y), float(t.yaw))
        self._emit("scene", scene=state)
        self._emit("target", target=self.target, alpha=self.alpha)
        return state

    def _load_state(self, entry) -> SceneState:
        from app.pipeline import load_planning_inputs

        inputs = load_planning_inputs(entry.name, self.settings.seed, allow_paths=False)
        ps = inputs.planning_scene
        if inputs.spec is not None:
            tmin, tmax = tuple(inputs.spec.table.min), tuple(inputs.spec.table.max)
        else:  # a recorded capture: the table is what the camera saw of it
            pts = np.asarray(inputs.perception.table_points)
            tmin = tuple(float(v) for v in pts[:, :2].min(0))
            tmax = tuple(float(v) for v in pts[:, :2].max(0))
        return SceneState(
            name=entry.name,
            kind=entry.kind,
            inputs=inputs,
            table_min=(float(tmin[0]), float(tmin[1])),
            table_max=(float(tmax[0]), float(tmax[1])),
            table_height=float(ps.table_height),
        )

    # ------------------------------------------------------------------ pick

    def set_pick(
        self, index: int | None = None, point: tuple[float, float, float] | None = None
    ) -> dict[str, Any]:
        """Make observed object ``index`` (or the one nearest to world ``point``) the object to
        move: its cloud becomes ``Z_O``, the rest ``Z_E``; plans from now on pick it.

        Raises:
            InputError: neither or both of ``index`` and ``point``.
            SceneConflictError: no such object in the loaded scene, nothing near the point.
            ConflictError: a plan is running.
        """
        from app import pipeline

        if (index is None) == (point is None):
            raise InputError("pick", "give exactly one of index and point")
        busy = self._busy_plan()
        if busy is not None:
            raise ConflictError(
                f"{busy.kind} {busy.id} is still {busy.status}: cancel it "
                f"(POST {busy.path}/{busy.id}/cancel) before changing the pick"
            )
        scene = self.scene
        objects = scene.inputs.perception.objects
        if point is not None:
            index, dist = pipeline.nearest_object(scene.inputs, point)
            tol = 0.05
            if dist > tol:
                raise SceneConflictError(
                    "pick.point",
                    f"no object within {tol:.2f} m of ({point[0]:.3f}, {point[1]:.3f}, "
                    f"{point[2]:.3f}): the nearest, #{index}, is {dist:.3f} m away",
                )
        assert index is not None
        if not 0 <= index < len(objects):
            raise SceneConflictError(
                "pick.index",
                f"scene {scene.name} has {len(objects)} objects (0..{len(objects) - 1}), "
                f"got {index}",
            )
        if index != scene.inputs.perception.pick_index:
            try:
                inputs = pipeline.with_pick(scene.inputs, index)
            except InputError as exc:
                raise SceneConflictError(exc.field, exc.message) from None
            except PnpError as exc:  # perception of that object failed: not with this scene
                raise SceneConflictError("pick.index", str(exc)) from None
            state = replace(scene, inputs=inputs)
            with self._lock:
                self._scene = state
            self._emit("scene", scene=state)
        return self.scene.pick_dict() or {}

    # ------------------------------------------------------------------ target

    def check_target(self, x: float, y: float, yaw: float) -> SE2:
        """The target as an SE2 (yaw wrapped), or an InputError saying where it may go."""
        vals = {"x": x, "y": y, "yaw": yaw}
        for k, v in vals.items():
            if not isinstance(v, int | float) or not math.isfinite(v):
                raise InputError(f"target.{k}", f"must be a finite number, got {v!r}")
        scene = self.scene
        (x0, y0), (x1, y1) = scene.table_min, scene.table_max
        if not (x0 <= x <= x1 and y0 <= y <= y1):
            raise SceneConflictError(
                "target",
                f"({x:.3f}, {y:.3f}) is off the table (x {x0:.3f}..{x1:.3f}, "
                f"y {y0:.3f}..{y1:.3f}); put it inside the place region",
            )
        r = scene.region
        if not r.contains(x, y):
            raise SceneConflictError(
                "target",
                f"({x:.3f}, {y:.3f}) is outside the place region "
                f"x {r.min[0]:.3f}..{r.max[0]:.3f}, y {r.min[1]:.3f}..{r.max[1]:.3f}",
            )
        return SE2(float(x), float(y), _wrap(float(yaw)))

    @staticmethod
    def check_alpha(alpha: Any) -> float:
        if (
            isinstance(alpha, bool)
            or not isinstance(alpha, int | float)
            or not math.isfinite(alpha)
            or alpha <= 0
        ):
            raise InputError("alpha", f"must be a finite number > 0, got {alpha!r}")
        return float(alpha)

    def set_target(
        self, x: float, y: float, yaw: float, alpha: float | None = None
    ) -> dict[str, Any]:
        target = self.check_target(x, y, yaw)
        a = self.alpha if alpha is None else self.check_alpha(alpha)
        with self._lock:
            self.target, self.alpha = target, a
        self._emit("target", target=target, alpha=a)
        return self.target_dict()

    def set_method(self, method: str) -> None:
        from app.planning.planner import METHODS

        if method not in METHODS:
            raise InputError("method", f"unknown method {method!r}; one of {list(METHODS)}")
        self.method = method

    def target_dict(self) -> dict[str, Any]:
        t = self.target
        return {"x": t.x, "y": t.y, "yaw": t.yaw, "alpha": self.alpha}

    def state(self) -> dict[str, Any]:
        """The session as JSON: scene, target, alpha, method, latest plan and sequence, driver."""
        latest = self.latest_plan()
        latest_sequence = self.latest_sequence()
        return {
            "scene": None if self._scene is None else self._scene.to_dict(),
            "target": self.target_dict(),
            "method": self.method,
            "model": self.model_note or "trained",
            "latest_plan": None if latest is None else latest.id,
            "latest_sequence": None if latest_sequence is None else latest_sequence.id,
            "driver": self.driver_status(),
        }

    # ------------------------------------------------------------------ plans

    def latest_plan(self) -> PlanJob | None:
        with self._lock:
            return self._plans[self._order[-1]] if self._order else None

    def plan(self, plan_id: str) -> PlanJob:
        with self._lock:
            job = self._plans.get(plan_id)
        if job is None:
            raise NotFoundError(f"no plan {plan_id!r} in this session (plans live until restart)")
        return job

    def submit_plan(
        self,
        method: str | None = None,
        alpha: float | None = None,
        target: tuple[float, float, float] | None = None,
    ) -> PlanJob:
        """Queue a plan (the session's method, target and alpha unless given; given ones become
        the session's); returns its job.

        Raises:
            InputError: ``method``, ``alpha`` or ``target`` is invalid.
            ConflictError: another plan is still queued or running.
        """
        from app.planning.planner import PlanRequest

        scene = self.scene
        m = self.method if method is None else method
        a = self.alpha if alpha is None else self.check_alpha(alpha)
        t = self.target if target is None else self.check_target(*target)
        request = PlanRequest(target=t, alpha=a, method=m)
        try:
            request.validate(scene.region)
        except InputError as exc:
            if exc.field != "target":
                raise
            raise SceneConflictError(exc.field, exc.message) from None
        with self._lock:
            busy = self._busy_plan()
            if busy is not None:
                raise ConflictError(
                    f"{busy.kind} {busy.id} is still {busy.status}: wait for it or cancel it "
                    f"(POST {busy.path}/{busy.id}/cancel)"
                )
            pick = scene.pick_dict()
            job = PlanJob(uuid.uuid4().hex[:12], scene.name, request, pick)
            job.scene_state = scene
            self._plans[job.id] = job
            self._order.append(job.id)
            # One state for every front end: what a plan was asked with becomes the session's
            # method, target and alpha (the page and the 3-D view never diverge).
            changed = (t, a) != (self.target, self.alpha)
            self.target, self.alpha, self.method = t, a, m
        if changed:
            self._emit("target", target=t, alpha=a)
        self.history.plan_started(job.id, scene.name, m, a, (t.x, t.y, t.yaw), pick=pick)
        self._emit("plan_started", job=job)
        self._jobs.submit(self._run_plan, job, scene)
        return job

    def cancel_plan(self, plan_id: str) -> PlanJob:
        """Ask a queued or running plan to stop (it ends ``cancelled``); no-op once finished."""
        job = self.plan(plan_id)
        if not job.finished:
            job.cancel_requested.set()
        return job

    def _end(self, job: PlanJob, status: str, event: str, data: dict[str, Any]) -> None:
        job.add_event(event, data)
        s = job.summary() or None
        self.history.plan_finished(
            job.id,
            status,
            feasible=None if job.result is None else bool(job.result.feasible),
            reason=job.error or (job.result.reason if job.result is not None else ""),
            digest=job.digest,
            summary=s,
        )
        job.finish(status)
        self._emit("plan_finished", job=job)

    def _run_plan(self, job: PlanJob, scene: SceneState) -> None:
        from app.planning.planner import PlanIterate

        if job.cancel_requested.is_set():
            self._end(job, "cancelled", "cancelled", {"reason": "cancelled before it started"})
            return
        job.status = "running"
        gen = None
        try:
            gen = self.planner.iterate(scene.inputs.planning_scene, job.request)
            for item in gen:
                if job.cancel_requested.is_set():
                    gen.close()
                    n = job.n_iterates
                    self._end(
                        job, "cancelled", "cancelled", {"reason": f"cancelled after {n} iterates"}
                    )
                    return
                if isinstance(item, PlanIterate):
                    ev = iterate_event(item)
                    job.last_iterate = ev
                    job.n_iterates += 1
                    job.add_event("iterate", ev)
                    self.history.plan_iterate(
                        job.id,
                        ev["iteration"],
                        ev["stage"],
                        ev["best_cost"],
                        ev["best_F"],
                        ev["best_H"],
                        ev["best_violation"],
                        ev["n_feasible"],
                        ev["elapsed_s"],
                    )
                    self._emit("iterate", job=job, item=item)
                else:
                    job.result = item
            if job.cancel_requested.is_set():
                self._end(job, "cancelled", "cancelled", {"reason": "cancelled at the end"})
                return
            if job.result.feasible:
                job.add_event("motion", {"status": "building"})
            self._build_motion(job, scene)
            if job.motion_info is not None:
                job.add_event("motion", {"status": "done", **job.motion_info})
            job.plan_doc = plan_document(job, scene)
            job.digest = str(job.plan_doc["content_hash"])
            self._end(job, "done", "result", job.to_dict())
        except PnpError as exc:
            job.error = str(exc)
            self._end(job, "failed", "error", {"detail": str(exc)})
        except Exception as exc:  # reported to the operator, logged with its traceback
            log.exception("plan %s failed", job.id)
            job.error = f"internal error: {type(exc).__name__}: {exc}"
            self._end(job, "failed", "error", {"detail": job.error})

    def _build_motion(self, job: PlanJob, scene: SceneState) -> None:
        if not job.result.feasible:
            job.motion_reason = f"no motion for an infeasible plan: {job.result.reason}"
            return
        from app.planning.motion import MotionConfig, build_motion_or_next

        config = MotionConfig(seed=self.settings.seed)
        if self._driver is not None:  # start where the robot is now
            st = self._driver.state()
            if st.connected and not st.busy:
                config = replace(config, q_home=tuple(float(v) for v in st.q))
        choice = build_motion_or_next(job.result, scene.inputs.planning_scene, config)
        job.result = choice.plan  # an alternative of the plan where it had no motion
        mr = choice.motion
        job.motion_info = motion_info(mr) | {
            "alternative": choice.alternative,
            "tried": list(choice.tried),
            "note": choice.reason if choice.success else "",
        }
        if choice.success:
            job.motion = mr.motion
        else:
            job.motion_reason = f"no collision-free motion: {choice.reason}"

    # ------------------------------------------------------------------ simulation

    def simulate(self, plan_id: str) -> SimulationRun:
        """Queue a SAPIEN run of a finished plan's motion; the outcome lands in the plan.

        Raises:
            ConflictError: the plan is not done, has no motion, or the scene is a recorded
                capture (there is no world to simulate).
        """
        job = self.plan(plan_id)
        if job.status != "done":
            raise ConflictError(f"plan {plan_id} is {job.status}; only a finished plan simulates")
        if job.motion is None:
            raise ConflictError(f"plan {plan_id} has no motion to simulate: {job.motion_reason}")
        scene = job.scene_state or self._scene_cache.get(job.scene) or self.scene
        if not scene.simulated:
            raise ConflictError(
                f"scene {scene.name} is a recorded capture: there is no simulated world to run "
                "the plan in"
            )
        with self._lock:
            if job.simulation is not None and not job.simulation.done.is_set():
                return job.simulation
            run = SimulationRun(plan_id=job.id, digest=str(job.digest))
            job.simulation = run
        self._jobs.submit(self._run_simulation, job, run, scene)
        self._emit("simulation", job=job, run=run)
        return run

    def _run_simulation(self, job: PlanJob, run: SimulationRun, scene: SceneState) -> None:
        from app.sim.executor import execute_motion

        run.status = "running"
        sim_id = self.history.simulation_started(job.id, run.digest)
        self._emit("simulation", job=job, run=run)
        try:
            capture = scene.inputs.capture
            from app.pipeline import pick_id as pick_of

            pick_id = str(pick_of(scene.inputs))
            out = execute_motion(
                scene.inputs.spec,
                job.motion,
                pick_id,
                job.result.T_move,
                truth=capture.truth,
                record=True,
                seed=self.settings.seed,
            )
            run.success = bool(out.success)
            run.reason = out.reason
            run.recording = out.recording
            run.outcome = simulation_outcome(out)
            run.status = "done"
        except PnpError as exc:
            run.success, run.reason, run.status = False, str(exc), "failed"
        except Exception as exc:
            log.exception("simulation of plan %s failed", job.id)
            run.success, run.status = False, "failed"
            run.reason = f"internal error: {type(exc).__name__}: {exc}"
        self.history.simulation_finished(
            sim_id, run.status, bool(run.success), run.reason, run.outcome
        )
        self._emit("simulation", job=job, run=run)
        run.done.set()

    # ------------------------------------------------------------------ commit and driver

    def can_commit(self, plan_id: str) -> bool:
        try:
            job = self.plan(plan_id)
        except NotFoundError:
            return False
        return (
            job.motion is not None
            and job.digest is not None
            and job.simulation is not None
            and job.simulation.success is True
            and job.simulation.digest == job.digest == plan_digest(job)
            and self.history.passed_simulation(job.digest)
        )

    def _make_driver(self):
        from app.planning.motion import MotionConfig

        if self.settings.driver == "file":
            from app.drivers.trajectory_file import TrajectoryFileConfig, TrajectoryFileDriver

            driver = TrajectoryFileDriver(
                self.settings.driver_out, TrajectoryFileConfig(initial_q=MotionConfig().q_home)
            )
        else:
            from app.drivers.sim_robot import SimRobotConfig, SimulatedRobotDriver

            speed = self.settings.driver_speed
            driver = SimulatedRobotDriver(
                SimRobotConfig(initial_q=MotionConfig().q_home, real_time_factor=speed or None)
            )
        driver.connect()
        return driver

    def _refuse_after_interrupted(self) -> None:
        """Refuse any commit while an interrupted commit waits for the robot's state."""
        pending = self.history.unacknowledged_commits()
        if pending:
            c = pending[0]
            raise ConflictError(
                f"commit refused: commit {c['id']} (plan {c['plan_id']}) was interrupted when the "
                "server stopped, so the robot's state is unknown: check the robot, then read and "
                "acknowledge its state (POST /api/driver/acknowledge) before anything else is "
                "committed"
            )

    def commit(self, plan_id: str) -> CommitRun:
        """Send a plan's motion to the driver: only a plan whose exact content passed a
        simulation, and only while the driver is idle.

        Raises:
            ConflictError: no passed simulation of this content, or the driver is busy.
        """
        job = self.plan(plan_id)
        self._refuse_after_interrupted()
        if not self.can_commit(plan_id):
            why = (
                "it has no motion"
                if job.motion is None
                else "its simulation did not succeed"
                if job.simulation is not None and job.simulation.done.is_set()
                else "it has not passed a simulation"
            )
            raise ConflictError(
                f"commit refused: plan {plan_id} (content sha256 {str(job.digest)[:12]}) cannot "
                f"go to the robot because {why}; simulate it first "
                f"(POST /api/plans/{plan_id}/simulate) and commit only after a success"
            )
        with self._lock:
            if self._commit is not None and not self._commit.done.is_set():
                raise ConflictError(
                    f"the driver is executing {self._commit.kind} {self._commit.plan_id}: wait "
                    "for it or stop it (POST /api/driver/stop)"
                )
            if self._driver is None:
                self._driver = self._make_driver()
            cid = self.history.commit_started(job.id, str(job.digest), self.settings.driver)
            run = CommitRun(cid, job.id, str(job.digest), self.settings.driver)
            self._commit = run
        self._driver_pool.submit(self._run_commit, job, run)
        self._emit("commit", run=run)
        return run

    def _run_commit(self, job: PlanJob, run: CommitRun) -> None:
        from app.drivers.base import execute_motion

        def progress(p) -> None:
            run.phase, run.progress = p.phase, float(p.overall)
            self._emit("commit", run=run)

        try:
            res = execute_motion(self._driver, job.motion, progress)
            run.status, run.reason = res.status.value, res.reason
            if res.ok:
                run.progress = 1.0
        except PnpError as exc:
            run.status, run.reason = "failed", str(exc)
        except Exception as exc:
            log.exception("commit of plan %s failed", job.id)
            run.status, run.reason = "failed", f"internal error: {type(exc).__name__}: {exc}"
        self.history.commit_finished(run.id, run.status, run.reason)
        self._emit("commit", run=run)
        run.done.set()

    @property
    def committing(self) -> bool:
        """Whether a commit is executing on the driver now."""
        c = self._commit
        return c is not None and not c.done.is_set()

    def _driver_state(self) -> dict[str, Any] | None:
        if self._driver is None:
            return None
        st = self._driver.state()
        return {
            "q": _fl(st.q),
            "preshape": _f(st.preshape),
            "gripper_closed": bool(st.gripper_closed),
            "open_flex": _f(st.open_flex),
            "connected": bool(st.connected),
            "busy": bool(st.busy),
            "time": _f(st.time),
        }

    def driver_status(self) -> dict[str, Any]:
        """The driver, its state, the current commit and the interrupted commits that wait for
        the operator to acknowledge the robot's state (``needs_acknowledgement``)."""
        c = self._commit
        pending = self.history.unacknowledged_commits()
        return {
            "driver": self.settings.driver,
            "connected": self._driver is not None,
            "state": self._driver_state(),
            "commit": None if c is None else c.to_dict(),
            "needs_acknowledgement": bool(pending),
            "interrupted_commits": pending,
        }

    def acknowledge_driver(self) -> dict[str, Any]:
        """The operator has checked the robot after an interrupted commit: connect the driver,
        read the state it reports, store it with the interrupted commits and allow commits again.
        Harmless when nothing was interrupted (it reports the state).

        Raises:
            ConflictError: a commit is running now (its state is known: wait or stop it).
        """
        with self._lock:
            if self._commit is not None and not self._commit.done.is_set():
                raise ConflictError(
                    f"the driver is executing {self._commit.kind} {self._commit.plan_id}: there "
                    "is nothing to acknowledge while a commit runs; wait for it or stop it "
                    "(POST /api/driver/stop)"
                )
            if self._driver is None:
                self._driver = self._make_driver()
            state = self._driver_state()
            ids = self.history.acknowledge_commits(state or {})
        if ids:
            log.info("the operator acknowledged the robot state after commits %s", ids)
        status = {**self.driver_status(), "acknowledged": ids, "reported_state": state}
        self._emit("driver", status=status)
        return status

    def stop_driver(self) -> dict[str, Any]:
        """Halt the robot now (the running commit ends stopped); harmless when idle."""
        if self._driver is not None:
            self._driver.stop()
        return self.driver_status()

    # ------------------------------------------------------------------ sequences

    def sequence(self, sequence_id: str) -> SequenceJob:
        with self._lock:
            job = self._sequences.get(sequence_id)
        if job is None:
            raise NotFoundError(
                f"no sequence {sequence_id!r} in this session (sequences live until restart)"
            )
        return job

    def latest_sequence(self) -> SequenceJob | None:
        with self._lock:
            return self._sequences[self._sequence_order[-1]] if self._sequence_order else None

    def _rearrange_scene(self, scene: SceneState) -> Any:
        """The loaded scene as a :class:`app.planning.rearrange.RearrangeScene` (built once per
        scene state)."""
        from app import pipeline

        key = id(scene.inputs.perception)
        with self._lock:
            rs = self._rearrange_scenes.get(key)
        if rs is None:
            rs = pipeline.rearrange_scene(scene.inputs)
            with self._lock:
                self._rearrange_scenes[key] = rs
        return rs

    def submit_sequence(self, doc: dict[str, Any]) -> SequenceJob:
        """Queue a sequence: ``doc`` is the task file's document ``{"tasks": [...], "order"?}``
        (:func:`app.planning.rearrange.parse_sequence`); each task is planned jointly on the
        scene the previous ones leave. Returns its job.

        Raises:
            InputError: a task's field is invalid (named ``tasks[i].field``).
            SceneConflictError: a task does not fit the loaded scene (no such object, nothing
                near the point, a target outside the place region), or ``"auto"`` finds no
                order (the tasks wait on each other).
            ConflictError: a plan or sequence is still queued or running.
        """
        from app import pipeline
        from app.planning.rearrange import (
            OrderError,
            parse_sequence,
            resolve_tasks,
            task_dependencies,
            task_order,
        )

        scene = self.scene
        sequence = parse_sequence(doc)
        try:
            rs = self._rearrange_scene(scene)
            tasks = resolve_tasks(sequence, rs, rs.config)
            if sequence.order == "auto":
                task_order(tasks, task_dependencies(tasks, rs, rs.config))
        except OrderError as exc:
            raise SceneConflictError("order", str(exc)) from None
        except InputError as exc:
            raise SceneConflictError(exc.field, exc.message) from None
        with self._lock:
            busy = self._busy_plan()
            if busy is not None:
                raise ConflictError(
                    f"{busy.kind} {busy.id} is still {busy.status}: wait for it or cancel it "
                    f"(POST {busy.path}/{busy.id}/cancel)"
                )
            job = SequenceJob(
                uuid.uuid4().hex[:12], scene, sequence, tasks, pipeline.object_ids(scene.inputs)
            )
            self._sequences[job.id] = job
            self._sequence_order.append(job.id)
        self.history.sequence_started(job.id, scene.name, sequence.to_dict())
        self._emit("sequence_started", job=job)
        self._jobs.submit(self._run_sequence, job, scene, rs)
        return job

    def cancel_sequence(self, sequence_id: str) -> SequenceJob:
        """Ask a queued or running sequence to stop (it ends ``cancelled``); no-op once
        finished."""
        job = self.sequence(sequence_id)
        if not job.finished:
            job.cancel_requested.set()
        return job

    def _end_sequence(self, job: SequenceJob, status: str, event: str, data: dict) -> None:
        job.add_event(event, data)
        p = job.plan
        self.history.sequence_finished(
            job.id,
            status,
            feasible=None if p is None else bool(p.feasible),
            reason=job.error,
            digest=job.digest,
            order=job.order,
            time_s=None if p is None else float(p.time_s),
            summary={"tasks": job.task_rows()} if p is not None else None,
        )
        job.finish(status)
        self._emit("sequence_finished", job=job)

    def _sequence_motion_config(self) -> Any:
        from app.planning.motion import MotionConfig

        config = MotionConfig(seed=self.settings.seed)
        if self._driver is not None:  # the first task starts where the robot is now
            st = self._driver.state()
            if st.connected and not st.busy:
                config = replace(config, q_home=tuple(float(v) for v in st.q))
        return config

    def _run_sequence(self, job: SequenceJob, scene: SceneState, rs: Any) -> None:
        from app import pipeline
        from app.planning.rearrange import (
            SequencePlan,
            SequenceStarted,
            TaskIterate,
            TaskPlanned,
            TaskStarted,
            plan_sequence,
        )
        from app.sequence_file import sequence_document

        if job.cancel_requested.is_set():
            data = {"reason": "cancelled before it started"}
            self._end_sequence(job, "cancelled", "cancelled", data)
            return
        job.status = "running"
        gen = None
        try:
            gen = plan_sequence(
                self.planner,
                rs,
                job.tasks,
                job.request.order,
                motion_config=self._sequence_motion_config(),
            )
            for ev in gen:
                if job.cancel_requested.is_set():
                    gen.close()
                    done = len(job.rows)
                    data = {"reason": f"cancelled after {done} of {len(job.tasks)} tasks"}
                    self._end_sequence(job, "cancelled", "cancelled", data)
                    return
                if isinstance(ev, SequenceStarted):
                    job.started = sequence_started_event(ev)
                    job.order = job.started["order"]
                    job.add_event("sequence", job.started)
                elif isinstance(ev, TaskStarted):
                    job.current = {"step": int(ev.step), "task": int(ev.task)}
                    job.add_event(
                        "task_started",
                        {"step": int(ev.step), "task": int(ev.task), "pick": int(ev.pick)},
                    )
                elif isinstance(ev, TaskIterate):
                    data = {"step": int(ev.step), "task": int(ev.task), **iterate_event(ev.iterate)}
                    job.last_iterate = data
                    job.n_iterates += 1
                    job.add_event("iterate", data)
                elif isinstance(ev, TaskPlanned):
                    row = task_row(ev.plan, job.pick_ids)
                    job.rows[int(ev.plan.task)] = row
                    job.add_event("task_planned", row)
                    self._emit("task_planned", job=job, plan=ev.plan)
                elif isinstance(ev, SequencePlan):
                    job.plan = ev
            if job.cancel_requested.is_set():
                data = {"reason": "cancelled at the end"}
                self._end_sequence(job, "cancelled", "cancelled", data)
                return
            job.current = None
            job.doc = sequence_document(
                scene=scene.name,
                scene_kind=scene.kind,
                capture_digest=pipeline.capture_digest(scene.inputs.capture),
                seed=int(self.settings.seed),
                sequence=job.request,
                plan=job.plan,
                pick_ids=job.pick_ids,
            )
            job.digest = str(job.doc["content_hash"])
            self._end_sequence(job, "done", "result", job.to_dict())
        except PnpError as exc:
            job.error = str(exc)
            self._end_sequence(job, "failed", "error", {"detail": str(exc)})
        except Exception as exc:  # reported to the operator, logged with its traceback
            log.exception("sequence %s failed", job.id)
            job.error = f"internal error: {type(exc).__name__}: {exc}"
            self._end_sequence(job, "failed", "error", {"detail": job.error})

    def simulate_sequence(self, sequence_id: str) -> SequenceSimulationRun:
        """Queue a SAPIEN run of a planned sequence: every task's motion, one after the other,
        in one world (:func:`app.sim.executor.execute_sequence`); the outcome lands in the job.

        Raises:
            ConflictError: the sequence is not done or not feasible, or the scene is a recorded
                capture (there is no world to simulate).
        """
        job = self.sequence(sequence_id)
        if job.status != "done" or job.doc is None:
            raise ConflictError(
                f"sequence {sequence_id} is {job.status}; only a planned sequence simulates"
            )
        if not job.doc["feasible"]:
            failed = job.plan.failed if job.plan is not None else None
            raise ConflictError(
                f"sequence {sequence_id} has no motion for every task (task {failed} failed): "
                "there is nothing whole to simulate; change that task and plan again"
            )
        scene = job.scene_state
        if not scene.simulated:
            raise ConflictError(
                f"scene {scene.name} is a recorded capture: there is no simulated world to run "
                "the sequence in"
            )
        with self._lock:
            if job.simulation is not None and not job.simulation.done.is_set():
                return job.simulation
            run = SequenceSimulationRun(sequence_id=job.id, digest=str(job.digest))
            job.simulation = run
        self._jobs.submit(self._run_sequence_simulation, job, run, scene)
        self._emit("sequence_simulation", job=job, run=run)
        return run

    def _run_sequence_simulation(
        self, job: SequenceJob, run: SequenceSimulationRun, scene: SceneState
    ) -> None:
        from app.plan_file import content_hash
        from app.sequence_file import sequence_motions
        from app.sim.executor import SequenceStep, execute_sequence

        run.status = "running"
        sim_id = self.history.simulation_started(job.id, run.digest, kind="sequence")
        self._emit("sequence_simulation", job=job, run=run)
        try:
            doc = job.doc
            assert doc is not None
            # What runs is the document whose hash the simulation records, nothing else.
            if content_hash(doc) != run.digest:
                raise ConflictError(
                    f"sequence {job.id} changed after planning (its content no longer matches "
                    "its hash): plan it again"
                )
            motions = sequence_motions(doc)
            steps = []
            for k, (st, motion) in enumerate(zip(doc["steps"], motions, strict=True)):
                if st["pick_id"] is None:
                    raise ConflictError(
                        f"steps[{k}].pick_id: task {st['task']} picks observed object "
                        f"{st['pick']}, which is no object of the simulated scene"
                    )
                steps.append(
                    SequenceStep(motion, str(st["pick_id"]), np.asarray(st["T_move"], float))
                )
            out = execute_sequence(
                scene.inputs.spec,
                steps,
                truth=scene.inputs.capture.truth,
                record=True,
                seed=self.settings.seed,
            )
            run.success = bool(out.success)
            run.reason = out.reason
            run.tasks = [
                {"step": k, "task": int(doc["steps"][k]["task"]), **simulation_outcome(o)}
                for k, o in enumerate(out.tasks)
            ]
            run.recording = join_recordings([o.recording for o in out.tasks])
            run.outcome = {
                "success": bool(out.success),
                "n_tasks": int(out.n_steps),
                "n_run": len(out.tasks),
                "untouched_undisturbed": bool(out.untouched_undisturbed),
                "max_untouched_displacement_m": _f(out.max_untouched_displacement_m),
                "sim_time_s": _f(out.sim_time_s),
                "wall_time_s": _f(out.wall_time_s),
                "reason": out.reason,
            }
            run.status = "done"
        except PnpError as exc:
            run.success, run.reason, run.status = False, str(exc), "failed"
        except Exception as exc:
            log.exception("simulation of sequence %s failed", job.id)
            run.success, run.status = False, "failed"
            run.reason = f"internal error: {type(exc).__name__}: {exc}"
        self.history.simulation_finished(
            sim_id, run.status, bool(run.success), run.reason, {**run.outcome, "tasks": run.tasks}
        )
        self._emit("sequence_simulation", job=job, run=run)
        run.done.set()

    def _sequence_simulations(self, digest: str) -> list[Any]:
        from app.sequence_file import SequenceSimulation

        return [SequenceSimulation(digest, ok) for ok in self.history.simulation_results(digest)]

    def can_commit_sequence(self, sequence_id: str) -> bool:
        """Whether the sequence passes the commit gate now (its exact content hash passed a
        simulation)."""
        from app.sequence_file import SequenceCommitRefused, check_commit

        try:
            job = self.sequence(sequence_id)
        except NotFoundError:
            return False
        if job.doc is None or job.digest is None:
            return False
        try:
            check_commit(job.doc, self._sequence_simulations(job.digest))
        except SequenceCommitRefused:
            return False
        return True

    def commit_sequence(self, sequence_id: str) -> CommitRun:
        """Send a sequence to the driver, task by task with the limit guard: only a sequence
        whose exact content hash passed a simulation, and only while the driver is idle.

        Raises:
            ConflictError: an interrupted commit waits for the robot state, the sequence has
                not been planned or its exact content has not passed a simulation, or the
                driver is busy.
        """
        from app.sequence_file import SequenceCommitRefused, check_commit

        job = self.sequence(sequence_id)
        self._refuse_after_interrupted()
        if job.doc is None or job.digest is None:
            raise ConflictError(
                f"commit refused: sequence {sequence_id} is {job.status}, it has no planned "
                "content to simulate or commit"
            )
        try:
            check_commit(job.doc, self._sequence_simulations(job.digest))
        except SequenceCommitRefused as exc:
            raise ConflictError(
                f"{exc} (POST /api/sequences/{sequence_id}/simulate)"
                if "simulat" in str(exc)
                else str(exc)
            ) from None
        with self._lock:
            if self._commit is not None and not self._commit.done.is_set():
                raise ConflictError(
                    f"the driver is executing {self._commit.kind} {self._commit.plan_id}: wait "
                    "for it or stop it (POST /api/driver/stop)"
                )
            if self._driver is None:
                self._driver = self._make_driver()
            cid = self.history.commit_started(
                job.id, job.digest, self.settings.driver, kind="sequence"
            )
            run = CommitRun(
                cid,
                job.id,
                job.digest,
                self.settings.driver,
                kind="sequence",
                n_tasks=len(job.doc["steps"]),
            )
            self._commit = run
        self._driver_pool.submit(self._run_sequence_commit, job, run)
        self._emit("commit", run=run)
        return run

    def _run_sequence_commit(self, job: SequenceJob, run: CommitRun) -> None:
        from app.sequence_file import commit_sequence

        doc = job.doc
        assert doc is not None and job.digest is not None
        tasks = [int(s["task"]) for s in doc["steps"]]
        n = max(len(tasks), 1)

        def progress(k: int, p) -> None:
            run.step, run.task, run.phase = k, tasks[k], p.phase
            run.progress = (k + float(p.overall)) / n
            self._emit("commit", run=run)

        try:
            results = commit_sequence(
                self._driver, doc, self._sequence_simulations(job.digest), progress
            )
            last = results[-1]
            if len(results) == len(tasks) and all(r.ok for r in results):
                run.status = "completed"
                run.progress = 1.0
                run.reason = f"{len(tasks)} tasks completed"
            else:
                k = len(results) - 1
                run.status = last.status.value
                run.reason = f"task {tasks[k]} (step {k}): {last.reason}"
        except PnpError as exc:
            run.status, run.reason = "failed", str(exc)
        except Exception as exc:
            log.exception("commit of sequence %s failed", job.id)
            run.status, run.reason = "failed", f"internal error: {type(exc).__name__}: {exc}"
        self.history.commit_finished(run.id, run.status, run.reason)
        self._emit("commit", run=run)
        run.done.set()
