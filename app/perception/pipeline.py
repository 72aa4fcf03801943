"""Capture -> world cloud -> table plane -> object clusters -> the pick cloud Z_O and the scene Z_E.

:func:`perceive` is the whole pipeline for a capture whose ``T_world_camera`` is known;
:func:`table_frame_from_capture` makes such a pose for a real capture that has none, from the
table plane seen in the camera frame.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from app.errors import CaptureError, InputError, PerceptionError
from app.perception.cloud import backproject, transform_points, voxel_downsample
from app.perception.cluster import attach_floating_clusters, euclidean_clusters
from app.perception.plane import PlaneFit, fit_plane_ransac, signed_distance
from app.types import Capture, PickSelector

__all__ = [
    "ObjectCloud",
    "PerceptionConfig",
    "PerceptionResult",
    "TablePlane",
    "perceive",
    "table_frame_from_capture",
]

_UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class PerceptionConfig:
    """Settings of :func:`perceive` (world frame, metres).

    Attributes:
        workspace_min, workspace_max: the workspace crop, world ``(x, y, z)``. With
            ``crop_relative_to_table`` the z limits are heights above the table plane (the
            defaults suit a table anywhere in z); otherwise they are absolute world z.
        crop_relative_to_table: see above. The table is then searched among the points inside the
            x/y crop at any height.
        voxel_size: voxel side for clustering and for downsampling ``Z_O``, ``Z_E`` and
            ``table_points``.
        plane_threshold: RANSAC inlier distance of the table plane.
        plane_iterations: RANSAC candidate planes.
        table_max_tilt_deg: the table normal must be within this angle of world +z.
        table_min_inliers, table_min_fraction: a table needs at least this many inlier points
            and this fraction of the workspace points.
        cluster_eps: DBSCAN neighbourhood radius between voxel centroids.
        cluster_min_points: DBSCAN core-point count, in voxels.
        support_height, attach_gap: a cluster whose lowest point is more than
            ``support_height`` above the table is joined to a lower cluster within
            ``attach_gap`` (the inside of a mug cut off by its invalid-depth rim).
        min_object_voxels: clusters with fewer voxels are not objects (they still go to Z_E).
        min_height: object points lie at least this far above the table plane.
        pick_point_tolerance: a pick point must be this close to some point of a cluster.
        downsample_outputs: voxel-downsample ``Z_O``, ``Z_E`` and ``table_points`` (object
            clouds in ``objects`` keep every point, with its pixel).
        max_range: points farther than this from the camera (along its axis) are ignored.
        seed: RANSAC seed.
    """

    workspace_min: tuple[float, float, float] = (0.1, -0.8, -0.05)
    workspace_max: tuple[float, float, float] = (1.3, 0.8, 0.6)
    crop_relative_to_table: bool = True
    voxel_size: float = 0.005
    plane_threshold: float = 0.005
    plane_iterations: int = 1000
    table_max_tilt_deg: float = 15.0
    table_min_inliers: int = 1000
    table_min_fraction: float = 0.1
    cluster_eps: float = 0.012
    cluster_min_points: int = 4
    support_height: float = 0.03
    attach_gap: float = 0.02
    min_object_voxels: int = 30
    min_height: float = 0.007
    pick_point_tolerance: float = 0.05
    downsample_outputs: bool = True
    max_range: float = 4.0
    seed: int = 0

    def __post_init__(self) -> None:
        for i, axis in enumerate("xyz"):
            if not self.workspace_min[i] < self.workspace_max[i]:
                raise InputError(
                    f"perception.workspace_min[{i}]",
                    f"workspace {axis} min {self.workspace_min[i]} must be below max "
                    f"{self.workspace_max[i]}",
                )
        positive = {
            "voxel_size": self.voxel_size,
            "plane_threshold": self.plane_threshold,
            "cluster_eps": self.cluster_eps,
            "support_height": self.support_height,
            "pick_point_tolerance": self.pick_point_tolerance,
            "max_range": self.max_range,
        }
        for name, value in positive.items():
            if not value > 0.0:
                raise InputError(f"perception.{name}", f"must be > 0, got {value}")
        if self.plane_iterations < 1:
            raise InputError("perception.plane_iterations", "must be >= 1")
        if not 0.0 < self.table_max_tilt_deg <= 90.0:
            raise InputError("perception.table_max_tilt_deg", "must be in (0, 90] degrees")


@dataclass
class TablePlane:
    """The table plane in the world frame.

    Attributes:
        height: world z of the plane at the workspace centre (x, y).
        normal: ``(3,)`` unit normal pointing up (away from the table, toward the camera).
        coefficients: ``(4,)`` ``[a, b, c, d]``: ``normal . p + d = 0``.
        inlier_rms: RMS distance of the inliers to the plane (metres).
        n_inliers: number of inlier points (full resolution).
    """

    height: float
    normal: np.ndarray
    coefficients: np.ndarray
    inlier_rms: float
    n_inliers: int

    def height_of(self, points: np.ndarray) -> np.ndarray:
        """Signed heights ``(N,)`` of world points ``(N, 3)`` above the plane."""
        return signed_distance(self.coefficients, points)


@dataclass
class ObjectCloud:
    """One cluster of observed points above the table.

    Attributes:
        index: position in :attr:`PerceptionResult.objects` (clusters sorted by size, largest 0).
        points: ``(N, 3)`` world points, one per depth pixel.
        colors: ``(N, 3)`` uint8 RGB of those pixels, or None without a colour image.
        centroid: ``(3,)`` mean of ``points``.
        extent: ``(3,)`` axis-aligned size in the world (max - min per axis).
        n_points: N.
        pixels: ``(N,)`` flat pixel indices ``v * W + u`` into the depth image.
    """

    index: int
    points: np.ndarray
    colors: np.ndarray | None
    centroid: np.ndarray
    extent: np.ndarray
    n_points: int
    pixels: np.ndarray


@dataclass
class PerceptionResult:
    """What perception made of a capture.

    Attributes:
        table: the table plane.
        objects: the object clusters, largest first.
        pick_index: index into ``objects`` of the object to move, or None without a task.
        Z_O: ``(N, 3)`` world cloud of the pick object (voxel-downsampled unless configured
            otherwise); empty ``(0, 3)`` without a task.
        Z_E: ``(M, 3)`` world cloud of everything else observed above the table (every other
            cluster, tiny ones included; DBSCAN noise and the table excluded).
        table_points: ``(K, 3)`` world points of the table plane's inliers.
        timings: seconds per stage (``backproject``, ``table``, ``cluster``, ``select``,
            ``total``).
        n_valid_points: depth pixels with a valid depth.
        n_workspace_points: of those, inside the workspace crop.
    """

    table: TablePlane
    objects: list[ObjectCloud]
    pick_index: int | None
    Z_O: np.ndarray
    Z_E: np.ndarray
    table_points: np.ndarray
    timings: dict[str, float] = field(default_factory=dict)
    n_valid_points: int = 0
    n_workspace_points: int = 0

    @property
    def pick(self) -> ObjectCloud | None:
        """The pick object's cluster, or None."""
        return None if self.pick_index is None else self.objects[self.pick_index]


# --------------------------------------------------------------------------------------------
# Pipeline
# --------------------------------------------------------------------------------------------


def _check_pose(T: np.ndarray) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise CaptureError(
            f"T_world_camera must be a finite 4x4 matrix, got shape {T.shape}: check camera.json"
        )
    R = T[:3, :3]
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if err > 1e-4 or np.linalg.det(R) < 0.0:
        raise CaptureError(
            "T_world_camera's rotation is not a proper rotation matrix (orthonormal, det +1): "
            f"|R^T R - I| = {err:.3g}, det = {float(np.linalg.det(R)):.6g}; check camera.json"
        )
    return T


def _check_color(capture: Capture) -> np.ndarray | None:
    if capture.color is None:
        return None
    color = np.asarray(capture.color)
    h, w = np.asarray(capture.depth).shape[:2]
    if color.shape != (h, w, 3):
        raise CaptureError(
            f"the colour image has shape {color.shape} but the depth image is {w}x{h}: colour "
            "must be (H, W, 3) RGB registered to the depth image"
        )
    return color.reshape(-1, 3)


def _down(points: np.ndarray, config: PerceptionConfig) -> np.ndarray:
    if not config.downsample_outputs or len(points) == 0:
        return points
    return voxel_downsample(points, config.voxel_size)[0]


def _find_table(
    points: np.ndarray, config: PerceptionConfig, where: str, up: np.ndarray | None
) -> PlaneFit:
    """RANSAC the table and check it has support; raises PerceptionError otherwise."""
    max_tilt = math.radians(config.table_max_tilt_deg) if up is not None else None
    fit = fit_plane_ransac(
        points,
        config.plane_threshold,
        config.plane_iterations,
        config.seed,
        up=up,
        max_tilt=max_tilt,
        viewpoint=np.zeros(3) if up is None else None,
    )
    needed = max(config.table_min_inliers, math.ceil(config.table_min_fraction * len(points)))
    if not fit.found or fit.n_inliers < needed:
        got = f"the best plane has {fit.n_inliers} inliers" if fit.found else "no plane found"
        tilted = ""
        if fit.best_tilt_rejected is not None:
            tilted = (
                f"; the largest plane seen is tilted {math.degrees(fit.best_tilt_rejected):.0f} "
                f"deg from world z (limit {config.table_max_tilt_deg:g} deg): check "
                "T_world_camera (is world z up?)"
            )
        raise PerceptionError(
            f"no table found in {where}: a table needs a plane with at least {needed} points "
            f"within {config.plane_threshold * 1000:.0f} mm, {got} among {len(points)} points"
            f"{tilted}. Check that the table is in view and inside the workspace crop."
        )
    return fit


def _select_pick(
    pick: PickSelector, objects: list[ObjectCloud], config: PerceptionConfig, shape: tuple
) -> int:
    h, w = shape
    if pick.mask is not None:
        mask = np.asarray(pick.mask)
        if mask.shape != (h, w):
            raise InputError(
                "pick.mask",
                f"the pick mask is {mask.shape[::-1] if mask.ndim == 2 else mask.shape} but the "
                f"depth image is {w}x{h}: the mask must be a (H, W) image of the same capture",
            )
        flat = mask.astype(bool).ravel()
        if not flat.any():
            raise InputError("pick.mask", "the pick mask is empty: mark the object's pixels")
        hits = np.array([int(flat[o.pixels].sum()) for o in objects])
        if hits.max() == 0:
            raise PerceptionError(
                f"the pick mask ({int(flat.sum())} pixels) covers none of the "
                f"{len(objects)} object(s) seen above the table: check that the mask belongs "
                "to this capture and marks an object, not the table or invalid-depth pixels"
            )
        return int(np.argmax(hits))
    if pick.point is not None:
        point = np.asarray(pick.point, dtype=np.float64)
        if point.shape != (3,) or not np.all(np.isfinite(point)):
            raise InputError("pick.point", f"must be a finite world point [x, y, z], got {point}")
        dists = np.array([np.linalg.norm(o.points - point, axis=1).min() for o in objects])
        best = int(np.argmin(dists))
        if dists[best] > config.pick_point_tolerance:
            c = objects[best].centroid
            raise PerceptionError(
                f"nothing observed at the pick point ({point[0]:.3f}, {point[1]:.3f}, "
                f"{point[2]:.3f}) m: the nearest object (#{best}, centroid ({c[0]:.3f}, "
                f"{c[1]:.3f}, {c[2]:.3f})) is {dists[best]:.3f} m away, more than "
                f"{config.pick_point_tolerance:.3f} m. Check that the point is in the world "
                "(robot base) frame and on an object."
            )
        return best
    if pick.region is not None:
        (x0, y0), (x1, y1) = pick.region
        inside = [
            o.index for o in objects if x0 <= o.centroid[0] <= x1 and y0 <= o.centroid[1] <= y1
        ]
        if not inside:
            seen = ", ".join(f"({o.centroid[0]:.2f}, {o.centroid[1]:.2f})" for o in objects[:8])
            raise PerceptionError(
                f"no object's centroid lies in the pick region x {x0:.3f}..{x1:.3f}, "
                f"y {y0:.3f}..{y1:.3f} m; objects seen at (x, y) {seen}. Move the region over "
                "the object to pick."
            )
        centre = np.array([(x0 + x1) / 2.0, (y0 + y1) / 2.0])
        return min(inside, key=lambda i: float(np.linalg.norm(objects[i].centroid[:2] - centre)))
    raise InputError("pick", "the pick selector sets none of mask, point, region")


def perceive(capture: Capture, config: PerceptionConfig | None = None) -> PerceptionResult:
    """Run perception on a capture with a known ``T_world_camera``.

    Steps: valid depth pixels -> camera points -> world points (each keeping its pixel);
    crop to the workspace; RANSAC the table (normal within ``table_max_tilt_deg`` of world z);
    keep points ``min_height`` above it; Euclidean clustering (DBSCAN on voxels); clusters of at
    least ``min_object_voxels`` voxels become objects; select the pick object from
    ``capture.task.pick``.

    Raises:
        CaptureError: empty / all-invalid depth, image size not matching the intrinsics, bad pose.
        PerceptionError: no point in the workspace, no table, no object above the table, nothing
            at the pick point / region, pick mask on no object.
        InputError: malformed pick selector (mask size).
    """
    config = config or PerceptionConfig()
    t_start = time.perf_counter()
    timings: dict[str, float] = {}

    T_world_camera = _check_pose(capture.T_world_camera)
    points_camera, pixels = backproject(capture.depth, capture.intrinsics, config.max_range)
    colors_flat = _check_color(capture)
    points = transform_points(T_world_camera, points_camera)
    n_valid = len(points)
    lo = np.asarray(config.workspace_min, dtype=np.float64)
    hi = np.asarray(config.workspace_max, dtype=np.float64)
    keep = np.all((points[:, :2] >= lo[:2]) & (points[:, :2] <= hi[:2]), axis=1)
    if not config.crop_relative_to_table:
        keep &= (points[:, 2] >= lo[2]) & (points[:, 2] <= hi[2])
    points, pixels = points[keep], pixels[keep]
    t1 = time.perf_counter()
    timings["backproject"] = t1 - t_start
    if len(points) == 0:
        raise PerceptionError(
            f"none of the {n_valid} valid depth points lies inside the workspace crop "
            f"{tuple(lo)}..{tuple(hi)} m: check T_world_camera (camera pose in the robot base "
            "frame) and PerceptionConfig.workspace_min/max"
        )

    fit = _find_table(points, config, "the workspace", up=_UP)
    coeffs = fit.coefficients
    cx, cy = (lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0
    table = TablePlane(
        height=float(-(coeffs[0] * cx + coeffs[1] * cy + coeffs[3]) / coeffs[2]),
        normal=coeffs[:3].copy(),
        coefficients=coeffs.copy(),
        inlier_rms=fit.inlier_rms,
        n_inliers=fit.n_inliers,
    )
    heights = signed_distance(coeffs, points)
    above = heights >= config.min_height
    if config.crop_relative_to_table:
        above &= heights <= hi[2]
    t2 = time.perf_counter()
    timings["table"] = t2 - t1

    obj_points, obj_pixels = points[above], pixels[above]
    labels, sizes = euclidean_clusters(
        obj_points, config.voxel_size, config.cluster_eps, config.cluster_min_points
    )
    labels, sizes = attach_floating_clusters(
        obj_points,
        labels,
        heights[above],
        config.voxel_size,
        config.support_height,
        config.attach_gap,
    )
    n_objects = int(np.sum(sizes >= config.min_object_voxels))
    if n_objects == 0:
        raise PerceptionError(
            f"no object above the table: {len(obj_points)} points lie more than "
            f"{config.min_height * 1000:.0f} mm above it, and no cluster of them has "
            f"{config.min_object_voxels} voxels of {config.voxel_size * 1000:.0f} mm. Check that "
            "the object is in view, inside the workspace crop, and not hidden by invalid depth."
        )
    order = np.argsort(labels, kind="stable")
    bounds = np.searchsorted(labels[order], np.arange(n_objects + 1))
    objects: list[ObjectCloud] = []
    for k in range(n_objects):
        idx = order[bounds[k] : bounds[k + 1]]
        p = obj_points[idx]
        pix = obj_pixels[idx]
        objects.append(
            ObjectCloud(
                index=k,
                points=p,
                colors=None if colors_flat is None else colors_flat[pix],
                centroid=p.mean(axis=0),
                extent=p.max(axis=0) - p.min(axis=0),
                n_points=len(p),
                pixels=pix,
            )
        )
    t3 = time.perf_counter()
    timings["cluster"] = t3 - t2

    pick_index: int | None = None
    if capture.task is not None:
        pick_index = _select_pick(
            capture.task.pick, objects, config, np.asarray(capture.depth).shape
        )
    if pick_index is None:
        Z_O = np.zeros((0, 3))
        env = labels >= 0
    else:
        Z_O = _down(objects[pick_index].points, config)
        env = (labels >= 0) & (labels != pick_index)
    Z_E = _down(obj_points[env], config)
    table_points = _down(points[fit.inliers], config)
    t4 = time.perf_counter()
    timings["select"] = t4 - t3
    timings["total"] = t4 - t_start
    return PerceptionResult(
        table=table,
        objects=objects,
        pick_index=pick_index,
        Z_O=Z_O,
        Z_E=Z_E,
        table_points=table_points,
        timings=timings,
        n_valid_points=n_valid,
        n_workspace_points=len(points),
    )


def table_frame_from_capture(
    capture: Capture, object_distance: float = 0.6, config: PerceptionConfig | None = None
) -> np.ndarray:
    """Make a world frame for a capture without extrinsics, from the table seen in the camera.

    The largest plane of the cloud (RANSAC in the camera frame) is the table. World z is its
    normal, pointing toward the camera. The objects' position is the centroid of the largest
    cluster above the table, projected onto the plane; world x is the camera's viewing direction
    projected onto the plane; the world origin is on the plane ``object_distance`` metres before
    the objects along x (so the robot base is that far from them); y = z cross x.
    ``capture.T_world_camera`` is ignored.

    Returns:
        ``(4, 4)`` T_world_camera.

    Raises:
        CaptureError: empty / all-invalid depth, size mismatch.
        PerceptionError: no table plane, or nothing above it.
    """
    config = config or PerceptionConfig()
    if not object_distance >= 0.0:
        raise InputError("object_distance", f"must be >= 0 m, got {object_distance}")
    points, _ = backproject(capture.depth, capture.intrinsics, config.max_range)
    fit = _find_table(points, config, "the camera's view", up=None)
    n = fit.normal
    heights = signed_distance(fit.coefficients, points)
    hi = config.workspace_max[2] if config.crop_relative_to_table else np.inf
    above = points[(heights >= config.min_height) & (heights <= hi)]
    labels, sizes = euclidean_clusters(
        above, config.voxel_size, config.cluster_eps, config.cluster_min_points
    )
    if len(sizes) == 0 or sizes[0] < config.min_object_voxels:
        raise PerceptionError(
            "no object above the table plane to place the world frame by: the robot base is put "
            f"{object_distance} m from the objects, so at least one must be in view"
        )
    centroid = above[labels == 0].mean(axis=0)
    on_plane = centroid - signed_distance(fit.coefficients, centroid[None])[0] * n
    forward = np.array([0.0, 0.0, 1.0])
    x_axis = forward - (forward @ n) * n
    if np.linalg.norm(x_axis) < 1e-3:  # camera looks straight down: use image "up" instead
        x_axis = np.array([0.0, -1.0, 0.0]) - (-n[1]) * n
    x_axis /= np.linalg.norm(x_axis)
    y_axis = np.cross(n, x_axis)
    T_camera_world = np.eye(4)
    T_camera_world[:3, 0] = x_axis
    T_camera_world[:3, 1] = y_axis
    T_camera_world[:3, 2] = n
    T_camera_world[:3, 3] = on_plane - object_distance * x_axis
    return np.linalg.inv(T_camera_world)
