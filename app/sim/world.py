"""A scene file built in physics: table, objects dropped onto it, settled.

:func:`build_world` turns a :class:`~app.scenes.spec.SceneSpec` into a :class:`SceneWorld` on a
:class:`~app.sim.physx.PhysxWorld`: a floor, the table as a static box whose top face is at
``table.height``, and every object as a dynamic body made of its library convex collision pieces,
placed at its scene pose with its bottom ``drop_height`` above the table top.
:meth:`SceneWorld.settle` lets the objects come to rest and reports, per object, the settled
``T_world_obj`` and whether it fell off the table or toppled over.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from app.objects.library import ObjectModel, build_object
from app.scenes.spec import SceneSpec
from app.sim.physx import Body, PhysxConfig, PhysxWorld
from app.types import se2_to_matrix

__all__ = ["SceneWorld", "SettleResult", "SettledObject", "WorldConfig", "build_world"]


#: (static, dynamic) friction of the table top and of the objects, in every simulation of a
#: scene (rendering, execution) and in the grasp trials (whose objects draw theirs per view).
TABLE_FRICTION: tuple[float, float] = (0.6, 0.5)
OBJECT_FRICTION: tuple[float, float] = (0.8, 0.7)


@dataclass(frozen=True)
class WorldConfig:
    """How a scene is built and judged after settling.

    Attributes:
        physx: the physics world's settings.
        drop_height: gap (m) between an object's bottom and the table top before settling.
        table_thickness: thickness (m) of the table box below its top face.
        floor_depth: the floor is this far (m) below the table top.
        friction: ``(static, dynamic)`` of the objects.
        table_friction: ``(static, dynamic)`` of the table top.
        settle_seconds: default simulated time of :meth:`SceneWorld.settle`.
        topple_tilt_rad: an object whose z axis ends up tilted more than this from world z has
            toppled (the scene file places objects upright).
        fall_margin: an object whose origin ends up more than this (m) below the table top has
            fallen off the table.
    """

    physx: PhysxConfig = field(default_factory=PhysxConfig)
    drop_height: float = 0.002
    table_thickness: float = 0.05
    floor_depth: float = 0.75
    friction: tuple[float, float] | None = OBJECT_FRICTION
    table_friction: tuple[float, float] = TABLE_FRICTION
    settle_seconds: float = 1.0
    topple_tilt_rad: float = math.radians(20.0)
    fall_margin: float = 0.02


@dataclass(frozen=True)
class SettledObject:
    """One object after settling.

    Attributes:
        id: the scene object id.
        T_world_obj: ``(4, 4)`` settled pose of the object frame (bottom-face centre).
        displacement_m: x/y distance (m) from its scene pose.
        tilt_rad: angle between its z axis and world z.
        fell_off: its origin ended below the table top (by more than ``fall_margin``).
        toppled: it is tilted more than ``topple_tilt_rad``.
    """

    id: str
    T_world_obj: np.ndarray = field(repr=False)
    displacement_m: float
    tilt_rad: float
    fell_off: bool
    toppled: bool

    @property
    def ok(self) -> bool:
        return not (self.fell_off or self.toppled)


@dataclass(frozen=True)
class SettleResult:
    """The outcome of :meth:`SceneWorld.settle`.

    Attributes:
        objects: per object, in scene order.
        seconds: simulated time settled.
        fell_off: ids of objects that fell off the table.
        toppled: ids of objects that toppled (and did not fall off).
    """

    objects: tuple[SettledObject, ...]
    seconds: float
    fell_off: tuple[str, ...]
    toppled: tuple[str, ...]

    @property
    def ok(self) -> bool:
        """Every object rests upright on the table."""
        return not self.fell_off and not self.toppled

    @property
    def T_world_obj(self) -> dict[str, np.ndarray]:
        """Settled ``(4, 4)`` pose per object id."""
        return {o.id: o.T_world_obj for o in self.objects}

    def object(self, object_id: str) -> SettledObject:
        for o in self.objects:
            if o.id == object_id:
                return o
        raise KeyError(object_id)


class SceneWorld:
    """A scene in physics. Build it with :func:`build_world`.

    Attributes:
        spec: the scene.
        config: the build settings.
        physx: the underlying physics world (the table body is ``"table"``; objects are named
            by their ids).
        bodies: object id -> body.
        models: object id -> the library model (visual and collision meshes, object frame).
    """

    def __init__(
        self,
        spec: SceneSpec,
        config: WorldConfig,
        physx: PhysxWorld,
        bodies: dict[str, Body],
        models: dict[str, ObjectModel],
        table: Body,
    ) -> None:
        self.spec = spec
        self.config = config
        self.physx = physx
        self.bodies = bodies
        self.models = models
        self.table = table

    def pose(self, object_id: str) -> np.ndarray:
        """Current ``(4, 4)`` ``T_world_obj`` of ``object_id``."""
        return self.physx.body_pose(self.bodies[object_id])

    def poses(self) -> dict[str, np.ndarray]:
        """Current ``T_world_obj`` of every object, by id."""
        return {oid: self.pose(oid) for oid in self.bodies}

    def judge(self) -> tuple[SettledObject, ...]:
        """Classify every object's current pose (on the table, upright) without stepping."""
        c, table_z = self.config, self.spec.table.height
        out = []
        for obj in self.spec.objects:
            T = self.pose(obj.id)
            tilt = float(np.arccos(np.clip(T[2, 2], -1.0, 1.0)))
            fell = bool(T[2, 3] < table_z - c.fall_margin)
            out.append(
                SettledObject(
                    id=obj.id,
                    T_world_obj=T,
                    displacement_m=float(np.hypot(T[0, 3] - obj.pose.x, T[1, 3] - obj.pose.y)),
                    tilt_rad=tilt,
                    fell_off=fell,
                    toppled=bool(not fell and tilt > c.topple_tilt_rad),
                )
            )
        return tuple(out)

    def settle(self, seconds: float | None = None) -> SettleResult:
        """Step the world for ``seconds`` (default ``config.settle_seconds``) and judge it."""
        seconds = self.config.settle_seconds if seconds is None else float(seconds)
        n = max(0, round(seconds / self.physx.config.timestep))
        self.physx.step(n)
        objects = self.judge()
        return SettleResult(
            objects=objects,
            seconds=n * self.physx.config.timestep,
            fell_off=tuple(o.id for o in objects if o.fell_off),
            toppled=tuple(o.id for o in objects if o.toppled),
        )


def build_world(spec: SceneSpec, config: WorldConfig | None = None) -> SceneWorld:
    """Build ``spec`` in a new physics world (objects placed, not yet settled)."""
    config = config or WorldConfig()
    physx = PhysxWorld(config.physx)
    t = spec.table
    physx.add_ground(t.height - config.floor_depth)
    T_world_table = np.eye(4)
    T_world_table[:3, 3] = [t.center[0], t.center[1], t.height - config.table_thickness / 2]
    table = physx.add_static_box(
        "table",
        (t.size[0] / 2, t.size[1] / 2, config.table_thickness / 2),
        T_world_table,
        friction=config.table_friction,
    )
    base_dir: Path | None = None if spec.source is None else spec.source.parent
    bodies: dict[str, Body] = {}
    models: dict[str, ObjectModel] = {}
    for obj in spec.objects:
        model = build_object(obj.spec, base_dir=base_dir)
        T = se2_to_matrix(obj.pose.x, obj.pose.y, obj.pose.yaw, t.height + config.drop_height)
        bodies[obj.id] = physx.add_rigid(
            obj.id, model.collision, T, density=model.density, friction=config.friction
        )
        models[obj.id] = model
    return SceneWorld(spec, config, physx, bodies, models, table)
