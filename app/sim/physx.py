"""The SAPIEN (PhysX, CPU) adapter: the only module of the project that imports ``sapien``.

Everything else in the project talks to physics through :class:`PhysxWorld`, :class:`Body` and
:class:`Robot`. All poses in and out are ``(4, 4)`` float64 transforms in the world frame
(world = robot base frame, z up, metres); SAPIEN's ``Pose`` (float32, quaternion wxyz) never
leaves this module.

Facts this module relies on (measured, see ``shared/notes/sapien.md``):

* CPU PhysX only, no renderer and no visual shapes (there is no Vulkan device here); URDFs given
  to :meth:`PhysxWorld.load_robot` must have no ``<visual>`` elements and absolute mesh paths
  (``app.robot.urdf.write_urdf(..., visuals=False)``).
* TGS solver, dt 1/240, 20 position iterations, 1 velocity iteration hold objects stably.
* Reported body velocities are unreliable under TGS: detect motion from pose differences.
"""

from __future__ import annotations

import warnings
from collections.abc import Collection, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

with warnings.catch_warnings():
    # SAPIEN warns at import that it falls back to its bundled Vulkan loader; we use CPU physics
    # only (no renderer), so the warning says nothing a user can act on.
    warnings.filterwarnings("ignore", message="Failed to find system libvulkan")
    import sapien

from app.errors import InputError
from app.types import quat_wxyz_from_matrix

__all__ = [
    "Body",
    "Contact",
    "JointInfo",
    "LinkInfo",
    "PhysxConfig",
    "PhysxWorld",
    "Robot",
    "ShapeInfo",
]


@dataclass(frozen=True)
class PhysxConfig:
    """Settings of one physics world.

    Attributes:
        timestep: seconds per :meth:`PhysxWorld.step`.
        position_iterations: solver position iterations of every body and articulation.
        velocity_iterations: solver velocity iterations of every body and articulation.
        gravity: world gravity (m/s^2).
        static_friction, dynamic_friction, restitution: the default material, used by every
            shape unless a ``friction=(static, dynamic)`` pair is given where it is built.
    """

    timestep: float = 1 / 240
    position_iterations: int = 20
    velocity_iterations: int = 1
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)
    static_friction: float = 0.8
    dynamic_friction: float = 0.6
    restitution: float = 0.0


@dataclass(frozen=True)
class Contact:
    """One touching (or nearly touching) pair of bodies after the last step.

    Attributes:
        name_a, name_b: body names (:attr:`Body.name`) or robot link names.
        impulse: norm of the summed contact impulse over the pair's points (N s) in the last step.
        separation: smallest signed distance among the points (m); negative = penetration.
        n_points: number of contact points.
    """

    name_a: str
    name_b: str
    impulse: float
    separation: float
    n_points: int


# --------------------------------------------------------------------------------------------
# Pose conversion (float64 matrices <-> sapien.Pose)
# --------------------------------------------------------------------------------------------


def _check_transform(T: np.ndarray, field: str) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InputError(field, f"expected a finite (4, 4) transform, got shape {T.shape}")
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-4 or np.linalg.det(R) < 0.0:
        raise InputError(field, "the rotation part is not a proper rotation matrix")
    return T


def _to_pose(T: np.ndarray) -> sapien.Pose:
    T = np.asarray(T, dtype=np.float64)
    q_wxyz = quat_wxyz_from_matrix(T[:3, :3])
    return sapien.Pose(p=T[:3, 3].astype(np.float32), q=q_wxyz.astype(np.float32))


def _from_pose(pose: sapien.Pose) -> np.ndarray:
    """``sapien.Pose`` to a float64 ``(4, 4)``; the quaternion is renormalised in float64."""
    q = np.asarray(pose.q, dtype=np.float64)
    q = q / np.linalg.norm(q)
    w, x, y, z = q
    T = np.eye(4)
    T[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    T[:3, 3] = np.asarray(pose.p, dtype=np.float64)
    return T


# --------------------------------------------------------------------------------------------
# Bodies
# --------------------------------------------------------------------------------------------


class Body:
    """Opaque handle of one rigid body of a :class:`PhysxWorld` (static, dynamic or kinematic).

    Attributes:
        name: the name given when it was added (unique in its world).
        kind: ``"static"``, ``"dynamic"`` or ``"kinematic"``.
    """

    __slots__ = ("_component", "_entity", "kind", "name")

    def __init__(self, name: str, kind: str, entity: sapien.Entity, component) -> None:
        self.name = name
        self.kind = kind
        self._entity = entity
        self._component = component

    @property
    def mass(self) -> float:
        """Mass in kg (0 for static bodies)."""
        if self.kind == "static":
            return 0.0
        return float(self._component.mass)

    def __repr__(self) -> str:
        return f"Body({self.name!r}, {self.kind})"


class PhysxWorld:
    """A SAPIEN scene on the CPU PhysX system, with no renderer.

    Example::

        world = PhysxWorld()
        world.add_ground()
        box = world.add_rigid("box", [trimesh.creation.box((0.1, 0.1, 0.1))], T_world_box)
        world.step(240)
        T = world.body_pose(box)
    """

    def __init__(self, config: PhysxConfig | None = None) -> None:
        self.config = config or PhysxConfig()
        c = self.config
        if not c.timestep > 0.0:
            raise InputError("physx.timestep", f"must be positive, got {c.timestep}")
        if c.position_iterations < 1 or c.velocity_iterations < 0:
            raise InputError("physx.position_iterations", "must be >= 1 (velocity >= 0)")
        # Scene config is global in SAPIEN and read when the system is created.
        sapien.physx.set_scene_config(
            gravity=np.asarray(c.gravity, dtype=np.float32), enable_tgs=True
        )
        sapien.physx.set_body_config(
            solver_position_iterations=c.position_iterations,
            solver_velocity_iterations=c.velocity_iterations,
        )
        self._scene = sapien.Scene([sapien.physx.PhysxCpuSystem()])
        self._scene.set_timestep(c.timestep)
        self._material = sapien.physx.PhysxMaterial(
            c.static_friction, c.dynamic_friction, c.restitution
        )
        self._bodies: dict[str, Body] = {}
        self._robots: list[Robot] = []
        self._steps = 0

    # ---------------------------------------------------------------- building

    def _material_for(self, friction: tuple[float, float] | None, field: str):
        if friction is None:
            return self._material
        if len(friction) != 2 or min(friction) < 0.0:
            raise InputError(field, f"expected (static, dynamic) >= 0, got {friction}")
        return sapien.physx.PhysxMaterial(
            float(friction[0]), float(friction[1]), self.config.restitution
        )

    def _claim_name(self, name: str) -> None:
        if not name:
            raise InputError("name", "a body needs a non-empty name")
        if name in self._bodies:
            raise InputError("name", f"a body named {name!r} already exists in this world")

    def _add(self, name: str, kind: str, component, T_world: np.ndarray) -> Body:
        if kind != "static":
            component.set_solver_position_iterations(self.config.position_iterations)
            component.set_solver_velocity_iterations(self.config.velocity_iterations)
        component.name = name
        entity = sapien.Entity()
        entity.name = name
        entity.add_component(component)
        entity.set_pose(_to_pose(T_world))
        self._scene.add_entity(entity)
        body = Body(name, kind, entity, component)
        self._bodies[name] = body
        return body

    def add_ground(self, height: float = 0.0) -> None:
        """An infinite static plane at ``z = height`` (collision only), named ``"ground"``."""
        self._claim_name("ground")
        comp = sapien.physx.PhysxRigidStaticComponent()
        plane = sapien.physx.PhysxCollisionShapePlane(material=self._material)
        # a PhysX plane is x = 0 with +x its normal: rotate +x to +z
        plane.local_pose = sapien.Pose(q=[0.7071068, 0.0, -0.7071068, 0.0])
        comp.attach(plane)
        T = np.eye(4)
        T[2, 3] = float(height)
        self._add("ground", "static", comp, T)

    def add_static_box(
        self,
        name: str,
        half_size: Sequence[float],
        T_world_box: np.ndarray,
        friction: tuple[float, float] | None = None,
    ) -> Body:
        """A static box (a table, a wall) centred at ``T_world_box``; ``half_size`` (3,) in m."""
        self._claim_name(name)
        hs = np.asarray(half_size, dtype=np.float64)
        if hs.shape != (3,) or not np.all(hs > 0.0):
            raise InputError(f"{name}.half_size", f"expected 3 positive values, got {half_size}")
        T = _check_transform(T_world_box, f"{name}.T_world_box")
        comp = sapien.physx.PhysxRigidStaticComponent()
        comp.attach(
            sapien.physx.PhysxCollisionShapeBox(
                half_size=hs.astype(np.float32),
                material=self._material_for(friction, f"{name}.friction"),
            )
        )
        return self._add(name, "static", comp, T)

    def add_rigid(
        self,
        name: str,
        convex_pieces: Sequence[trimesh.Trimesh],
        T_world_obj: np.ndarray,
        *,
        density: float = 500.0,
        friction: tuple[float, float] | None = None,
        kinematic: bool = False,
    ) -> Body:
        """A dynamic (or kinematic) body made of convex pieces.

        Args:
            name: unique body name.
            convex_pieces: meshes in the object frame; each is used through its convex hull.
            T_world_obj: ``(4, 4)`` initial pose of the object frame.
            density: kg/m^3; mass and inertia follow from the pieces.
            friction: ``(static, dynamic)``, default from the config.
            kinematic: a kinematic body is moved only by :meth:`set_body_pose` /
                :meth:`move_kinematic` and pushes dynamic bodies without being pushed.
        """
        self._claim_name(name)
        if len(convex_pieces) == 0:
            raise InputError(f"{name}.convex_pieces", "an object needs at least one convex piece")
        if not density > 0.0:
            raise InputError(f"{name}.density", f"must be positive, got {density}")
        T = _check_transform(T_world_obj, f"{name}.T_world_obj")
        material = self._material_for(friction, f"{name}.friction")
        comp = sapien.physx.PhysxRigidDynamicComponent()
        for i, piece in enumerate(convex_pieces):
            verts = np.asarray(piece.vertices, dtype=np.float32)
            if verts.ndim != 2 or verts.shape[0] < 4 or verts.shape[1] != 3:
                raise InputError(
                    f"{name}.convex_pieces[{i}]", "a convex piece needs at least 4 vertices"
                )
            extent = verts.max(axis=0) - verts.min(axis=0)
            if np.min(extent) < 1e-5:
                raise InputError(f"{name}.convex_pieces[{i}]", "the piece is flat (no volume)")
            shape = sapien.physx.PhysxCollisionShapeConvexMesh(
                vertices=verts, scale=np.ones(3, np.float32), material=material
            )
            shape.set_density(float(density))
            comp.attach(shape)
        if kinematic:
            comp.kinematic = True
        return self._add(name, "kinematic" if kinematic else "dynamic", comp, T)

    def body(self, name: str) -> Body:
        """The body called ``name``."""
        try:
            return self._bodies[name]
        except KeyError:
            raise InputError("name", f"no body named {name!r} in this world") from None

    @property
    def bodies(self) -> list[Body]:
        return list(self._bodies.values())

    # ---------------------------------------------------------------- state

    def body_pose(self, body: Body) -> np.ndarray:
        """``(4, 4)`` T_world_obj of a body."""
        return _from_pose(body._entity.get_pose())

    def set_body_pose(self, body: Body, T_world_obj: np.ndarray) -> None:
        """Teleport a body (velocities of a dynamic body are zeroed)."""
        if body.kind == "static":
            raise InputError(body.name, "a static body cannot be moved")
        T = _check_transform(T_world_obj, f"{body.name}.T_world_obj")
        pose = _to_pose(T)
        body._entity.set_pose(pose)
        if body.kind == "kinematic":
            body._component.set_kinematic_target(pose)
        else:
            body._component.set_linear_velocity(np.zeros(3, np.float32))
            body._component.set_angular_velocity(np.zeros(3, np.float32))
            body._component.wake_up()

    def move_kinematic(self, body: Body, T_world_obj: np.ndarray) -> None:
        """Set where a kinematic body will be after the next step (it sweeps, pushing others)."""
        if body.kind != "kinematic":
            raise InputError(body.name, "only a kinematic body has a kinematic target")
        T = _check_transform(T_world_obj, f"{body.name}.T_world_obj")
        body._component.set_kinematic_target(_to_pose(T))

    def step(self, n: int = 1) -> None:
        """Advance the simulation by ``n`` timesteps."""
        for _ in range(int(n)):
            self._scene.step()
        self._steps += int(n)

    @property
    def time(self) -> float:
        """Simulated seconds since the world was built."""
        return self._steps * self.config.timestep

    # ---------------------------------------------------------------- contacts

    def contacts(self, involving: Collection[str] | None = None) -> list[Contact]:
        """Every pair of shapes in contact (or within the contact offset) after the last step,
        merged per body pair; with ``involving``, only the pairs with a body of those names (the
        others are skipped before their contact points are read)."""
        merged: dict[tuple[str, str], list] = {}
        for c in self._scene.get_contacts():
            body_a, body_b = c.bodies
            a, b = _component_name(body_a), _component_name(body_b)
            if involving is not None and a not in involving and b not in involving:
                continue
            points = c.points
            if not points:
                continue
            key = (a, b) if a <= b else (b, a)
            acc = merged.get(key)
            if acc is None:
                acc = merged[key] = [np.zeros(3), np.inf, 0]
            impulses = np.asarray([p.impulse for p in points], dtype=np.float64)
            acc[0] = acc[0] + impulses.sum(axis=0)
            acc[1] = min(acc[1], min(float(p.separation) for p in points))
            acc[2] += len(points)
        return [
            Contact(a, b, float(np.linalg.norm(v[0])), float(v[1]), int(v[2]))
            for (a, b), v in sorted(merged.items())
        ]

    def contact_pairs(
        self, involving: Collection[str] | None = None
    ) -> list[tuple[str, str, float]]:
        """``(name_a, name_b, impulse)`` per touching body pair after the last step (with
        ``involving``: pairs with a body of those names), names sorted within a pair;
        ``impulse`` is the norm of the summed contact impulse (N s). A pair whose impulse is 0
        is near but not pressing (within the contact offset)."""
        return [(c.name_a, c.name_b, c.impulse) for c in self.contacts(involving)]

    # ---------------------------------------------------------------- robots

    def load_robot(
        self,
        urdf_path: Path,
        T_world_base: np.ndarray | None = None,
        *,
        fix_root: bool = True,
    ) -> Robot:
        """Load an articulation from a URDF without visuals (absolute mesh paths).

        Args:
            urdf_path: e.g. ``app.robot.urdf.default_urdf_path(visuals=False)``.
            T_world_base: ``(4, 4)`` pose of the root link, identity by default.
            fix_root: fix the root link to the world.
        """
        urdf_path = Path(urdf_path)
        if not urdf_path.is_file():
            raise InputError("urdf_path", f"no URDF file at {urdf_path}")
        if "<visual" in urdf_path.read_text():
            raise InputError(
                "urdf_path",
                f"{urdf_path} has <visual> elements, which SAPIEN cannot load without a renderer; "
                "write it with visuals=False",
            )
        T = np.eye(4) if T_world_base is None else _check_transform(T_world_base, "T_world_base")
        loader = self._scene.create_urdf_loader()
        loader.fix_root_link = bool(fix_root)
        loader.set_material(
            self.config.static_friction, self.config.dynamic_friction, self.config.restitution
        )
        articulation = loader.load(str(urdf_path))
        if articulation is None:
            raise InputError("urdf_path", f"SAPIEN could not load an articulation from {urdf_path}")
        articulation.set_root_pose(_to_pose(T))
        articulation.set_solver_position_iterations(self.config.position_iterations)
        articulation.set_solver_velocity_iterations(self.config.velocity_iterations)
        robot = Robot(self, articulation)
        self._robots.append(robot)
        return robot


def _component_name(component) -> str:
    name = component.name
    if name:
        return name
    entity = component.entity
    return entity.name if entity is not None else "?"


# --------------------------------------------------------------------------------------------
# Robot
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ShapeInfo:
    """One collision shape of a link as PhysX built it.

    Attributes:
        kind: ``"box"``, ``"cylinder"``, ``"sphere"``, ``"capsule"`` or ``"convex"``.
        dims: box: half sizes (3,); cylinder, capsule: (radius, half length); sphere: (radius,);
            convex: the mesh's vertex count.
        T_link_shape: ``(4, 4)`` pose of the shape in the link frame.
        friction: (static, dynamic) of its material.
    """

    kind: str
    dims: tuple[float, ...]
    T_link_shape: np.ndarray
    friction: tuple[float, float]


@dataclass(frozen=True)
class LinkInfo:
    """A link's mass, centre of mass (in the link frame) and collision shapes."""

    mass: float
    com: tuple[float, float, float]
    shapes: tuple[ShapeInfo, ...]


@dataclass(frozen=True)
class JointInfo:
    """An active joint: limits, its frame in the parent and child links, and its drive.

    Attributes:
        lower, upper: position limits.
        T_parent_joint, T_child_joint: ``(4, 4)`` joint frame in the parent / child link.
        stiffness, damping, force_limit: the PD drive's settings.
    """

    lower: float
    upper: float
    T_parent_joint: np.ndarray
    T_child_joint: np.ndarray
    stiffness: float
    damping: float
    force_limit: float


def _shape_info(shape) -> ShapeInfo:
    kind = type(shape).__name__.removeprefix("PhysxCollisionShape").lower()
    if kind == "box":
        dims = tuple(float(x) for x in shape.half_size)
    elif kind in ("cylinder", "capsule"):
        dims = (float(shape.radius), float(shape.half_length))
    elif kind == "sphere":
        dims = (float(shape.radius),)
    else:
        kind = "convex"
        dims = (float(len(shape.get_vertices())),)
    mat = shape.physical_material
    return ShapeInfo(
        kind,
        dims,
        _from_pose(shape.local_pose),
        (float(mat.static_friction), float(mat.dynamic_friction)),
    )


class Robot:
    """An articulation loaded by :meth:`PhysxWorld.load_robot`.

    Attributes:
        joint_names: the active (non-fixed) joints in SAPIEN's order, the order of
            :meth:`qpos`; e.g. ``lbr_iiwa_joint_1..7`` then the hand joints.
        link_names: every link, root first.
    """

    def __init__(self, world: PhysxWorld, articulation) -> None:
        self._world = world
        self._art = articulation
        self._joints = list(articulation.get_active_joints())
        self.joint_names: list[str] = [j.name for j in self._joints]
        self._links = {link.name: link for link in articulation.get_links()}
        self.link_names: list[str] = list(self._links)
        self._link_name_set = frozenset(self.link_names)
        self._index = {n: i for i, n in enumerate(self.joint_names)}
        self._joint_lists: dict[tuple[str, ...] | None, list] = {}

    @property
    def dof(self) -> int:
        return len(self.joint_names)

    def _indices(self, joint_names: Sequence[str] | None) -> list[int]:
        if joint_names is None:
            return list(range(self.dof))
        out = []
        for n in joint_names:
            if n not in self._index:
                raise InputError("joint_names", f"unknown joint {n!r}; known: {self.joint_names}")
            out.append(self._index[n])
        return out

    def _vector(self, values, n: int, field: str) -> np.ndarray:
        v = np.asarray(values, dtype=np.float64)
        if v.ndim == 0:
            v = np.full(n, float(v))
        if v.shape != (n,) or not np.isfinite(v).all():
            raise InputError(field, f"expected {n} finite values, got shape {v.shape}")
        return v

    def qpos(self) -> np.ndarray:
        """``(dof,)`` joint positions in :attr:`joint_names` order."""
        return np.asarray(self._art.get_qpos(), dtype=np.float64)

    def qvel(self) -> np.ndarray:
        """``(dof,)`` joint velocities (unreliable under TGS: prefer differences of qpos)."""
        return np.asarray(self._art.get_qvel(), dtype=np.float64)

    def set_qpos(self, q: np.ndarray, joint_names: Sequence[str] | None = None) -> None:
        """Teleport joints (all, or the named ones) and zero the joint velocities."""
        idx = self._indices(joint_names)
        full = self.qpos()
        full[idx] = self._vector(q, len(idx), "q")
        self._art.set_qpos(full.astype(np.float32))
        self._art.set_qvel(np.zeros(self.dof, np.float32))

    def set_drive(
        self,
        stiffness: float | Sequence[float],
        damping: float | Sequence[float],
        force_limit: float | Sequence[float],
        joint_names: Sequence[str] | None = None,
    ) -> None:
        """PD position drives on the joints (all, or the named ones); scalars broadcast."""
        idx = self._indices(joint_names)
        k = self._vector(stiffness, len(idx), "stiffness")
        d = self._vector(damping, len(idx), "damping")
        f = self._vector(force_limit, len(idx), "force_limit")
        if np.any(k < 0) or np.any(d < 0) or np.any(f <= 0):
            raise InputError("set_drive", "stiffness, damping must be >= 0, force_limit > 0")
        for j, i in enumerate(idx):
            self._joints[i].set_drive_properties(float(k[j]), float(d[j]), float(f[j]), "force")

    def set_limits(
        self,
        lower: float | Sequence[float],
        upper: float | Sequence[float],
        joint_names: Sequence[str] | None = None,
    ) -> None:
        """Position limits (rad or m) of the joints (all, or the named ones); scalars broadcast."""
        idx = self._indices(joint_names)
        lo = self._vector(lower, len(idx), "lower")
        hi = self._vector(upper, len(idx), "upper")
        if np.any(lo > hi):
            raise InputError("set_limits", "every lower limit must be <= its upper limit")
        for j, i in enumerate(idx):
            self._joints[i].set_limits(np.array([[lo[j], hi[j]]], dtype=np.float32))

    def set_targets(
        self,
        q: np.ndarray,
        qd: np.ndarray | None = None,
        joint_names: Sequence[str] | None = None,
    ) -> None:
        """Drive position targets ``q`` (and velocity targets ``qd``, a feedforward that removes
        most tracking lag) for all joints or the named ones."""
        key = None if joint_names is None else tuple(joint_names)
        joints = self._joint_lists.get(key)
        if joints is None:  # once per list of names: executions set targets every step
            joints = self._joint_lists[key] = [self._joints[i] for i in self._indices(key)]
        n = len(joints)
        qv = self._vector(q, n, "q").tolist()
        qdv = [0.0] * n if qd is None else self._vector(qd, n, "qd").tolist()
        for joint, target, velocity in zip(joints, qv, qdv, strict=True):
            joint.set_drive_target(target)
            joint.set_drive_velocity_target(velocity)

    def link_pose(self, name: str) -> np.ndarray:
        """``(4, 4)`` pose of a link frame (the URDF link frame) in the world."""
        try:
            link = self._links[name]
        except KeyError:
            raise InputError("link", f"unknown link {name!r}; known: {self.link_names}") from None
        return _from_pose(link.entity_pose)

    def link_info(self, name: str) -> LinkInfo:
        """Mass, centre of mass and collision shapes of a link, as PhysX holds them."""
        try:
            link = self._links[name]
        except KeyError:
            raise InputError("link", f"unknown link {name!r}; known: {self.link_names}") from None
        com = _from_pose(link.cmass_local_pose)[:3, 3]
        return LinkInfo(
            float(link.mass),
            (float(com[0]), float(com[1]), float(com[2])),
            tuple(_shape_info(sh) for sh in link.get_collision_shapes()),
        )

    def joint_info(self, name: str) -> JointInfo:
        """Limits, frames and drive settings of an active joint."""
        if name not in self._index:
            raise InputError("joint", f"unknown joint {name!r}; known: {self.joint_names}")
        j = self._joints[self._index[name]]
        lo, hi = (float(x) for x in np.asarray(j.get_limits()).reshape(-1, 2)[0])
        return JointInfo(
            lo,
            hi,
            _from_pose(j.pose_in_parent),
            _from_pose(j.pose_in_child),
            float(j.stiffness),
            float(j.damping),
            float(j.force_limit),
        )

    def compensate_gravity(self) -> None:
        """Apply the passive forces (gravity, Coriolis) as joint forces for this step; call it
        before every :meth:`PhysxWorld.step`."""
        qf = self._art.compute_passive_force(gravity=True, coriolis_and_centrifugal=True)
        self._art.set_qf(qf)

    def contacts(self) -> list[Contact]:
        """Contacts of the world that involve a link of this robot."""
        return self._world.contacts(involving=self._link_name_set)
