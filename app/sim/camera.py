"""Simulated Intel RealSense D455 depth camera: open3d raycasting plus a stereo noise model.

The depth image is taken from the left imager (the depth origin of a D4xx), in the OpenCV optical
frame (x right, y down, z forward). Effects modelled, all seeded:

* depth noise from sub-pixel disparity noise: ``Z = f B / (f B / Z_true + n)``,
  ``n ~ N(0, disparity_noise_px)``, so ``RMS(Z) ~ Z^2 * disparity_noise_px / (f B)``
  (about 2 mm at 1 m and 8 mm at 2 m with the defaults);
* the invalid band at the left image edge: a pixel whose point falls outside the right imager's
  view (``u - f B / Z < 0``) has no stereo match;
* stereo shadows: a point hidden from the right imager by a nearer surface has no match;
* flying pixels at depth edges: a pixel whose small neighbourhood spans a large depth jump is
  dropped;
* a few random dropouts; depth outside ``[min_depth, max_depth]`` is invalid (0).

The colour image is registered to the depth image (same intrinsics), Lambertian-shaded from the
surface normals with a base colour per mesh.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import open3d as o3d
import trimesh
from scipy import ndimage

from app.errors import InputError
from app.types import CameraIntrinsics

__all__ = [
    "D455Config",
    "RenderedFrame",
    "SceneMesh",
    "look_at",
    "render_depth",
]


@dataclass(frozen=True)
class D455Config:
    """Intrinsics and noise model of the simulated D455 (defaults: the 848x480 depth mode).

    ``fx``/``fy`` default to ``0.5 * width`` (424 px at 848 px wide, per DESIGN.md) and
    ``cx``/``cy`` to the image centre ``((width - 1) / 2, (height - 1) / 2)``.
    """

    width: int = 848
    height: int = 480
    fx: float | None = None
    fy: float | None = None
    cx: float | None = None
    cy: float | None = None
    baseline_m: float = 0.095
    depth_scale: float = 0.001
    min_depth_m: float = 0.4
    max_depth_m: float = 6.0
    disparity_noise_px: float = 0.08
    edge_window_px: int = 3
    edge_jump_rel: float = 0.03
    dropout_fraction: float = 0.002
    stereo_shadow: bool = True
    color_noise: float = 2.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise InputError("camera.width", "image width and height must be positive")
        if self.baseline_m <= 0:
            raise InputError("camera.baseline_m", "baseline must be positive")
        if not 0 < self.min_depth_m < self.max_depth_m:
            raise InputError("camera.min_depth_m", "need 0 < min_depth_m < max_depth_m")

    def intrinsics(self) -> CameraIntrinsics:
        """The pinhole intrinsics of the depth (and registered colour) image."""
        fx = 0.5 * self.width if self.fx is None else float(self.fx)
        fy = fx if self.fy is None else float(self.fy)
        cx = (self.width - 1) / 2.0 if self.cx is None else float(self.cx)
        cy = (self.height - 1) / 2.0 if self.cy is None else float(self.cy)
        return CameraIntrinsics(self.width, self.height, fx, fy, cx, cy, self.depth_scale)

    def depth_rms_m(self, z_m: float | np.ndarray) -> float | np.ndarray:
        """Model depth RMS (m) at depth ``z_m``: ``z^2 * disparity_noise_px / (fx * B)``."""
        fx = self.intrinsics().fx
        return np.asarray(z_m) ** 2 * self.disparity_noise_px / (fx * self.baseline_m)


@dataclass(frozen=True)
class SceneMesh:
    """One mesh in world coordinates to render.

    ``label`` is written to the label image (0 = background/table, i.e. not an object);
    ``color`` is the RGB base colour in [0, 1].
    """

    mesh: trimesh.Trimesh
    label: int = 0
    color: tuple[float, float, float] = (0.6, 0.6, 0.6)


class RenderedFrame(NamedTuple):
    """One simulated frame.

    Attributes:
        depth: ``(H, W)`` uint16 depth in units of ``depth_scale`` (mm by default), 0 = invalid.
        labels: ``(H, W)`` uint16 label of the surface seen at each pixel (ground truth, not
            masked by depth dropouts), 0 = none.
        color: ``(H, W, 3)`` uint8 RGB registered to ``depth``.
    """

    depth: np.ndarray
    labels: np.ndarray
    color: np.ndarray


def look_at(
    position: Sequence[float], target: Sequence[float], up: Sequence[float] = (0.0, 0.0, 1.0)
) -> np.ndarray:
    """Camera pose ``T_world_camera`` ``(4, 4)`` at ``position`` looking at ``target``.

    Optical frame: z toward the target, x right, y down (image rows grow toward world ``-up``).
    """
    p = np.asarray(position, dtype=np.float64).reshape(3)
    z = np.asarray(target, dtype=np.float64).reshape(3) - p
    n = np.linalg.norm(z)
    if n < 1e-9:
        raise InputError("camera.look_at", "look_at must differ from the camera position")
    z /= n
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    nx = np.linalg.norm(x)
    if nx < 1e-6:
        raise InputError(
            "camera.look_at", "the camera must not look straight up or down; tilt it a little"
        )
    x /= nx
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, p
    return T


@functools.lru_cache(maxsize=4)
def _pixel_rays_camera(K: CameraIntrinsics) -> np.ndarray:
    """``(H, W, 3)`` ray directions in the camera frame with unit z (so ray t = depth Z).

    Cached per intrinsics; the returned array is read-only.
    """
    u = (np.arange(K.width, dtype=np.float64) - K.cx) / K.fx
    v = (np.arange(K.height, dtype=np.float64) - K.cy) / K.fy
    d = np.empty((K.height, K.width, 3), dtype=np.float32)
    d[..., 0] = u[None, :]
    d[..., 1] = v[:, None]
    d[..., 2] = 1.0
    d.flags.writeable = False
    return d


def _build_scene(meshes: Sequence[SceneMesh]) -> o3d.t.geometry.RaycastingScene:
    scene = o3d.t.geometry.RaycastingScene()
    for m in meshes:
        scene.add_triangles(
            o3d.core.Tensor(np.ascontiguousarray(m.mesh.vertices, dtype=np.float32)),
            o3d.core.Tensor(np.ascontiguousarray(m.mesh.faces, dtype=np.uint32)),
        )
    return scene


def render_depth(
    meshes_world: Sequence[SceneMesh],
    T_world_camera: np.ndarray,
    config: D455Config = D455Config(),
    rng: np.random.Generator | None = None,
) -> RenderedFrame:
    """Render depth, labels and colour of ``meshes_world`` seen from ``T_world_camera``.

    Args:
        meshes_world: meshes already posed in the world frame.
        T_world_camera: ``(4, 4)`` camera (left imager, optical frame) pose in the world.
        config: intrinsics and noise model.
        rng: noise source; ``np.random.default_rng(config.seed)`` when None.

    Returns:
        :class:`RenderedFrame`: depth uint16 ``(H, W)``, labels uint16 ``(H, W)``,
        color uint8 ``(H, W, 3)``.
    """
    rng = np.random.default_rng(config.seed) if rng is None else rng
    K = config.intrinsics()
    T = np.asarray(T_world_camera, dtype=np.float64)
    R, p = T[:3, :3], T[:3, 3]
    H, W = K.height, K.width

    dirs_world = _pixel_rays_camera(K) @ R.T.astype(np.float32)  # (H, W, 3)
    rays = np.empty((H, W, 6), dtype=np.float32)
    rays[..., :3] = p
    rays[..., 3:] = dirs_world

    scene = _build_scene(meshes_world)
    hit = scene.cast_rays(o3d.core.Tensor(rays))
    z_true = hit["t_hit"].numpy()  # float32 (H, W): ray t with unit camera-z = depth Z
    hit_mask = np.isfinite(z_true)

    # Labels and base colours per geometry (index n_geom = nothing hit).
    n_geom = len(meshes_world)
    label_of = np.array([m.label for m in meshes_world] + [0], dtype=np.uint16)
    color_of = np.array([m.color for m in meshes_world] + [(0.0, 0.0, 0.0)], dtype=np.float32)
    geom = hit["geometry_ids"].numpy()
    gidx = np.where(hit_mask, np.minimum(geom, n_geom), n_geom).astype(np.intp)
    labels = label_of[gidx]

    # ---- depth -------------------------------------------------------------------------
    fB = np.float32(K.fx * config.baseline_m)
    z_far = np.where(hit_mask, z_true, np.float32(2.0 * config.max_depth_m))
    valid = hit_mask.copy()

    # Left-edge invalid band: the point must project inside the right imager (u - fB/Z >= 0).
    u = np.arange(W, dtype=np.float32)[None, :]
    valid &= u * z_far >= fB

    # Stereo shadow: the point must be visible from the right imager (offset +B along camera x).
    if config.stereo_shadow and valid.any():
        idx = np.flatnonzero(valid)
        pts = p.astype(np.float32) + dirs_world.reshape(-1, 3)[idx] * z_far.reshape(-1)[idx, None]
        right = (p + R[:, 0] * config.baseline_m).astype(np.float32)
        srays = np.concatenate([pts, right - pts], axis=1)
        occluded = scene.test_occlusions(o3d.core.Tensor(srays), tnear=1e-3, tfar=1.0).numpy()
        valid.reshape(-1)[idx[occluded.astype(bool)]] = False

    # Flying pixels: drop where the local depth range is a large fraction of the depth.
    w = max(int(config.edge_window_px), 1)
    if w > 1:
        zmax = ndimage.maximum_filter(z_far, size=w, mode="nearest")
        zmin = ndimage.minimum_filter(z_far, size=w, mode="nearest")
        valid &= (zmax - zmin) <= np.float32(config.edge_jump_rel) * zmin

    # Random dropouts.
    if config.dropout_fraction > 0:
        valid &= rng.random((H, W), dtype=np.float32) >= config.dropout_fraction

    # Disparity noise on the valid pixels only.
    depth = np.zeros((H, W), dtype=np.uint16)
    vidx = np.flatnonzero(valid)
    noise = rng.standard_normal(vidx.size, dtype=np.float32) * np.float32(config.disparity_noise_px)
    disparity = fB / z_far.reshape(-1)[vidx] + noise
    ok = disparity > 0
    z_noisy = np.where(ok, fB / np.where(ok, disparity, 1.0), 0.0)
    ok &= (z_noisy >= config.min_depth_m) & (z_noisy <= config.max_depth_m)
    units = np.round(z_noisy / config.depth_scale)
    depth.reshape(-1)[vidx[ok]] = np.clip(units[ok], 0, np.iinfo(np.uint16).max).astype(np.uint16)

    # ---- colour ------------------------------------------------------------------------
    light = np.array([0.3, 0.2, 1.0]) - 0.5 * R[:, 2]  # from above, a little from the camera
    light = (light / np.linalg.norm(light)).astype(np.float32)
    # Library meshes are closed with outward normals, so every visible face faces the camera.
    nrm = hit["primitive_normals"].numpy()  # (H, W, 3) unit triangle normals, world frame
    shade = np.clip(nrm @ light, 0.0, 1.0) * np.float32(0.7 * 255.0) + np.float32(0.3 * 255.0)
    if config.color_noise > 0:  # sensor noise on the luminance, uniform with that std
        shade += (rng.random((H, W), dtype=np.float32) - np.float32(0.5)) * np.float32(
            config.color_noise * np.sqrt(12.0)
        )
    rgb = color_of[gidx] * shade[..., None]
    rgb[~hit_mask] = 40.0
    color = np.clip(rgb + 0.5, 0, 255).astype(np.uint8)
    return RenderedFrame(depth=depth, labels=labels, color=color)
