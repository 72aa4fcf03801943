"""Depth images to point clouds: back-projection, rigid transforms, voxel downsampling.

Pure numpy. Pixels are addressed by their *flat index* ``v * width + u`` into the depth image, so
a per-point pixel index maps any point back to masks and label images.
"""

from __future__ import annotations

import numpy as np

from app.errors import CaptureError
from app.types import CameraIntrinsics

__all__ = ["backproject", "transform_points", "validate_depth", "voxel_downsample"]


def validate_depth(depth: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Check a depth image against its intrinsics and return it as a 2-D numpy array.

    Raises:
        CaptureError: empty image, wrong rank, size different from the intrinsics, bad scale.
    """
    depth = np.asarray(depth)
    if depth.size == 0:
        raise CaptureError("the depth image is empty (0 pixels): check the capture's depth.png")
    if depth.ndim != 2:
        raise CaptureError(
            f"the depth image must be 2-D (H, W), got shape {depth.shape}: "
            "a colour or multi-channel image was given as depth?"
        )
    h, w = depth.shape
    if (w, h) != (intrinsics.width, intrinsics.height):
        raise CaptureError(
            f"the depth image is {w}x{h} (width x height) but the intrinsics are for "
            f"{intrinsics.width}x{intrinsics.height}: check width/height in camera.json or that "
            "the depth image is the one the intrinsics were recorded with"
        )
    if not np.isfinite(intrinsics.depth_scale) or intrinsics.depth_scale <= 0.0:
        raise CaptureError(
            f"depth_scale must be a positive number of metres per depth unit, got "
            f"{intrinsics.depth_scale}: use 0.001 for millimetre depth images"
        )
    if intrinsics.fx <= 0.0 or intrinsics.fy <= 0.0:
        raise CaptureError(
            f"focal lengths must be positive, got fx={intrinsics.fx}, fy={intrinsics.fy}: "
            "check camera.json"
        )
    return depth


def backproject(
    depth: np.ndarray, intrinsics: CameraIntrinsics, max_range: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Back-project the valid pixels of a depth image into the camera (optical) frame.

    Args:
        depth: ``(H, W)`` depth in units of ``intrinsics.depth_scale``; 0, negative or non-finite
            values are invalid.
        intrinsics: pinhole intrinsics matching ``depth``.
        max_range: drop points farther than this along the optical axis (metres), if given.

    Returns:
        ``(points_camera (N, 3) float64, pixels (N,) int64)``: the points, x right, y down,
        z forward, and the flat pixel index ``v * W + u`` of each.

    Raises:
        CaptureError: the image does not match the intrinsics, or no pixel is valid.
    """
    depth = validate_depth(depth, intrinsics)
    h, w = depth.shape
    z = depth.astype(np.float64).ravel() * intrinsics.depth_scale
    valid = np.isfinite(z) & (z > 0.0)
    if max_range is not None:
        valid &= z <= max_range
    pixels = np.flatnonzero(valid)
    if pixels.size == 0:
        raise CaptureError(
            f"the depth image ({w}x{h}) has no valid pixel (every value is 0 or invalid): "
            "check that the camera saw something within its range and that depth.png is the "
            "depth stream, not an empty frame"
        )
    z = z[pixels]
    u = (pixels % w).astype(np.float64)
    v = (pixels // w).astype(np.float64)
    x = (u - intrinsics.cx) / intrinsics.fx * z
    y = (v - intrinsics.cy) / intrinsics.fy * z
    return np.stack([x, y, z], axis=1), pixels


def transform_points(T_to_from: np.ndarray, points_from: np.ndarray) -> np.ndarray:
    """Apply a ``(4, 4)`` rigid transform to points ``(N, 3)``; returns ``(N, 3)``."""
    T = np.asarray(T_to_from, dtype=np.float64)
    return np.einsum("ij,kj->ik", points_from, T[:3, :3]) + T[:3, 3]


def voxel_downsample(points: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """Average the points falling into each cube of side ``voxel`` (metres).

    Args:
        points: ``(N, 3)``.
        voxel: voxel side in metres, > 0.

    Returns:
        ``(centroids (M, 3), inverse (N,))``: one mean point per occupied voxel, in a deterministic
        (sorted-key) order, and for each input point the index of its voxel.
    """
    points = np.asarray(points, dtype=np.float64)
    if len(points) == 0:
        return np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
    if voxel <= 0.0:
        raise ValueError(f"voxel must be > 0, got {voxel}")
    ijk = np.floor((points - points.min(axis=0)) / voxel).astype(np.int64)
    dims = ijk.max(axis=0) + 1
    keys = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    sums = np.zeros((len(counts), 3))
    for axis in range(3):
        sums[:, axis] = np.bincount(inverse, weights=points[:, axis], minlength=len(counts))
    return sums / counts[:, None], inverse
