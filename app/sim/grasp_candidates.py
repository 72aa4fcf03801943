"""Views and grasp candidates for the grasp dataset: an object at rest on a table, its partial-view
cloud from the simulated D455, and Reflex palm poses sampled from that cloud (never the mesh).

* :func:`rest_poses`: upright, plus lying on a side for boxes and bottles.
* :func:`random_camera`: a camera on a ring 0.7-1.2 m from the object, 25-60 deg elevation.
* :func:`render_object_cloud`: render the object (label 1) on a table box, back-project the
  labelled valid pixels to world points ``Z_O``.
* :func:`sample_candidates`: top and side approaches aimed at cloud points, with roll, preshape,
  depth (standoff) and lateral offsets; returns world palm poses and the aimed-at cloud points.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import trimesh

from app.errors import PerceptionError
from app.sim.camera import D455Config, SceneMesh, look_at, render_depth

__all__ = [
    "CandidateConfig",
    "GraspCandidates",
    "ViewConfig",
    "approach_kind",
    "random_camera",
    "render_object_cloud",
    "render_view_clouds",
    "rest_poses",
    "sample_candidates",
]

KIND_TOP, KIND_SIDE = 0, 1


def approach_kind(T_world_palm: np.ndarray) -> np.ndarray:
    """``(n,)`` int8 kind of grasps ``(n, 4, 4)`` not sampled here (the planner's, a model's prior
    samples) read off their approach: ``KIND_TOP`` where the palm's approach axis points more
    than 45 deg down, else ``KIND_SIDE``."""
    down = np.asarray(T_world_palm)[..., 2, 2] < -math.cos(math.radians(45.0))
    return np.where(down, KIND_TOP, KIND_SIDE).astype(np.int8)


@dataclass(frozen=True)
class ViewConfig:
    """Camera placement and rendering of one view (m, rad).

    Attributes:
        distance: range of the camera's distance to the object centre.
        elevation_deg: range of the camera's elevation above the table.
        look_jitter: std of the look-at point around the object centre.
        table_size: the rendered table box (x, y); its top is at z = 0.
        max_points: at most this many cloud points are kept (uniform subsample).
        min_points: fewer object points than this raise :class:`PerceptionError`.
        camera: the D455 model.
    """

    distance: tuple[float, float] = (0.7, 1.2)
    elevation_deg: tuple[float, float] = (25.0, 60.0)
    look_jitter: float = 0.02
    table_size: tuple[float, float] = (1.2, 1.2)
    max_points: int = 4096
    min_points: int = 30
    camera: D455Config = field(default_factory=D455Config)


@dataclass(frozen=True)
class CandidateConfig:
    """How palm poses are sampled around a partial-view cloud (m, rad).

    Attributes:
        p_top: probability of a top approach (else a side approach).
        max_top_tilt: top approaches tilt up to this from straight down.
        max_side_tilt: side approaches tilt down up to this from horizontal.
        p_aligned_roll: probability that the fingers close across the cloud's narrow axis (top)
            or that the palm x axis is horizontal (side), with ``roll_noise`` std.
        roll_noise: std of the roll about the approach axis of an aligned candidate.
        lateral_std: std of the palm offset perpendicular to the approach.
        p_far: probability of a large lateral offset ``far_offset`` (mostly failures).
        far_offset: range of the large lateral offsets.
        standoff: range of the palm's distance short of the aimed-at surface point (negative =
            pressing into it).
        finger_reach: palm-to-fingertip length of the open hand.
        p_table_safe: probability that a candidate is kept clear of the table (top: palm at least
            ``finger_reach + table_margin`` high; side: palm at least ``side_min_height`` high).
        table_margin: see ``p_table_safe``.
        low_object_height, p_top_low: a cloud lower than this gets top approaches with
            probability ``p_top_low`` (a side approach to it hits the table).
        side_min_height: lowest safe palm height of a side approach.
        side_height: range of the side aim height as a fraction of the cloud's top height.
        aim_radius: cloud points within this distance of an approach line count as its surface.
    """

    p_top: float = 0.5
    max_top_tilt: float = np.deg2rad(25.0)
    max_side_tilt: float = np.deg2rad(30.0)
    p_aligned_roll: float = 0.75
    roll_noise: float = np.deg2rad(12.0)
    lateral_std: float = 0.01
    p_far: float = 0.07
    far_offset: tuple[float, float] = (0.04, 0.10)
    standoff: tuple[float, float] = (-0.005, 0.03)
    finger_reach: float = 0.133
    p_table_safe: float = 0.85
    table_margin: float = 0.004
    low_object_height: float = 0.06
    p_top_low: float = 0.9
    side_min_height: float = 0.055
    side_height: tuple[float, float] = (0.3, 0.8)
    aim_radius: float = 0.015


@dataclass(frozen=True)
class GraspCandidates:
    """Palm poses sampled around a cloud.

    Attributes:
        T_world_palm: ``(n, 4, 4)`` palm poses where the approach ends.
        preshape: ``(n,)`` finger spread in [0, pi/2].
        kind: ``(n,)`` int, 0 = top approach, 1 = side approach.
        aim_world: ``(n, 3)`` the cloud point each candidate was aimed at (before offsets).
    """

    T_world_palm: np.ndarray
    preshape: np.ndarray
    kind: np.ndarray
    aim_world: np.ndarray


# --------------------------------------------------------------------------------------------
# Rest poses and views
# --------------------------------------------------------------------------------------------


def _rot(axis: str, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    R = np.eye(4)
    if axis == "x":
        R[1:3, 1:3] = [[c, -s], [s, c]]
    elif axis == "y":
        R[0, 0], R[0, 2], R[2, 0], R[2, 2] = c, s, -s, c
    else:
        R[:2, :2] = [[c, -s], [s, c]]
    return R


def rest_poses(shape: str, visual: trimesh.Trimesh) -> list[np.ndarray]:
    """Candidate rest orientations ``(4, 4)`` of an object on z = 0 (not yet yawed or placed).

    Upright for every shape; lying on each of the four sides for boxes and on the two broad
    sides for bottles. Each is lifted so its lowest vertex touches z = 0; the caller should
    settle it in physics and reject poses that move (see :func:`app.sim.grasp_dataset`).
    """
    poses = [np.eye(4)]
    if shape == "box":
        poses += [_rot("x", a) for a in (np.pi / 2, -np.pi / 2)]
        poses += [_rot("y", a) for a in (np.pi / 2, -np.pi / 2)]
    elif shape == "bottle":
        # bottles have an elliptical footprint, wider along x: lie on the broad (y) sides
        poses += [_rot("x", a) for a in (np.pi / 2, -np.pi / 2)]
    out = []
    V = np.asarray(visual.vertices)
    for T in poses:
        z = (V @ T[:3, :3].T)[:, 2]
        T = T.copy()
        T[2, 3] = -float(z.min())
        out.append(T)
    return out


def random_camera(
    target: Sequence[float], rng: np.random.Generator, config: ViewConfig = ViewConfig()
) -> np.ndarray:
    """``T_world_camera`` ``(4, 4)`` on a ring around ``target`` (3,), looking at it."""
    target = np.asarray(target, dtype=np.float64)
    r = rng.uniform(*config.distance)
    el = np.deg2rad(rng.uniform(*config.elevation_deg))
    az = rng.uniform(0.0, 2.0 * np.pi)
    pos = target + r * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    look = target + rng.normal(0.0, config.look_jitter, 3)
    return look_at(pos, look)


def render_object_cloud(
    visual_world: trimesh.Trimesh,
    T_world_camera: np.ndarray,
    rng: np.random.Generator,
    config: ViewConfig = ViewConfig(),
) -> np.ndarray:
    """The object's partial-view cloud ``(N, 3)`` in the world from one simulated D455 frame.

    The object mesh (already in the world) is rendered on a table box whose top is z = 0; the
    valid depth pixels labelled as the object are back-projected.

    Raises:
        PerceptionError: fewer than ``config.min_points`` object points are visible.
    """
    return render_view_clouds(visual_world, T_world_camera, rng, config)[0]


def render_view_clouds(
    visual_world: trimesh.Trimesh,
    T_world_camera: np.ndarray,
    rng: np.random.Generator,
    config: ViewConfig = ViewConfig(),
    others_world: Sequence[trimesh.Trimesh] = (),
) -> tuple[np.ndarray, np.ndarray]:
    """The object's and its neighbours' partial-view clouds from one simulated D455 frame.

    As :func:`render_object_cloud`, with ``others_world`` (neighbour meshes in the world)
    rendered too: they hide the object where they stand in front of it.

    Returns:
        ``(N, 3)`` the object's points (at most ``config.max_points``), ``(M, 3)`` the
        neighbours' (at most ``config.max_points``; empty without neighbours).
    Raises:
        PerceptionError: fewer than ``config.min_points`` object points are visible.
    """
    sx, sy = config.table_size
    centre = np.asarray(visual_world.bounds).mean(axis=0)
    table = trimesh.creation.box((sx, sy, 0.04))
    table.apply_translation((centre[0], centre[1], -0.02))
    meshes = [SceneMesh(table, 0, (0.55, 0.45, 0.35)), SceneMesh(visual_world, 1, (0.8, 0.3, 0.2))]
    meshes += [SceneMesh(m, 2, (0.3, 0.5, 0.7)) for m in others_world]
    frame = render_depth(meshes, T_world_camera, config.camera, rng)
    K = config.camera.intrinsics()
    T = np.asarray(T_world_camera, dtype=np.float64)

    def points(label: int) -> np.ndarray:
        v, u = np.nonzero((frame.labels == label) & (frame.depth > 0))
        z = frame.depth[v, u].astype(np.float64) * K.depth_scale
        p_cam = np.stack([(u - K.cx) / K.fx * z, (v - K.cy) / K.fy * z, z], axis=1)
        return p_cam @ T[:3, :3].T + T[:3, 3]

    pts = points(1)
    if len(pts) < config.min_points:
        raise PerceptionError(
            f"only {len(pts)} object pixels visible from this camera (need {config.min_points})"
        )
    if len(pts) > config.max_points:
        pts = pts[rng.choice(len(pts), config.max_points, replace=False)]
    other = points(2) if others_world else np.zeros((0, 3))
    if len(other) > config.max_points:
        other = other[rng.choice(len(other), config.max_points, replace=False)]
    return pts, other


# --------------------------------------------------------------------------------------------
# Candidates
# --------------------------------------------------------------------------------------------


def _frame_from_axes(a: np.ndarray, b_hint: np.ndarray) -> np.ndarray:
    """Rotation ``(3, 3)`` with z = ``a`` and x = ``b_hint`` made orthogonal to ``a``."""
    z = a / np.linalg.norm(a)
    x = b_hint - np.dot(b_hint, z) * z
    n = np.linalg.norm(x)
    if n < 1e-6:
        x = np.cross(z, [1.0, 0.0, 0.0])
        if np.linalg.norm(x) < 1e-6:
            x = np.cross(z, [0.0, 1.0, 0.0])
        n = np.linalg.norm(x)
    x = x / n
    return np.stack([x, np.cross(z, x), z], axis=1)


def _roll(R: np.ndarray, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return R @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _preshape(rng: np.random.Generator) -> float:
    u = rng.random()
    if u < 0.5:
        return float(rng.uniform(0.0, 0.3))
    if u < 0.8:
        return float(rng.uniform(0.0, np.pi / 2))
    return float(rng.uniform(1.25, np.pi / 2))


def sample_candidates(
    points_world: np.ndarray,
    n: int,
    rng: np.random.Generator,
    config: CandidateConfig = CandidateConfig(),
    table_height: float = 0.0,
) -> GraspCandidates:
    """Sample ``n`` grasp candidates aimed at a partial-view cloud ``(N, 3)`` (world frame).

    Top approaches aim at the highest cloud point near a target in the footprint, side
    approaches at the first cloud point along a horizontal-ish line through the footprint centre.
    Palm orientations come from the approach direction and a roll (aligned with the footprint's
    narrow axis or horizontal, or uniform); offsets along and across the approach make a mix of
    successes and failures.
    """
    P = np.asarray(points_world, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3 or len(P) < 3:
        raise PerceptionError("a grasp candidate needs an object cloud of at least 3 points")
    c = config
    xy = P[:, :2]
    centre_xy = 0.5 * (xy.min(axis=0) + xy.max(axis=0))
    _, evecs = np.linalg.eigh(np.cov((xy - xy.mean(axis=0)).T) + 1e-12 * np.eye(2))
    minor = np.array([evecs[0, 0], evecs[1, 0], 0.0])  # smallest-variance footprint axis
    major = np.array([evecs[0, 1], evecs[1, 1], 0.0])
    top_z = float(np.percentile(P[:, 2], 99.0)) - table_height
    up = np.array([0.0, 0.0, 1.0])

    Ts = np.zeros((n, 4, 4))
    pre = np.zeros(n)
    kinds = np.zeros(n, dtype=np.int64)
    aims = np.zeros((n, 3))
    p_top = c.p_top_low if top_z < c.low_object_height else c.p_top
    for i in range(n):
        safe = rng.random() < c.p_table_safe
        if rng.random() < p_top:
            kinds[i] = KIND_TOP
            target = centre_xy + rng.normal(0.0, 0.01, 2)
            d_xy = np.linalg.norm(xy - target, axis=1)
            near = d_xy < 0.02
            aim = (
                P[np.argmax(np.where(near, P[:, 2], -np.inf))] if near.any() else P[np.argmin(d_xy)]
            )
            tilt = rng.uniform(0.0, c.max_top_tilt)
            tdir = rng.uniform(0.0, 2 * np.pi)
            a = np.array([np.sin(tilt) * np.cos(tdir), np.sin(tilt) * np.sin(tdir), -np.cos(tilt)])
            if rng.random() < c.p_aligned_roll:
                hint = minor * rng.choice([-1.0, 1.0])
                R = _roll(_frame_from_axes(a, hint), rng.normal(0.0, c.roll_noise))
            else:
                R = _roll(_frame_from_axes(a, major), rng.uniform(0.0, 2 * np.pi))
        else:
            kinds[i] = KIND_SIDE
            u = rng.random()
            if u < 0.65:
                # along the footprint's long axis (the fingers close across the narrow one) or,
                # less often, along the narrow axis
                az_dir = (major if u < 0.5 else minor) * rng.choice([-1.0, 1.0])
                az = np.arctan2(az_dir[1], az_dir[0]) + rng.normal(0.0, np.deg2rad(10.0))
            else:
                az = rng.uniform(0.0, 2 * np.pi)
            tilt = rng.uniform(0.0, c.max_side_tilt)
            a = np.array([np.cos(tilt) * np.cos(az), np.cos(tilt) * np.sin(az), -np.sin(tilt)])
            h = table_height + top_z * rng.uniform(*c.side_height)
            if safe:
                h = max(h, table_height + c.side_min_height)
            origin = np.array([centre_xy[0], centre_xy[1], h])
            rel = P - origin
            along = rel @ a
            perp = np.linalg.norm(rel - along[:, None] * a, axis=1)
            on_line = perp < c.aim_radius
            if on_line.any():
                aim = P[np.argmin(np.where(on_line, along, np.inf))]
            else:
                aim = P[np.argmin(perp)]
            horiz = np.cross(up, a)
            if rng.random() < c.p_aligned_roll:
                R = _roll(_frame_from_axes(a, horiz), rng.normal(0.0, c.roll_noise))
            else:
                R = _roll(_frame_from_axes(a, horiz), rng.uniform(0.0, 2 * np.pi))
        a = R[:, 2]
        p = aim - a * rng.uniform(*c.standoff)
        # lateral offset across the approach
        if rng.random() < c.p_far:
            ang = rng.uniform(0.0, 2 * np.pi)
            off = rng.uniform(*c.far_offset) * (np.cos(ang) * R[:, 0] + np.sin(ang) * R[:, 1])
        else:
            off = rng.normal(0.0, c.lateral_std, 2) @ R[:, :2].T
        p = p + off
        if safe and kinds[i] == KIND_TOP:
            # keep the open fingertips off the table: palm height along the approach
            # (the finger roots sit up to ~0.06 m off the palm axis: tilt lowers one side)
            reach = c.finger_reach * abs(a[2]) + 0.06 * np.hypot(a[0], a[1]) + c.table_margin
            p[2] = max(p[2], table_height + reach)
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = p
        Ts[i] = T
        pre[i] = _preshape(rng)
        aims[i] = aim
    return GraspCandidates(T_world_palm=Ts, preshape=pre, kind=kinds, aim_world=aims)
