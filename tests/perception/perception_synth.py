"""Synthetic depth captures for the perception tests: a ray-cast table with boxes on it.

Not a test module (no ``test_`` prefix); imported by the perception tests.
"""

from __future__ import annotations

import numpy as np

from app.types import CameraIntrinsics, Capture, SceneTask

INTRINSICS = CameraIntrinsics(width=320, height=240, fx=230.0, fy=230.0, cx=159.5, cy=119.5)


def look_at(position: np.ndarray, target: np.ndarray) -> np.ndarray:
    """``(4, 4)`` T_world_camera of an optical-frame camera (x right, y down, z forward)."""
    position = np.asarray(position, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - position
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, position
    return T


def render_depth(
    T_world_camera: np.ndarray,
    boxes: list[tuple[tuple[float, float, float], tuple[float, float, float]]],
    table_z: float | None = 0.0,
    table_xy: tuple[tuple[float, float], tuple[float, float]] = ((0.0, 1.4), (-0.9, 0.9)),
    walls_x: float | None = None,
    intrinsics: CameraIntrinsics = INTRINSICS,
    noise: float = 0.001,
    seed: int = 0,
) -> np.ndarray:
    """Ray-cast a depth image ``(H, W)`` uint16 mm of a table (a horizontal rectangle at
    ``table_z``), axis-aligned boxes ``(min xyz, max xyz)`` and optionally a vertical wall at
    world ``x = walls_x``; Gaussian depth noise of ``noise`` metres; misses are 0 (invalid)."""
    K = intrinsics
    u, v = np.meshgrid(np.arange(K.width), np.arange(K.height))
    d_cam = np.stack(
        [(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u, dtype=np.float64)], axis=-1
    ).reshape(-1, 3)
    R, o = T_world_camera[:3, :3], T_world_camera[:3, 3]
    d = d_cam @ R.T  # world ray directions, scaled so that t = camera z
    t_best = np.full(len(d), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        if table_z is not None:
            t = (table_z - o[2]) / d[:, 2]
            p = o + t[:, None] * d
            (x0, x1), (y0, y1) = table_xy
            hit = (t > 0) & (p[:, 0] >= x0) & (p[:, 0] <= x1) & (p[:, 1] >= y0) & (p[:, 1] <= y1)
            t_best = np.where(hit, np.minimum(t_best, t), t_best)
        if walls_x is not None:
            t = (walls_x - o[0]) / d[:, 0]
            t_best = np.where(t > 0, np.minimum(t_best, t), t_best)
        for bmin, bmax in boxes:
            t1 = (np.asarray(bmin) - o) / d
            t2 = (np.asarray(bmax) - o) / d
            tnear = np.nanmax(np.minimum(t1, t2), axis=1)
            tfar = np.nanmin(np.maximum(t1, t2), axis=1)
            hit = (tfar >= tnear) & (tnear > 0)
            t_best = np.where(hit, np.minimum(t_best, tnear), t_best)
    rng = np.random.default_rng(seed)
    z = t_best + rng.normal(0.0, noise, size=t_best.shape)
    depth = np.where(np.isfinite(t_best), np.round(z * 1000.0), 0.0)
    return np.clip(depth, 0, 65535).astype(np.uint16).reshape(K.height, K.width)


CAMERA = look_at(np.array([1.3, 0.0, 0.75]), np.array([0.6, 0.0, 0.0]))
BOX_A = ((0.52, -0.18, 0.0), (0.60, -0.10, 0.12))  # 8 x 8 x 12 cm
BOX_B = ((0.60, 0.10, 0.0), (0.66, 0.26, 0.20))  # 6 x 16 x 20 cm


def box_capture(
    boxes=(BOX_A, BOX_B),
    table_z: float = 0.0,
    T_world_camera: np.ndarray | None = None,
    task: SceneTask | None = None,
    **render_kwargs,
) -> Capture:
    """A capture of boxes standing on a table at height ``table_z`` (boxes given for z=0)."""
    lifted = [
        ((b0[0], b0[1], b0[2] + table_z), (b1[0], b1[1], b1[2] + table_z)) for b0, b1 in boxes
    ]
    T = CAMERA.copy() if T_world_camera is None else T_world_camera
    if T_world_camera is None:
        T[2, 3] += table_z
    depth = render_depth(T, lifted, table_z=table_z, **render_kwargs)
    return Capture(depth=depth, intrinsics=INTRINSICS, T_world_camera=T, name="boxes", task=task)
