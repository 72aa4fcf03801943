"""The glue from a scene name to a plan, shared by the CLI and the server.

::

    inputs = load_planning_inputs("clutter-5-a")          # capture -> perception -> scene SDF
    planner = JointPlanner(load_grasp_model(), PlannerConfig())
    result = plan_scene(inputs, PlanRequest(inputs.task.target, 1.0, "joint"), planner)

Simulated scenes are rendered (deterministic for ``seed``); recorded captures are read from their
folder. The planner only ever sees the capture's sensor data; ``spec`` and the capture's
``truth`` are kept for the executor and the benchmark.
"""

from __future__ import annotations

import hashlib
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.errors import InputError, PnpError
from app.types import Capture, SceneTask

__all__ = [
    "PlanningInputs",
    "RearrangeRun",
    "capture_digest",
    "default_grasp_model_path",
    "load_capture",
    "load_grasp_model",
    "load_planning_inputs",
    "load_scene_task",
    "nearest_object",
    "object_ids",
    "pick_id",
    "plan_scene",
    "rearrange_scene",
    "run_rearrangement",
    "with_pick",
]


@dataclass
class PlanningInputs:
    """Everything a plan of one scene starts from.

    Attributes:
        entry: the catalogue entry (:class:`app.scenes.catalog.SceneEntry`).
        capture: the capture (rendered or recorded).
        perception: what perception made of it (:class:`app.perception.PerceptionResult`).
        planning_scene: the planner's scene (``Z_O``, ``Z_E``, table, region, SDF).
        task: the operator's task (pick selector, place region, target).
        spec: the scene file (:class:`app.scenes.spec.SceneSpec`) of a simulated scene, None for
            a recorded capture.
    """

    entry: object
    capture: Capture
    perception: object
    planning_scene: object
    task: SceneTask
    spec: object | None


def load_capture(entry, seed: int = 0) -> Capture:
    """The capture of catalogue ``entry`` (:class:`app.scenes.catalog.SceneEntry`): a simulated
    scene file rendered by the simulated camera (deterministic for ``seed``), or a recorded
    capture read from its folder.

    The scene catalogue only names and resolves scenes; turning a scene file into sensor data
    needs the simulator, so it happens here, in the pipeline, which sits above both.

    Raises:
        InputError / CaptureError: from the scene file or the capture folder.
    """
    from app.scenes.capture_io import read_capture

    if entry.kind == "simulated":
        from app.scenes.spec import load_scene
        from app.sim.render import render_scene

        return render_scene(load_scene(entry.path), seed=seed)
    if entry.kind == "recorded":
        return read_capture(entry.path)
    raise InputError("scene", f"unknown scene kind {entry.kind!r}")


def load_scene_task(scene_name_or_path: str, *, allow_paths: bool = True):
    """``(entry, spec or None, task or None)`` without rendering: cheap, for validating a request
    before the expensive steps. The task of a recorded capture is read with its capture."""
    from app.scenes.catalog import resolve_scene
    from app.scenes.spec import load_scene

    entry = resolve_scene(scene_name_or_path, allow_paths=allow_paths)
    if entry.kind == "simulated":
        spec = load_scene(entry.path)
        return entry, spec, spec.task()
    return entry, None, None


def load_planning_inputs(
    scene_name_or_path: str,
    seed: int = 0,
    *,
    allow_paths: bool = True,
    sdf_config=None,
) -> PlanningInputs:
    """Load (render or read) a scene, perceive it and build its planning scene.

    Raises:
        InputError: unknown scene, a scene without a task.
        CaptureError / PerceptionError: an unreadable capture, nothing found at the pick.
    """
    entry, spec, _ = load_scene_task(scene_name_or_path, allow_paths=allow_paths)
    capture = load_capture(entry, seed=seed)
    task = capture.task
    if task is None:
        raise InputError(
            "scene",
            f"{entry.name} has no task (pick object, place region, target): add them to its "
            "scene.json",
        )
    return _inputs_of(entry, capture, spec, sdf_config)


def _inputs_of(entry, capture: Capture, spec, sdf_config=None) -> PlanningInputs:
    """Perceive ``capture`` (with its task) and build its planning scene."""
    from app.perception import perceive
    from app.planning.planner import PlanningScene

    task = capture.task
    assert task is not None
    perception = perceive(capture)
    scene = PlanningScene.build(
        perception.Z_O,
        perception.Z_E,
        float(perception.table.height),
        task.place_region,
        camera_origin=np.asarray(capture.T_world_camera)[:3, 3],
        sdf_config=sdf_config,
    )
    return PlanningInputs(entry, capture, perception, scene, task, spec)


def with_pick(inputs: PlanningInputs, index: int, sdf_config=None) -> PlanningInputs:
    """The same scene with another observed object to pick: object ``index`` of
    ``inputs.perception.objects`` becomes ``Z_O`` and the rest ``Z_E``.

    Perception runs again on the same capture with the object's pixels as the pick mask (the
    clusters are the same, so the indices are too) and the planning scene is rebuilt. For a
    simulated capture the truth's pick becomes the scene object under most of the cluster's
    pixels, so that the simulation moves that object.

    Raises:
        InputError: ``pick.index`` out of range.
        PerceptionError: the cluster lies on no scene object (simulated captures).
    """
    from dataclasses import replace

    from app.errors import PerceptionError
    from app.types import PickSelector

    objects = inputs.perception.objects
    if not 0 <= index < len(objects):
        raise InputError(
            "pick.index", f"must be 0..{len(objects) - 1} (the objects seen), got {index}"
        )
    capture = inputs.capture
    shape = np.asarray(capture.depth).shape
    mask = np.zeros(shape[0] * shape[1], dtype=bool)
    mask[objects[index].pixels] = True
    task = replace(inputs.task, pick=PickSelector(mask=mask.reshape(shape)))
    truth = capture.truth
    if truth is not None and capture.labels is not None:
        under = np.asarray(capture.labels).ravel()[objects[index].pixels]
        under = under[under > 0]
        if len(under) == 0:
            raise PerceptionError(f"object #{index} lies on no object of the simulated scene")
        label = int(np.bincount(under).argmax())
        ids = {int(o["index"]): str(o["id"]) for o in truth.get("objects", [])}
        if label not in ids:
            raise PerceptionError(f"object #{index} lies on no object of the simulated scene")
        truth = {**truth, "pick": ids[label], "pick_index": label}
    picked = replace(capture, task=task, truth=truth)
    return _inputs_of(inputs.entry, picked, inputs.spec, sdf_config)


def nearest_object(inputs: PlanningInputs, point) -> tuple[int, float]:
    """``(index, distance m)`` of the observed object nearest to world ``point`` ``(3,)`` (the
    distance to its closest observed point)."""
    p = np.asarray(point, dtype=np.float64).reshape(3)
    d = [float(np.linalg.norm(o.points - p, axis=1).min()) for o in inputs.perception.objects]
    if not d:
        raise InputError("pick.point", "no object was seen above the table")
    i = int(np.argmin(d))
    return i, d[i]


def default_grasp_model_path() -> Path:
    """Where the shipped grasp-model weights live: ``app/planning/weights/grasp_model.pt``."""
    return Path(__file__).resolve().parent / "planning" / "weights" / "grasp_model.pt"


def load_grasp_model(path: str | Path | None = None):
    """The grasp model at ``path`` (default :func:`default_grasp_model_path`).

    Raises:
        PnpError: no file there (the message names the path and the command that makes it), or
            a file that is not a grasp model.
    """
    from app.planning.grasp_model import GraspModel

    p = Path(path) if path is not None else default_grasp_model_path()
    if not p.is_file():
        raise PnpError(
            f"no grasp model weights at {p}: train them with "
            f"`pnp grasp train --data DATASET_DIR --out {p}` (make a dataset with "
            "`pnp grasp gen`), or pass --weights PATH"
        )
    return GraspModel.load(p)


def plan_scene(inputs: PlanningInputs, request, planner):
    """Plan ``request`` (:class:`~app.planning.planner.PlanRequest`) in the scene of ``inputs``
    with ``planner`` (:class:`~app.planning.planner.JointPlanner`) -> ``PlanResult``."""
    return planner.plan(inputs.planning_scene, request)


def capture_digest(capture: Capture) -> str:
    """sha256 hex digest over the depth image bytes (with its shape and dtype) and
    ``T_world_camera``: identifies the sensor data a plan was made from."""
    h = hashlib.sha256()
    depth = np.ascontiguousarray(capture.depth)
    h.update(f"{depth.dtype.str}{depth.shape}".encode())
    h.update(depth.tobytes())
    h.update(np.ascontiguousarray(capture.T_world_camera, dtype=np.float64).tobytes())
    return h.hexdigest()


def pick_id(inputs: PlanningInputs) -> str | None:
    """The id of the object to move, when known (capture truth, else the scene file)."""
    truth = inputs.capture.truth or {}
    if truth.get("pick"):
        return str(truth["pick"])
    if inputs.spec is not None:
        return str(inputs.spec.pick)
    return None


def rearrange_scene(inputs: PlanningInputs, config=None, sdf_config=None):
    """The :class:`app.planning.rearrange.RearrangeScene` of ``inputs``: every perceived object's
    cloud (voxel-downsampled as perception downsamples ``Z_O``), the points of the small clusters
    that are no object (``rest``: the observed points farther than one voxel diagonal from every
    object point), the table, the place region and the camera position."""
    from scipy.spatial import cKDTree

    from app.perception.cloud import voxel_downsample
    from app.planning.rearrange import RearrangeScene

    per = inputs.perception
    vs = 0.005
    objects = [voxel_downsample(o.points, vs)[0] for o in per.objects]
    everything = np.concatenate([np.asarray(per.Z_O).reshape(-1, 3), per.Z_E])
    raw = np.concatenate([o.points for o in per.objects])
    d, _ = cKDTree(raw).query(everything) if len(everything) else (np.zeros(0), None)
    rest = everything[np.asarray(d) > vs * math.sqrt(3.0)]
    return RearrangeScene(
        objects,
        rest,
        float(per.table.height),
        inputs.task.place_region,
        camera_origin=np.asarray(inputs.capture.T_world_camera)[:3, 3],
        sdf_config=sdf_config,
        config=config,
    )


def object_ids(inputs: PlanningInputs) -> list[str | None]:
    """Per perceived object (``inputs.perception.objects``), the id of the simulated scene's
    object under most of its pixels (capture truth and labels), None where unknown (a recorded
    capture, or a cluster on no object)."""
    truth = inputs.capture.truth
    labels = inputs.capture.labels
    out: list[str | None] = []
    if truth is None or labels is None:
        return [None] * len(inputs.perception.objects)
    ids = {int(o["index"]): str(o["id"]) for o in truth.get("objects", [])}
    flat = np.asarray(labels).ravel()
    for o in inputs.perception.objects:
        under = flat[o.pixels]
        under = under[under > 0]
        label = int(np.bincount(under).argmax()) if len(under) else -1
        out.append(ids.get(label))
    return out


@dataclass
class RearrangeRun:
    """A planned (and maybe simulated) sequence.

    Attributes:
        plan: the :class:`~app.planning.rearrange.SequencePlan`.
        document: the sequence plan file's document (with its ``content_hash``).
        outcome: the :class:`~app.sim.executor.SequenceOutcome` of the planned prefix (every
            step up to the first without a plan or motion), None when not simulated (a recorded
            scene, no step planned, or not asked for).
        pick_ids: per perceived object, the scene object id (None where unknown).
        time_s: wall seconds of planning and simulation.
    """

    plan: object
    document: dict
    outcome: object | None
    pick_ids: list
    time_s: float

    def summary(self) -> dict:
        s = self.plan.summary()
        by_task = {}
        if self.outcome is not None:
            steps = self.plan.steps
            for st, o in zip(steps, self.outcome.tasks, strict=False):
                by_task[st.task] = o
        for row in s["tasks"]:
            o = by_task.get(row["task"])
            row["pick_id"] = self.pick_ids[row["pick"]]
            row["success"] = None if self.outcome is None else bool(o is not None and o.success)
            row["grasp_success"] = None if o is None else bool(o.grasp_success)
            row["place_success"] = None if o is None else bool(o.place_success)
            row["sim_reason"] = None if o is None else o.reason
        s["success"] = (
            None
            if self.outcome is None and self.plan.feasible
            else bool(self.plan.feasible and self.outcome is not None and self.outcome.success)
        )
        s["sim_reason"] = None if self.outcome is None else self.outcome.reason
        s["untouched_undisturbed"] = (
            None if self.outcome is None else bool(self.outcome.untouched_undisturbed)
        )
        s["planning_time_s"] = s["time_s"]
        s["time_s"] = float(self.time_s)
        s["content_hash"] = self.document["content_hash"]
        return s


def run_rearrangement(
    inputs, sequence, planner, *, seed: int = 0, simulate: bool = True, progress=None
) -> RearrangeRun:
    """Plan ``sequence`` (:class:`~app.planning.rearrange.TaskSequence`) on the scene of
    ``inputs`` (:class:`app.pipeline.PlanningInputs`) and, for a simulated scene, execute the
    planned prefix (all of it for a feasible plan) in one SAPIEN world
    (:func:`app.sim.executor.execute_sequence`); the sequence succeeds only when every task was
    planned and executed successfully.

    Raises:
        InputError: a task invalid on this scene (``tasks[i].pick.index`` ...).
        OrderError: ``order: auto`` and the targets form a cycle.
    """
    from app.pipeline import capture_digest, object_ids, rearrange_scene
    from app.planning.rearrange import SequencePlan, TaskIterate, plan_sequence, resolve_tasks
    from app.sequence_file import sequence_document

    t0 = time.perf_counter()
    scene = rearrange_scene(inputs)
    tasks = resolve_tasks(sequence, scene)
    plan = None
    for ev in plan_sequence(planner, scene, tasks, sequence.order):
        if isinstance(ev, SequencePlan):
            plan = ev
        elif progress is not None and isinstance(ev, TaskIterate):
            progress(ev)
    assert plan is not None
    ids = object_ids(inputs)
    doc = sequence_document(
        scene=inputs.entry.name,
        scene_kind=inputs.entry.kind,
        capture_digest=capture_digest(inputs.capture),
        seed=seed,
        sequence=sequence,
        plan=plan,
        pick_ids=ids,
    )
    outcome = None
    runnable = []
    for s in plan.steps:  # the planned prefix: every step up to the first without a motion
        if not s.ok or s.motion is None:
            break
        runnable.append(s)
    if simulate and runnable and inputs.spec is not None:
        from app.sim.executor import SequenceStep, execute_sequence

        steps = []
        for s in runnable:
            pid = ids[s.request.pick]
            if pid is None:
                raise InputError(
                    f"tasks[{s.task}].pick", "the picked cluster lies on no simulated object"
                )
            steps.append(SequenceStep(s.motion.motion, pid, s.T_move))
        outcome = execute_sequence(inputs.spec, steps, truth=inputs.capture.truth, seed=seed)
    return RearrangeRun(plan, doc, outcome, ids, time.perf_counter() - t0)
