"""Render a scene file into a :class:`~app.types.Capture`, exactly what a real D455 would give.

:func:`render_scene` builds the scene in physics (:mod:`app.sim.world`), lets it settle, places
the library visual meshes at the settled poses on the table box and renders them with the
simulated D455 (:mod:`app.sim.camera`). The capture carries the operator's task (the pick object
as a pixel mask) and, for tests and the benchmark only, ground-truth ``labels`` and ``truth``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
import trimesh

from app.scenes.spec import SceneSpec
from app.sim.camera import D455Config, SceneMesh, look_at, render_depth
from app.sim.world import SettleResult, WorldConfig, build_world
from app.types import Capture, PickSelector, SceneTask

__all__ = ["RenderConfig", "RenderedScene", "render_scene", "render_scene_full"]

#: Base colours (RGB in [0, 1]) of the library presets; other objects cycle through PALETTE.
PRESET_COLORS: dict[str, tuple[float, float, float]] = {
    "cracker_box": (0.80, 0.15, 0.12),
    "sugar_box": (0.92, 0.85, 0.35),
    "mustard_bottle": (0.95, 0.80, 0.10),
    "tomato_soup_can": (0.75, 0.10, 0.10),
    "pitcher": (0.15, 0.35, 0.75),
    "gelatin_box": (0.85, 0.30, 0.45),
    "potted_meat_can": (0.25, 0.40, 0.70),
    "bleach_bottle": (0.92, 0.92, 0.95),
    "mug": (0.85, 0.20, 0.20),
    "duplo_2x2": (0.10, 0.55, 0.20),
    "duplo_2x4": (0.95, 0.60, 0.10),
    "duplo_1x2": (0.20, 0.30, 0.85),
}
PALETTE: tuple[tuple[float, float, float], ...] = (
    (0.20, 0.45, 0.80),
    (0.85, 0.45, 0.15),
    (0.30, 0.65, 0.30),
    (0.70, 0.25, 0.60),
    (0.90, 0.80, 0.25),
    (0.35, 0.75, 0.80),
    (0.60, 0.60, 0.60),
)
TABLE_COLOR: tuple[float, float, float] = (0.62, 0.45, 0.28)  # light wood


@dataclass(frozen=True)
class RenderConfig:
    """Settings of :func:`render_scene`.

    Attributes:
        world: how the scene is built and settled.
        camera: the D455 model; the scene file's width/height and the render seed override it.
        settle_seconds: simulated settling time before the capture.
    """

    world: WorldConfig = field(default_factory=WorldConfig)
    camera: D455Config = field(default_factory=D455Config)
    settle_seconds: float = 1.0


@dataclass(frozen=True)
class RenderedScene:
    """:func:`render_scene_full`'s result: the capture and the settling outcome behind it."""

    capture: Capture
    settle: SettleResult


def _camera_config(spec: SceneSpec, config: RenderConfig, seed: int) -> D455Config:
    cam = config.camera
    changes: dict = {"seed": int(seed)}
    if spec.camera.width is not None:
        changes["width"] = spec.camera.width
    if spec.camera.height is not None:
        changes["height"] = spec.camera.height
    return dataclasses.replace(cam, **changes)


def render_scene_full(
    spec: SceneSpec, *, seed: int = 0, config: RenderConfig | None = None
) -> RenderedScene:
    """Like :func:`render_scene`, also returning the :class:`~app.sim.world.SettleResult`."""
    config = config or RenderConfig()
    world = build_world(spec, config.world)
    settled = world.settle(config.settle_seconds)

    t = spec.table
    th = config.world.table_thickness
    table = trimesh.creation.box((t.size[0], t.size[1], th))
    table.apply_translation((t.center[0], t.center[1], t.height - th / 2))
    meshes = [SceneMesh(table, label=0, color=TABLE_COLOR)]
    objects_truth = []
    for i, obj in enumerate(spec.objects):
        index = i + 1
        T = settled.object(obj.id).T_world_obj
        visual = world.models[obj.id].visual.copy()
        visual.apply_transform(T)
        color = PRESET_COLORS.get(obj.spec.name, PALETTE[i % len(PALETTE)])
        meshes.append(SceneMesh(visual, label=index, color=color))
        s = settled.object(obj.id)
        objects_truth.append(
            {
                "id": obj.id,
                "index": index,
                "shape": obj.spec.shape,
                "name": obj.spec.name or obj.spec.shape,
                "extent": [float(x) for x in world.models[obj.id].extent],
                "T_world_obj": T.tolist(),
                "fell_off": s.fell_off,
                "toppled": s.toppled,
            }
        )

    cam_cfg = _camera_config(spec, config, seed)
    T_world_camera = look_at(spec.camera.position, spec.camera.look_at)
    frame = render_depth(meshes, T_world_camera, cam_cfg, np.random.default_rng(seed))

    pick_index = spec.object_ids.index(spec.pick) + 1
    task = SceneTask(
        pick=PickSelector(mask=frame.labels == pick_index),
        place_region=spec.place_region,
        target=spec.target,
    )
    truth = {
        "scene": spec.name,
        "seed": int(seed),
        "pick": spec.pick,
        "pick_index": pick_index,
        "objects": objects_truth,
        "table": {"center": list(t.center), "size": list(t.size), "height": t.height},
        "settled": {
            "seconds": settled.seconds,
            "ok": settled.ok,
            "fell_off": list(settled.fell_off),
            "toppled": list(settled.toppled),
        },
    }
    capture = Capture(
        depth=frame.depth,
        intrinsics=cam_cfg.intrinsics(),
        T_world_camera=T_world_camera,
        color=frame.color,
        name=spec.name,
        task=task,
        labels=frame.labels,
        truth=truth,
    )
    return RenderedScene(capture=capture, settle=settled)


def render_scene(spec: SceneSpec, *, seed: int = 0, config: RenderConfig | None = None) -> Capture:
    """Build, settle and render ``spec`` into a :class:`~app.types.Capture` (deterministic).

    The capture has depth (uint16 mm), colour, intrinsics (depth_scale 0.001), ``T_world_camera``,
    the task (pick = the pick object's pixel mask, from the labels), ``labels`` (object index
    ``i + 1`` for ``spec.objects[i]``, 0 = table/background) and ``truth`` (ids, indices, shapes,
    settled ``T_world_obj`` as nested lists, settling outcome).
    """
    return render_scene_full(spec, seed=seed, config=config).capture
