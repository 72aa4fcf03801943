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
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.errors import InputError, PnpError
from app.types import Capture, SceneTask

__all__ = [
    "PlanningInputs",
    "capture_digest",
    "default_grasp_model_path",
    "load_capture",
    "load_grasp_model",
    "load_planning_inputs",
    "load_scene_task",
    "pick_id",
    "plan_scene",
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
    from app.perception import perceive
    from app.planning.planner import PlanningScene

    entry, spec, _ = load_scene_task(scene_name_or_path, allow_paths=allow_paths)
    capture = load_capture(entry, seed=seed)
    task = capture.task
    if task is None:
        raise InputError(
            "scene",
            f"{entry.name} has no task (pick object, place region, target): add them to its "
            "scene.json",
        )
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
