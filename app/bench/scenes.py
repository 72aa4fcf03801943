"""Generated benchmark scenes: clutter with a target in a gap where the grasp choice matters.

:func:`generate_scenes` draws ``n`` scenes, each from its own random stream ``(seed, i)`` (so the
first ``k`` scenes of ``generate_scenes(100, s)`` are ``generate_scenes(k, s)``). A scene has 4-7
library objects (:data:`app.objects.library.PRESETS`):

* the pick object (a graspable preset) on one side of the table (``y`` of one sign);
* two tall *flankers* on the other side, leaving a gap along a random axis (world x or y) that is
  the pick object's width across that axis (at the target yaw) plus ``gap_clearance`` (4-8 cm in
  all, split unevenly): a hand whose fingers go down on a flanker's side collides, so only some
  grasps can place it there;
* the target in the middle of the gap; the target yaw is that of the grasp model's object frame
  (:func:`app.planning.grasp_model.object_frame`: the footprint's long axis, in (-pi/2, pi/2]);
* the remaining objects anywhere within reach, at least ``min_gap`` apart from every object and
  from the pick object's footprint at the target.

Every scene goes through :func:`app.scenes.spec.scene_from_dict`, so it is a valid scene file
(:meth:`SceneSpec.to_dict` writes it back).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from app.errors import InputError
from app.objects.library import PRESETS, ObjectSpec, build_object
from app.scenes.spec import SceneSpec, TableSpec, footprint_xy, scene_from_dict
from app.types import SE2

__all__ = [
    "FLANKER_TYPES",
    "PICK_TYPES",
    "GeneratorConfig",
    "generate_scene",
    "generate_scenes",
    "polygon_distance",
    "target_footprint",
]

#: Presets the pick object is drawn from (the Reflex can grasp them; shipped scenes pick these).
PICK_TYPES: tuple[str, ...] = (
    "tomato_soup_can",
    "potted_meat_can",
    "mustard_bottle",
    "sugar_box",
    "mug",
    "gelatin_box",
    "duplo_2x4",
)
#: Tall presets (>= 0.17 m) that flank the gap.
FLANKER_TYPES: tuple[str, ...] = (
    "cracker_box",
    "sugar_box",
    "mustard_bottle",
    "bleach_bottle",
    "pitcher",
)


@dataclass(frozen=True)
class GeneratorConfig:
    """Settings of :func:`generate_scenes`.

    Attributes:
        n_objects: inclusive range of the number of objects per scene.
        clutter_types: presets the remaining objects are drawn from (uniformly).
        reach_x, reach_abs_y: object positions (their pose) within x range and ``|y|`` below.
        min_gap: least distance (m) between any two object footprints.
        pick_clearance: least distance (m) between the pick object and any other object.
        gap_clearance: range (m) of the gap's total free width beyond the pick object's width.
        pick_abs_y, target_abs_y: ``|y|`` ranges of the pick object and of the target.
        pick_x, target_x: x ranges of the pick object and of the target.
        yaw_noise: std (rad) of the noise on aligned yaws (flankers, target).
        table_center, table_size, table_height: the table (as in the shipped scenes).
        camera_position, camera_look_at: the D455 (as in the shipped scenes).
        max_tries: placement attempts per object (and scene attempts per scene).
    """

    n_objects: tuple[int, int] = (4, 7)
    clutter_types: tuple[str, ...] = tuple(PRESETS)
    reach_x: tuple[float, float] = (0.42, 0.82)
    reach_abs_y: float = 0.45
    min_gap: float = 0.03
    pick_clearance: float = 0.08
    gap_clearance: tuple[float, float] = (0.04, 0.08)
    pick_x: tuple[float, float] = (0.48, 0.72)
    pick_abs_y: tuple[float, float] = (0.15, 0.32)
    target_x: tuple[float, float] = (0.55, 0.70)
    target_abs_y: tuple[float, float] = (0.18, 0.30)
    yaw_noise: float = 0.08
    table_center: tuple[float, float] = (0.60, 0.0)
    table_size: tuple[float, float] = (0.80, 1.10)
    table_height: float = 0.0
    camera_position: tuple[float, float, float] = (1.3, 0.0, 0.75)
    camera_look_at: tuple[float, float, float] = (0.6, 0.0, 0.0)
    max_tries: int = 200


# --------------------------------------------------------------------------------------------
# Geometry
# --------------------------------------------------------------------------------------------


def _segment_distances(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances ``(P, E)`` of points ``p (P, 2)`` to segments ``a -> b`` ``(E, 2)``."""
    ab = b - a
    ap = p[:, None, :] - a[None]
    t = np.clip((ap * ab[None]).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-18)[None], 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(p[:, None, :] - closest, axis=-1)


def _overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether convex polygons ``a``, ``b`` ``(N, 2)`` overlap (separating-axis test)."""
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)
        pa, pb = a @ normals.T, b @ normals.T
        if np.any((pa.max(0) < pb.min(0)) | (pb.max(0) < pa.min(0))):
            return False
    return True


def polygon_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Distance (m) between convex polygons ``a``, ``b`` ``(N, 2)``; 0 when they overlap."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if _overlap(a, b):
        return 0.0
    d1 = _segment_distances(a, b, np.roll(b, -1, axis=0)).min()
    d2 = _segment_distances(b, a, np.roll(a, -1, axis=0)).min()
    return float(min(d1, d2))


def _long_axis_offset(spec: ObjectSpec) -> float:
    """Library yaw of the object's footprint long axis (0 when it is the object x axis)."""
    ext = build_object(spec).extent
    return math.pi / 2 if ext[1] > ext[0] + 1e-6 else 0.0


def _footprint_at(spec: ObjectSpec, x: float, y: float, yaw: float) -> np.ndarray:
    """``spec``'s footprint with its bounding-box centre at ``(x, y)`` and long axis at ``yaw``."""
    lib_yaw = yaw - _long_axis_offset(spec)
    fp0 = footprint_xy(spec, SE2(0.0, 0.0, lib_yaw))
    centre = 0.5 * (fp0.min(0) + fp0.max(0))
    return footprint_xy(spec, SE2(x - float(centre[0]), y - float(centre[1]), lib_yaw))


def target_footprint(scene: SceneSpec) -> np.ndarray:
    """``(N, 2)`` the pick object's footprint at the scene's target (bounding-box centre at the
    target x/y, footprint long axis at the target yaw, as the planner's object frame has it)."""
    spec = scene.object(scene.pick).spec
    return _footprint_at(spec, scene.target.x, scene.target.y, scene.target.yaw)


def _wrap_half(yaw: float) -> float:
    """Wrap an axis direction to (-pi/2, pi/2] (an axis and its opposite are the same)."""
    y = (yaw + math.pi / 2) % math.pi - math.pi / 2
    return math.pi / 2 if y <= -math.pi / 2 + 1e-12 else y


def _footprint(name: str, pose: SE2) -> np.ndarray:
    return footprint_xy(PRESETS[name], pose)


# --------------------------------------------------------------------------------------------
# Generation
# --------------------------------------------------------------------------------------------


@dataclass
class _Placed:
    id: str
    preset: str
    pose: SE2
    footprint: np.ndarray


def _try_scene(rng: np.random.Generator, name: str, c: GeneratorConfig) -> dict | None:
    side = 1.0 if rng.random() < 0.5 else -1.0  # the target's side of the table
    n_objects = int(rng.integers(c.n_objects[0], c.n_objects[1] + 1))
    pick_type = str(rng.choice(PICK_TYPES))
    flank_types = [str(rng.choice(FLANKER_TYPES)) for _ in range(2)]

    # Target: centre of the gap, yaw of the object frame's long axis.
    tx = float(rng.uniform(*c.target_x))
    ty = side * float(rng.uniform(*c.target_abs_y))
    gap_axis = 0.0 if rng.random() < 0.5 else math.pi / 2  # flankers along world x or y
    across = rng.random() < 0.5  # the long axis across the gap (wider slot) or along it
    t_yaw = _wrap_half(gap_axis + (0.0 if across else math.pi / 2) + rng.normal(0, c.yaw_noise))
    ghost = _footprint_at(PRESETS[pick_type], tx, ty, t_yaw)

    u = np.array([math.cos(gap_axis), math.sin(gap_axis)])
    proj = ghost @ u
    lo, hi = float(proj.min()), float(proj.max())
    clearance = float(rng.uniform(*c.gap_clearance))
    share = float(rng.uniform(0.35, 0.65))
    faces = (lo - share * clearance, hi + (1.0 - share) * clearance)

    placed: list[_Placed] = []
    # Flankers: aligned with the gap axis, their facing side exactly on the gap's face.
    for k, (ftype, face, sign) in enumerate(zip(flank_types, faces, (-1.0, 1.0), strict=True)):
        f_yaw = gap_axis + (math.pi / 2 if rng.random() < 0.5 else 0.0) + rng.normal(0, c.yaw_noise)
        fp0 = _footprint(ftype, SE2(0.0, 0.0, f_yaw))
        p0 = fp0 @ u
        lateral = float(rng.normal(0.0, 0.01))  # along the gap's other axis
        v = np.array([-u[1], u[0]])
        # Put the flanker's extreme point towards the gap on the face.
        shift = face - (p0.max() if sign < 0 else p0.min())
        pos = u * shift + v * lateral + (np.array([tx, ty]) - u * (np.array([tx, ty]) @ u))
        pose = SE2(float(pos[0]), float(pos[1]), float(f_yaw))
        placed.append(_Placed(f"{ftype}_{k + 1}", ftype, pose, _footprint(ftype, pose)))

    table = TableSpec(c.table_center, c.table_size, c.table_height)

    def standable(fp: np.ndarray, pose: SE2) -> bool:
        """Within reach and wholly on the table (the scene loader's check, without slack)."""
        reach = c.reach_x[0] <= pose.x <= c.reach_x[1] and abs(pose.y) < c.reach_abs_y
        return reach and table.contains(fp, slack=0.0)

    def ok(fp: np.ndarray, pose: SE2, gap: float) -> bool:
        if not standable(fp, pose) or polygon_distance(fp, ghost) < c.min_gap:
            return False
        return all(polygon_distance(fp, p.footprint) >= gap for p in placed)

    # The flankers (their gap faces are theirs by construction).
    if not all(standable(p.footprint, p.pose) for p in placed):
        return None
    if polygon_distance(placed[0].footprint, placed[1].footprint) < c.min_gap:
        return None

    # The pick object, on the other side, clear of everything by pick_clearance.
    pick_id = f"{pick_type}_pick"
    for _ in range(c.max_tries):
        pose = SE2(
            float(rng.uniform(*c.pick_x)),
            -side * float(rng.uniform(*c.pick_abs_y)),
            float(rng.uniform(-math.pi, math.pi)),
        )
        fp = _footprint(pick_type, pose)
        if ok(fp, pose, c.pick_clearance):
            placed.append(_Placed(pick_id, pick_type, pose, fp))
            break
    else:
        return None

    # Clutter.
    for k in range(n_objects - 3):
        ctype = str(rng.choice(c.clutter_types))
        for _ in range(c.max_tries):
            pose = SE2(
                float(rng.uniform(*c.reach_x)),
                float(rng.uniform(-c.reach_abs_y, c.reach_abs_y)),
                float(rng.uniform(-math.pi, math.pi)),
            )
            fp = _footprint(ctype, pose)
            near_pick = polygon_distance(fp, placed[2].footprint) >= c.pick_clearance
            if near_pick and ok(fp, pose, c.min_gap):
                placed.append(_Placed(f"{ctype}_{k + 3}", ctype, pose, fp))
                break
        else:
            return None

    ids = [p.id for p in placed]
    f1, f2 = placed[0], placed[1]
    region_y = (0.05, 0.45) if side > 0 else (-0.45, -0.05)
    return {
        "name": name,
        "description": (
            f"Generated: move the {pick_type} into the gap ({1000 * clearance:.0f} mm of play) "
            f"between the {f1.preset} and the {f2.preset}."
        ),
        "table": {
            "center": list(c.table_center),
            "size": list(c.table_size),
            "height": c.table_height,
        },
        "objects": [
            {
                "id": p.id,
                "preset": p.preset,
                "pose": [round(p.pose.x, 4), round(p.pose.y, 4), round(p.pose.yaw, 4)],
            }
            for p in placed
        ],
        "pick": ids[2],
        "place_region": {"min": [0.42, region_y[0]], "max": [0.82, region_y[1]]},
        "target": [round(tx, 4), round(ty, 4), round(t_yaw, 4)],
        "camera": {
            "model": "d455",
            "position": list(c.camera_position),
            "look_at": list(c.camera_look_at),
        },
    }


def generate_scene(index: int, seed: int = 0, config: GeneratorConfig | None = None) -> SceneSpec:
    """Scene number ``index`` of the batch drawn with ``seed`` (see :func:`generate_scenes`)."""
    c = config or GeneratorConfig()
    rng = np.random.default_rng([int(seed), int(index)])
    name = f"gen-s{seed}-{index:03d}"
    for _ in range(c.max_tries):
        d = _try_scene(rng, name, c)
        if d is not None:
            return scene_from_dict(d)
    raise InputError("config", f"could not lay out scene {name} in {c.max_tries} attempts")


def generate_scenes(
    n: int, seed: int = 0, config: GeneratorConfig | None = None
) -> list[SceneSpec]:
    """``n`` validated benchmark scenes, deterministic for ``seed`` (names ``gen-s<seed>-<i>``).

    Raises:
        InputError: ``n`` below 1, or a configuration in which no layout fits.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise InputError("n", f"the number of scenes must be an integer >= 1, got {n!r}")
    return [generate_scene(i, seed, config) for i in range(n)]
