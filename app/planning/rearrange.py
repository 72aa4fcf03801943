"""Rearranging a table: a sequence of pick-and-place tasks, each planned jointly on the scene the
previous ones leave.

A task picks one perceived object (by index, or the object nearest to a world point) and asks for
a target ``[x, y, yaw]`` with its ``alpha``; a sequence is at most ``max_tasks`` of them on one
scene. :func:`parse_sequence` validates the task file's document; every error names the task and
the field (``tasks[1].target``).

The scene after each task (:class:`RearrangeScene`): the table as the captured view and the moves
so far leave it. Occupancy is made of sources, each marked on the SDF's grid
(:meth:`app.planning.sdf.SceneSDF.marks`):

* ``P_i``, object ``i``'s body where it is now: at its captured pose its observed points and the
  columns under them; once moved, its *carried body* (the observed points and their camera shadows
  up to ``hidden_depth_m`` behind them, the part of the object the camera could not see, moved by
  the task's rigid motion, with the columns under them);
* ``S_i``, the camera shadow of its observed points at the captured pose: unknown space;
* the small clusters that are no object (``rest``): points, columns and shadows, never moved.

What a moved object leaves behind: its footprint ``F_i`` (observed points and columns at the
captured pose: where the object itself was) becomes free; the rest of every shadow stays unknown,
since the camera never saw it (conservative: something may hide there). So the full scene is
``O = U | P_rest | union_i P_i`` with ``U = (union_s S_s) & ~(union_{moved i} F_i)``.

The environment of a task that picks object ``k`` is ``O`` without ``k``'s own sources (``P_k``,
``S_k``), as in a single plan (:meth:`app.planning.planner.PlanningScene.build` builds the SDF
from ``Z_E``, which holds neither the pick object nor its shadow: the hand must reach around it).
Each change is an incremental update of the SDF (:meth:`SceneSDF.update_region`): ``k`` removed
where it is, then, after its plan, added where it goes; each update recomputes only a window
around the changed voxels and equals a rebuild (:meth:`RearrangeScene.rebuilt_sdf`).

Order (:func:`task_order`): when task ``a``'s target is occupied by an object that another task
``b`` moves, ``b`` must run first (an edge ``b -> a``); two tasks that move the same object keep
their list order. ``"auto"`` plans in a topological order (the list order where it is free); a
cycle is an :class:`OrderError` naming the tasks. ``"given"`` keeps the list order and reports
the order it needs (:attr:`SequencePlan.needed_order`).

:func:`plan_sequence` streams, like :meth:`JointPlanner.iterate`: a :class:`SequenceStarted`
(the order), then per task a :class:`TaskStarted`, its :class:`TaskIterate` s and a
:class:`TaskPlanned` (the plan, its motion, the scene updates), and finally the
:class:`SequencePlan`. A task without a feasible plan or motion ends the sequence there (what
follows would plan on a table that will not exist).

Pure: numpy/torch only, no I/O. World frame (robot base), metres, radians.
"""

from __future__ import annotations

import heapq
import math
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from app.errors import InputError, PnpError
from app.planning.sdf import HIDDEN_DEPTH_M, SceneSDF, SDFConfig
from app.types import SE2, PlaceRegion

__all__ = [
    "ORDERS",
    "Dependency",
    "OrderError",
    "PickIndex",
    "PickPoint",
    "RearrangeConfig",
    "RearrangeScene",
    "ResolvedTask",
    "SequenceEvent",
    "SequencePlan",
    "SequenceStarted",
    "SequenceTask",
    "TaskIterate",
    "TaskPlan",
    "TaskPlanned",
    "TaskSequence",
    "TaskStarted",
    "parse_sequence",
    "plan_sequence",
    "resolve_tasks",
    "task_dependencies",
    "task_order",
]

ORDERS: tuple[str, ...] = ("auto", "given")
Order = Literal["auto", "given"]


class OrderError(PnpError):
    """No order of the tasks clears every target before its object arrives (a cycle)."""


@dataclass(frozen=True)
class RearrangeConfig:
    """Settings of a rearrangement (world frame, metres).

    Attributes:
        max_tasks: the most tasks a sequence may hold.
        hidden_depth_m: a moved object is carried with its observed points and their camera
            shadows up to this far behind them (the side of the object the camera did not see).
        target_clearance_m: a target is occupied by another object when one of that object's
            observed points lies within (half the pick cloud's narrower horizontal width + this)
            of the target's x, y: the disc the placed object surely covers, whatever its yaw.
        pick_point_max_m: a pick by point takes the nearest object only within this distance.
    """

    max_tasks: int = 8
    hidden_depth_m: float = HIDDEN_DEPTH_M
    target_clearance_m: float = 0.02
    pick_point_max_m: float = 0.10

    def __post_init__(self) -> None:
        if not (isinstance(self.max_tasks, int) and self.max_tasks >= 1):
            raise InputError(
                "rearrange.max_tasks", f"must be an integer >= 1, got {self.max_tasks}"
            )
        for name in ("hidden_depth_m", "target_clearance_m", "pick_point_max_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise InputError(f"rearrange.{name}", f"must be a finite number >= 0, got {v}")


# --------------------------------------------------------------------------------------------
# Tasks
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PickIndex:
    """Pick perceived object ``index`` (``PerceptionResult.objects``, largest first)."""

    index: int


@dataclass(frozen=True)
class PickPoint:
    """Pick the perceived object nearest to world ``point`` ``(x, y, z)``."""

    point: tuple[float, float, float]


@dataclass(frozen=True)
class SequenceTask:
    """One pick-and-place task as the operator writes it."""

    pick: PickIndex | PickPoint
    target: SE2
    alpha: float


@dataclass(frozen=True)
class TaskSequence:
    """The tasks of one scene, in the operator's order, and how to order them."""

    tasks: tuple[SequenceTask, ...]
    order: Order = "auto"

    def to_dict(self) -> dict:
        """The task file's document (what :func:`parse_sequence` reads)."""
        tasks = []
        for t in self.tasks:
            pick = (
                {"index": int(t.pick.index)}
                if isinstance(t.pick, PickIndex)
                else {"point": [float(v) for v in t.pick.point]}
            )
            target = [float(t.target.x), float(t.target.y), float(t.target.yaw)]
            tasks.append({"pick": pick, "target": target, "alpha": float(t.alpha)})
        return {"tasks": tasks, "order": self.order}


def _number(value, field_name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputError(field_name, f"must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise InputError(field_name, f"must be a finite number, got {value!r}")
    return v


def _vector(value, n: int, field_name: str, what: str) -> tuple[float, ...]:
    if not isinstance(value, list | tuple) or len(value) != n:
        raise InputError(field_name, f"expected {what} ({n} numbers), got {value!r}")
    return tuple(_number(v, f"{field_name}[{i}]") for i, v in enumerate(value))


def _keys(doc: Mapping, allowed: tuple[str, ...], field_name: str) -> None:
    extra = sorted(str(k) for k in doc if k not in allowed)
    if extra:
        where = f"{field_name}: " if field_name else ""
        raise InputError(
            field_name or extra[0],
            f"{where}unknown field(s) {', '.join(extra)}; allowed: {', '.join(allowed)}"
            if not field_name
            else f"unknown field(s) {', '.join(extra)}; allowed: {', '.join(allowed)}",
        )


def parse_sequence(doc, config: RearrangeConfig | None = None) -> TaskSequence:
    """Validate a task file's document ``{"tasks": [...], "order"?: "auto" | "given"}``.

    Each task: ``{"pick": {"index": i} | {"point": [x, y, z]}, "target": [x, y, yaw], "alpha":
    a}`` (``alpha`` > 0). What depends on the scene (an index in range, a target in the place
    region, a point near an object) is checked by :func:`resolve_tasks`.

    Raises:
        InputError: the first invalid field, named ``tasks[i].field`` (or ``tasks``, ``order``).
    """
    c = config or RearrangeConfig()
    if not isinstance(doc, Mapping):
        raise InputError(
            "tasks", f'expected an object {{"tasks": [...]}}, got {type(doc).__name__}'
        )
    _keys(doc, ("tasks", "order"), "")
    order = doc.get("order", "auto")
    if order not in ORDERS:
        raise InputError("order", f"must be one of {list(ORDERS)}, got {order!r}")
    tasks = doc.get("tasks")
    if not isinstance(tasks, list | tuple):
        raise InputError("tasks", f"expected a list of tasks, got {tasks!r}")
    if not 1 <= len(tasks) <= c.max_tasks:
        raise InputError("tasks", f"expected 1 to {c.max_tasks} tasks, got {len(tasks)}")
    out = []
    for i, t in enumerate(tasks):
        f = f"tasks[{i}]"
        if not isinstance(t, Mapping):
            raise InputError(f, f"expected an object with pick, target, alpha, got {t!r}")
        _keys(t, ("pick", "target", "alpha"), f)
        for key in ("pick", "target", "alpha"):
            if key not in t:
                raise InputError(f"{f}.{key}", "missing")
        pick = t["pick"]
        if (
            not isinstance(pick, Mapping)
            or len(pick) != 1
            or next(iter(pick))
            not in (
                "index",
                "point",
            )
        ):
            raise InputError(
                f"{f}.pick", f'expected {{"index": i}} or {{"point": [x, y, z]}}, got {pick!r}'
            )
        if "index" in pick:
            idx = pick["index"]
            if isinstance(idx, bool) or not isinstance(idx, int) or idx < 0:
                raise InputError(f"{f}.pick.index", f"must be an integer >= 0, got {idx!r}")
            sel: PickIndex | PickPoint = PickIndex(int(idx))
        else:
            sel = PickPoint(_vector(pick["point"], 3, f"{f}.pick.point", "a world point [x, y, z]"))
        x, y, yaw = _vector(t["target"], 3, f"{f}.target", "[x, y, yaw]")
        alpha = _number(t["alpha"], f"{f}.alpha")
        if alpha <= 0.0:
            raise InputError(f"{f}.alpha", f"must be > 0, got {alpha}")
        out.append(SequenceTask(sel, SE2(x, y, yaw), alpha))
    return TaskSequence(tuple(out), order)


@dataclass(frozen=True)
class ResolvedTask:
    """A task on a scene: ``task`` is its position in the file, ``pick`` the object index."""

    task: int
    pick: int
    target: SE2
    alpha: float

    def to_dict(self) -> dict:
        return {
            "task": int(self.task),
            "pick": int(self.pick),
            "target": [float(self.target.x), float(self.target.y), float(self.target.yaw)],
            "alpha": float(self.alpha),
        }


def resolve_tasks(
    sequence: TaskSequence, scene: RearrangeScene, config: RearrangeConfig | None = None
) -> tuple[ResolvedTask, ...]:
    """Each task's pick as an object index of ``scene``, its target checked against the place
    region.

    Raises:
        InputError: ``tasks[i].pick.index`` out of range, ``tasks[i].pick.point`` near no object,
            ``tasks[i].target`` outside the place region.
    """
    c = config or RearrangeConfig()
    n = len(scene.objects)
    out = []
    region = scene.place_region
    for i, t in enumerate(sequence.tasks):
        f = f"tasks[{i}]"
        if isinstance(t.pick, PickIndex):
            if not t.pick.index < n:
                raise InputError(
                    f"{f}.pick.index", f"must be 0..{n - 1} (the objects seen), got {t.pick.index}"
                )
            k = t.pick.index
        else:
            p = np.asarray(t.pick.point, dtype=np.float64)
            d = [float(np.linalg.norm(o - p, axis=1).min()) for o in scene.captured]
            k = int(np.argmin(d))
            if d[k] > c.pick_point_max_m:
                raise InputError(
                    f"{f}.pick.point",
                    f"no object within {c.pick_point_max_m:.2f} m of {list(t.pick.point)} (the "
                    f"nearest, object {k}, is {d[k]:.3f} m away)",
                )
        tg = t.target
        if not region.contains(tg.x, tg.y):
            raise InputError(
                f"{f}.target",
                f"({tg.x:.3f}, {tg.y:.3f}) is outside the place region "
                f"x {region.min[0]:.3f}..{region.max[0]:.3f}, "
                f"y {region.min[1]:.3f}..{region.max[1]:.3f}",
            )
        out.append(ResolvedTask(i, k, tg, float(t.alpha)))
    return tuple(out)


# --------------------------------------------------------------------------------------------
# Order
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Dependency:
    """Task ``before`` must run before task ``after``: ``after``'s target is occupied by object
    ``obj``, which ``before`` moves (or both move ``obj``, in list order: ``obj`` then is the
    shared object and ``reason`` says so)."""

    before: int
    after: int
    obj: int
    reason: str


def _half_width(points: np.ndarray) -> float:
    """Half the narrower horizontal extent of a cloud ``(N, 3)`` along its principal axes: the
    radius of the disc about the centroid that the object surely covers."""
    xy = np.asarray(points)[:, :2]
    xy = xy - xy.mean(axis=0)
    if xy.shape[0] < 3:
        return 0.0
    _, vecs = np.linalg.eigh(xy.T @ xy)
    proj = xy @ vecs
    return 0.5 * float(np.min(proj.max(axis=0) - proj.min(axis=0)))


def task_dependencies(
    tasks: tuple[ResolvedTask, ...], scene: RearrangeScene, config: RearrangeConfig | None = None
) -> tuple[Dependency, ...]:
    """The order constraints of ``tasks`` on ``scene`` (see the module docstring)."""
    c = config or RearrangeConfig()
    deps: list[Dependency] = []
    first_mover: dict[int, int] = {}
    for t in tasks:
        if t.pick in first_mover:
            deps.append(
                Dependency(
                    first_mover[t.pick],
                    t.task,
                    t.pick,
                    f"tasks {first_mover[t.pick]} and {t.task} both move object {t.pick}",
                )
            )
        first_mover.setdefault(t.pick, t.task)
    for a in tasks:
        r = _half_width(scene.objects[a.pick]) + c.target_clearance_m
        xy = np.array([a.target.x, a.target.y])
        for j, cloud in enumerate(scene.objects):
            if j == a.pick or j not in first_mover:
                continue
            b = first_mover[j]
            if b == a.task:
                continue
            if float(np.linalg.norm(cloud[:, :2] - xy, axis=1).min()) <= r:
                deps.append(
                    Dependency(
                        b,
                        a.task,
                        j,
                        f"task {a.task}'s target is occupied by object {j}, which task {b} moves",
                    )
                )
    return tuple(deps)


def task_order(tasks: tuple[ResolvedTask, ...], deps: tuple[Dependency, ...]) -> tuple[int, ...]:
    """A topological order of the task numbers (the list order wherever it is free).

    Raises:
        OrderError: the dependencies form a cycle; the message names the tasks and why.
    """
    ids = [t.task for t in tasks]
    succ: dict[int, list[int]] = {i: [] for i in ids}
    indeg = dict.fromkeys(ids, 0)
    for d in deps:
        succ[d.before].append(d.after)
        indeg[d.after] += 1
    ready = [i for i in ids if indeg[i] == 0]
    heapq.heapify(ready)
    order: list[int] = []
    while ready:
        i = heapq.heappop(ready)
        order.append(i)
        for j in succ[i]:
            indeg[j] -= 1
            if indeg[j] == 0:
                heapq.heappush(ready, j)
    if len(order) < len(ids):
        stuck = sorted(i for i in ids if indeg[i] > 0)
        why = "; ".join(d.reason for d in deps if d.before in stuck and d.after in stuck)
        raise OrderError(
            f"tasks {', '.join(map(str, stuck))} wait on each other, no order clears every "
            f"target first: {why}; move one of those objects to a free spot in an extra task "
            "first"
        )
    return tuple(order)


# --------------------------------------------------------------------------------------------
# The scene as the tasks leave it
# --------------------------------------------------------------------------------------------


def _apply(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    return np.asarray(points) @ T[:3, :3].T + T[:3, 3]


def _bbox(*masks: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The box ``(lo (3,), hi (3,))`` of the voxels set in any of ``masks``, None if none."""
    # One reduction over the whole grid (along z), the rest on its (x, y) map and on the box.
    xy = np.zeros(masks[0].shape[:2], dtype=bool)
    for m in masks:
        xy |= m.any(axis=2)
    xs, ys = np.flatnonzero(xy.any(axis=1)), np.flatnonzero(xy.any(axis=0))
    if xs.size == 0:
        return None
    x0, x1, y0, y1 = xs[0], xs[-1] + 1, ys[0], ys[-1] + 1
    z = np.zeros(masks[0].shape[2], dtype=bool)
    for m in masks:
        z |= m[x0:x1, y0:y1].any(axis=(0, 1))
    zs = np.flatnonzero(z)
    return np.array([x0, y0, zs[0]]), np.array([x1, y1, zs[-1] + 1])


def _box(lo: np.ndarray, hi: np.ndarray) -> tuple[slice, slice, slice]:
    return tuple(slice(int(a), int(b)) for a, b in zip(lo, hi, strict=True))


#: Eight sub-voxel offsets (in voxels): a moved body re-voxelised from them has no holes.
_SUB = np.array([[x, y, z] for x in (-0.25, 0.25) for y in (-0.25, 0.25) for z in (-0.25, 0.25)])


class RearrangeScene:
    """The table after the moves so far (see the module docstring). Immutable by convention:
    :meth:`carried` returns a new scene.

    Attributes:
        objects: per perceived object, its observed cloud ``(N_i, 3)`` where it is now.
        captured: the same clouds at the captured poses.
        T_world_moved: per object ``(4, 4)``, the rigid motion from its captured pose to now.
        moved: per object, whether a task moved it.
        rest: ``(M, 3)`` observed points of the small clusters that are no object.
        table_height, place_region, camera_origin ``(3,)`` or None: as in
            :class:`app.planning.planner.PlanningScene`.
        sdf: the SDF of the whole scene (every object where it is now).
        update_ms: the last updates' times (``remove``, ``add``) in milliseconds.
    """

    def __init__(
        self,
        objects: list[np.ndarray],
        rest: np.ndarray,
        table_height: float,
        place_region: PlaceRegion,
        camera_origin: np.ndarray | None = None,
        sdf_config: SDFConfig | None = None,
        config: RearrangeConfig | None = None,
    ) -> None:
        """Build the scene as captured: ``objects`` the perceived clouds ``(N_i, 3)``, ``rest``
        ``(M, 3)`` the other observed points above the table."""
        self.config = config or RearrangeConfig()
        self.captured = tuple(np.asarray(o, dtype=np.float64).reshape(-1, 3) for o in objects)
        if not self.captured:
            raise InputError("objects", "no object was seen above the table")
        self.objects = self.captured
        self.rest = np.asarray(rest, dtype=np.float64).reshape(-1, 3)
        self.table_height = float(table_height)
        self.place_region = place_region
        self.camera_origin = None if camera_origin is None else np.asarray(camera_origin, float)
        self.T_world_moved = tuple(np.eye(4) for _ in self.captured)
        self.moved = tuple(False for _ in self.captured)
        # The grid first (empty), then the sources marked on it, then the field of their union.
        g = SceneSDF.build(np.zeros((0, 3)), self.table_height, None, sdf_config)
        self.sdf = g
        cam = self.camera_origin
        self._foot = tuple(g.marks(o) for o in self.captured)
        self._shadow = tuple(
            g.marks(o, columns=False, camera_origin=cam)
            if cam is not None
            else np.zeros(g.shape, bool)
            for o in self.captured
        )
        self._body = tuple(self._body_points(o) for o in self.captured)
        self._rest = g.marks(self.rest, camera_origin=cam)
        self._now = self._foot
        self.update_ms: dict[str, float] = {}
        full = (slice(None),) * 3
        self.sdf = SceneSDF(self._occupancy(full), g.origin, g.table_height, g.config)

    def _body_points(self, cloud: np.ndarray) -> np.ndarray:
        """``(K, 3)`` world points filling an object's carried body at its captured pose: the
        voxels of its observed points and their shadows up to ``hidden_depth_m``, 8 points per
        voxel."""
        g = self.sdf
        if self.camera_origin is None:
            m = g.marks(cloud, columns=False)
        else:
            m = g.marks(
                cloud,
                columns=False,
                camera_origin=self.camera_origin,
                shadow_length=self.config.hidden_depth_m,
            )
        centres = g.origin + np.argwhere(m) * g.voxel_size
        return (centres[:, None, :] + _SUB[None] * g.voxel_size).reshape(-1, 3)

    # -------------------------------------------------------------- occupancy

    def _occupancy(self, box: tuple[slice, ...], exclude: int | None = None) -> np.ndarray:
        """The scene's occupancy inside ``box``, without object ``exclude``'s sources."""
        n = len(self.captured)
        unknown = self._rest[box].copy()
        for i in range(n):
            if i != exclude:
                unknown |= self._shadow[i][box]
        for i in range(n):
            if self.moved[i]:
                unknown &= ~self._foot[i][box]
        occ = unknown
        for i in range(n):
            if i != exclude:
                occ |= self._now[i][box]
        return occ

    def _update(self, sdf: SceneSDF, masks: tuple, exclude: int | None) -> float:
        t0 = time.perf_counter()
        bb = _bbox(*masks)
        if bb is not None:
            box = _box(*bb)
            sdf.update_region(bb[0], self._occupancy(box, exclude))
        return 1000.0 * (time.perf_counter() - t0)

    def environment(self, k: int) -> SceneSDF:
        """The SDF a task picking object ``k`` plans in: the scene without ``k`` (its body where
        it is now and its own shadow), updated incrementally from a copy of :attr:`sdf`."""
        sdf = self.sdf.copy()
        self.update_ms["remove"] = self._update(sdf, (self._now[k], self._shadow[k]), exclude=k)
        return sdf

    def planning_scene(self, k: int):
        """The :class:`~app.planning.planner.PlanningScene` of a task picking object ``k``; a
        moved object's cloud is seen from the camera carried with it (``pick_camera_origin``:
        its points' rays are those the camera saw them along at the captured pose)."""
        from app.planning.planner import PlanningScene

        others = [o for i, o in enumerate(self.objects) if i != k]
        Z_E = np.concatenate([*others, self.rest]) if others or len(self.rest) else np.zeros((0, 3))
        cam = self.camera_origin
        pick_cam = None
        if cam is not None and self.moved[k]:
            pick_cam = _apply(self.T_world_moved[k], cam[None])[0]
        return PlanningScene(
            self.objects[k],
            Z_E,
            self.table_height,
            self.place_region,
            cam,
            self.environment(k),
            pick_camera_origin=pick_cam,
        )

    def carried(self, k: int, T_move: np.ndarray) -> RearrangeScene:
        """The scene after object ``k`` was moved by the world-frame rigid motion ``T_move``
        ``(4, 4)`` (``T_world_palm_place @ inv(T_world_palm_grasp)``): removed where it was (its
        captured footprint turns free the first time), added where it goes (its carried body),
        two incremental SDF updates; ``update_ms`` has their times."""
        T = np.asarray(T_move, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise InputError("T_move", f"expected a finite (4, 4) transform, got {T.shape}")
        out = object.__new__(RearrangeScene)
        out.__dict__.update(self.__dict__)
        out.sdf = self.sdf.copy()
        T_total = T @ self.T_world_moved[k]
        out.T_world_moved = tuple(
            T_total if i == k else m for i, m in enumerate(self.T_world_moved)
        )
        out.objects = tuple(
            _apply(T_total, c) if i == k else o
            for i, (o, c) in enumerate(zip(self.objects, self.captured, strict=True))
        )
        out.moved = tuple(m or i == k for i, m in enumerate(self.moved))
        old = self._now[k]
        new = self.sdf.marks(_apply(T_total, self._body[k]))
        out._now = tuple(new if i == k else m for i, m in enumerate(self._now))
        out.update_ms = {
            "remove": out._update(out.sdf, (old,), exclude=None),
            "add": out._update(out.sdf, (new,), exclude=None),
        }
        return out

    def rebuilt_sdf(self) -> SceneSDF:
        """The whole scene's SDF built from scratch from the clouds as they are now (the check
        of the incremental updates): every object's body where it is now (moved ones carried),
        every captured shadow without the captured footprints of the moved objects."""
        g = self.sdf
        cam = self.camera_origin
        unmoved = [o for o, m in zip(self.captured, self.moved, strict=True) if not m]
        carried = [
            _apply(T, b)
            for T, b, m in zip(self.T_world_moved, self._body, self.moved, strict=True)
            if m
        ]
        occ = g.marks(np.concatenate([*unmoved, *carried, self.rest]))
        if cam is not None:
            unknown = g.marks(
                np.concatenate([*self.captured, self.rest]), columns=False, camera_origin=cam
            )
            left = [c for c, m in zip(self.captured, self.moved, strict=True) if m]
            if left:
                unknown &= ~g.marks(np.concatenate(left))
            occ |= unknown
        occ |= g.marks(self.rest)
        return SceneSDF(occ, g.origin, g.table_height, g.config)


# --------------------------------------------------------------------------------------------
# Planning a sequence
# --------------------------------------------------------------------------------------------


@dataclass
class SequenceStarted:
    """The order the tasks will be planned in (task numbers), and why."""

    order: tuple[int, ...]
    dependencies: tuple[Dependency, ...]
    needed_order: tuple[int, ...] | None
    conflicts: tuple[str, ...]


@dataclass
class TaskStarted:
    """Step ``step`` of the order starts: task ``task`` picks object ``pick``."""

    step: int
    task: int
    pick: int


@dataclass
class TaskIterate:
    """One solver iterate of step ``step`` (task ``task``)."""

    step: int
    task: int
    iterate: object  # PlanIterate


@dataclass
class TaskPlan:
    """A planned task.

    Attributes:
        step: its position in the order; task: its position in the file.
        request: the resolved task (pick object, target, alpha).
        result: the :class:`~app.planning.planner.PlanResult`; None when the planner could not
            even start (:class:`~app.planning.planner.NoFeasiblePlan`: ``reason`` says why).
        motion: the :class:`~app.planning.motion.MotionResult` (None when the plan is
            infeasible or motions were not asked for).
        T_move: ``(4, 4)`` the object's rigid motion (the plan's; identity without a plan).
        update_ms: the scene updates of this task (``remove``: the environment without the pick,
            ``carry_remove``, ``carry_add``: the object moved), milliseconds.
    """

    step: int
    task: int
    request: ResolvedTask
    result: object
    motion: object | None
    T_move: np.ndarray
    update_ms: dict[str, float] = field(default_factory=dict)
    reason: str = ""

    @property
    def ok(self) -> bool:
        """A feasible plan (and its motion, when one was asked for)."""
        if self.result is None or not bool(self.result.feasible):
            return False
        return self.motion is None or bool(self.motion.success)


@dataclass
class TaskPlanned:
    """Step ``step`` is planned."""

    plan: TaskPlan


@dataclass
class SequencePlan:
    """The planned sequence.

    Attributes:
        tasks: the resolved tasks in file order.
        order_mode: ``"auto"`` or ``"given"``; order: the task numbers in planning order.
        dependencies, needed_order, conflicts: from :func:`task_dependencies` (``needed_order``
            is the order the dependencies need, None when the given order honours them;
            ``conflicts`` the dependencies the planned order breaks, for people).
        steps: the planned tasks, in order; fewer than the tasks when one failed (``failed``).
        scenes: the scene before each step and after the last one (``len(steps) + 1``).
        feasible: every task has a feasible plan (and motion, when asked for).
        time_s: wall seconds of the whole planning.
    """

    tasks: tuple[ResolvedTask, ...]
    order_mode: str
    order: tuple[int, ...]
    dependencies: tuple[Dependency, ...]
    needed_order: tuple[int, ...] | None
    conflicts: tuple[str, ...]
    steps: list[TaskPlan]
    scenes: list[RearrangeScene] = field(repr=False)
    feasible: bool
    time_s: float

    @property
    def failed(self) -> int | None:
        """The task number whose plan or motion failed, or None."""
        for s in self.steps:
            if not s.ok:
                return s.task
        return None

    def summary(self) -> dict:
        """JSON-ready summary: per task ``feasible``, ``p_grasp``, ``p_place``, ``p_joint``, the
        order, ``feasible`` overall, ``time_s``."""
        planned = {s.task: s for s in self.steps}
        tasks = []
        for t in self.tasks:
            s = planned.get(t.task)
            row = {**t.to_dict(), "planned": s is not None}
            if s is not None and s.result is None:
                row.update(
                    {
                        "step": s.step,
                        "feasible": False,
                        "p_grasp": None,
                        "p_place": None,
                        "p_joint": None,
                        "reason": s.reason,
                        "motion_ok": None,
                        "motion_reason": "",
                        "plan_time_s": None,
                        "update_ms": dict(s.update_ms),
                    }
                )
            elif s is not None:
                r = s.result
                row.update(
                    {
                        "step": s.step,
                        "feasible": bool(r.feasible),
                        "p_grasp": float(r.p_grasp),
                        "p_place": float(r.p_place),
                        "p_joint": float(r.p_joint),
                        "reason": r.reason,
                        "cautions": [c.to_dict() for c in r.cautions],
                        "motion_ok": None if s.motion is None else bool(s.motion.success),
                        "motion_reason": "" if s.motion is None else s.motion.reason,
                        "plan_time_s": float(r.timings.get("total", 0.0)),
                        "update_ms": dict(s.update_ms),
                    }
                )
            tasks.append(row)
        return {
            "order_mode": self.order_mode,
            "order": list(self.order),
            "needed_order": None if self.needed_order is None else list(self.needed_order),
            "dependencies": [
                {"before": d.before, "after": d.after, "object": d.obj, "reason": d.reason}
                for d in self.dependencies
            ],
            "conflicts": list(self.conflicts),
            "tasks": tasks,
            "feasible": bool(self.feasible),
            "failed_task": self.failed,
            "time_s": float(self.time_s),
        }


SequenceEvent = SequenceStarted | TaskStarted | TaskIterate | TaskPlanned | SequencePlan


def plan_sequence(
    planner,
    scene: RearrangeScene,
    tasks: tuple[ResolvedTask, ...],
    order: Order = "auto",
    *,
    method: str = "joint",
    motions: bool = True,
    motion_config=None,
) -> Iterator[SequenceEvent]:
    """Plan ``tasks`` one after the other, each on the scene the previous ones leave.

    Args:
        planner: a :class:`~app.planning.planner.JointPlanner`.
        scene: the captured scene (:class:`RearrangeScene`).
        tasks: from :func:`resolve_tasks`.
        order: ``"auto"`` (a topological order, :func:`task_order`) or ``"given"``.
        method: the planner's method for every task.
        motions: build each feasible plan's motion
            (:func:`app.planning.motion.build_motion_or_next`: the plan's, or its next feasible
            alternative's where it has none, which then is the task's plan): the first starts
            at ``motion_config.q_home``, each next one where the previous one ends (its
            retreat, as long as the approach's standoff: the open hand clear of the object it
            placed), so the motions chain.
        motion_config: :class:`~app.planning.motion.MotionConfig` (defaults).

    Yields:
        :class:`SequenceStarted`, then per step :class:`TaskStarted`, :class:`TaskIterate` s,
        :class:`TaskPlanned`; last the :class:`SequencePlan`.

    Raises:
        OrderError: ``"auto"`` and the dependencies form a cycle.
    """
    from dataclasses import replace

    from app.planning.motion import MotionConfig, build_motion_or_next
    from app.planning.planner import NoFeasiblePlan, PlanRequest, PlanResult

    t0 = time.perf_counter()
    if order not in ORDERS:
        raise InputError("order", f"must be one of {list(ORDERS)}, got {order!r}")
    deps = task_dependencies(tasks, scene, scene.config)
    given = tuple(t.task for t in tasks)
    if order == "auto":
        planned_order = task_order(tasks, deps)
        needed = None
    else:
        planned_order = given
        try:
            auto = task_order(tasks, deps)
        except OrderError:
            auto = None
        pos = {t: i for i, t in enumerate(given)}
        broken = [d for d in deps if pos[d.before] > pos[d.after]]
        needed = auto if broken else None
    pos = {t: i for i, t in enumerate(planned_order)}
    conflicts = tuple(
        f"{d.reason}: task {d.before} must run before task {d.after}"
        for d in deps
        if pos[d.before] > pos[d.after]
    )
    yield SequenceStarted(planned_order, deps, needed, conflicts)
    by_id = {t.task: t for t in tasks}
    # A task's motion ends where the next one's free-space path starts: the retreat backs the
    # open hand off by the approach's standoff (the open fingertips reach 0.126 m; after the
    # single plan's 0.10 m retreat they still straddle the object just placed, which the next
    # task's environment holds). The planner keeps that longer line within reach too.
    lines = planner.config.lines
    if lines.retreat < lines.standoff:
        from app.planning.planner import JointPlanner

        lines = replace(lines, retreat=lines.standoff)
        planner_seq = JointPlanner(planner.model, replace(planner.config, lines=lines))
    else:
        planner_seq = planner
    mc = motion_config or MotionConfig()
    mc = replace(mc, retreat_distance=max(mc.retreat_distance, lines.retreat))
    scenes = [scene]
    steps: list[TaskPlan] = []
    current = scene
    for step, tid in enumerate(planned_order):
        t = by_id[tid]
        yield TaskStarted(step, tid, t.pick)
        ps = current.planning_scene(t.pick)
        updates = {"remove": current.update_ms.get("remove", 0.0)}
        request = PlanRequest(t.target, t.alpha, method)
        result = None
        try:
            for item in planner_seq.iterate(ps, request):
                if isinstance(item, PlanResult):
                    result = item
                else:
                    yield TaskIterate(step, tid, item)
        except NoFeasiblePlan as exc:  # not even a start (no reachable grasp): no plan
            plan = TaskPlan(step, tid, t, None, None, np.eye(4), updates, reason=str(exc))
            steps.append(plan)
            yield TaskPlanned(plan)
            break
        assert result is not None
        motion = None
        if motions and result.feasible:
            choice = build_motion_or_next(result, ps, mc)
            result, motion = choice.plan, choice.motion  # an alternative where it had none
            if motion.success:
                mc = replace(
                    mc, q_home=tuple(float(v) for v in motion.motion.segments[-1].trajectory.q[-1])
                )
        plan = TaskPlan(step, tid, t, result, motion, np.asarray(result.T_move).copy(), updates)
        steps.append(plan)
        if plan.ok:
            current = current.carried(t.pick, plan.T_move)
            plan.update_ms["carry_remove"] = current.update_ms["remove"]
            plan.update_ms["carry_add"] = current.update_ms["add"]
            scenes.append(current)
        yield TaskPlanned(plan)
        if not plan.ok:
            break
    feasible = len(steps) == len(planned_order) and all(s.ok for s in steps)
    yield SequencePlan(
        tasks=tasks,
        order_mode=order,
        order=planned_order,
        dependencies=deps,
        needed_order=needed,
        conflicts=conflicts,
        steps=steps,
        scenes=scenes,
        feasible=feasible,
        time_s=time.perf_counter() - t0,
    )
