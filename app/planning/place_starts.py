"""Collision-free placement starts for the solver (paper Sec. III-D, Fig. 4d-f).

The 2-D footprint of the gripper-augmented object (object cloud united with hand points at the
grasp) is rasterised for several yaws and correlated (FFT) with the scene's 2-D occupancy
(points above the table projected to x/y, dilated by a clearance). Centres inside the place
region where the footprint overlaps no occupied cell are collision-free candidates; they are
clustered with k-means (seeded) and each cluster is represented by its most likely member, so
every returned start is itself collision-free. Starts are ranked by the placement likelihood.
Kinematic (IK) filtering is the planner's job.

A start ``(x, y, yaw)`` puts a footprint point ``p`` (object-centroid frame) at world
``R(yaw) p_xy + (x, y)``: the placement of the object cloud's centroid, as ``x_p`` elsewhere.

For a partial view, pass the conservative occupancy of :class:`app.planning.sdf.SceneSDF`
(:meth:`~app.planning.sdf.SceneSDF.occupied_points`: observed points, their camera shadows and
objects placed since) rather than the raw ``Z_E``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch
from scipy import ndimage, signal
from sklearn.cluster import KMeans
from threadpoolctl import threadpool_limits

from app.errors import InputError
from app.planning.placement import PlacementLikelihood
from app.types import PlaceRegion

__all__ = ["PlaceStartConfig", "PlaceStarts", "footprint_mask", "place_starts"]


@dataclass(frozen=True)
class PlaceStartConfig:
    """Settings of :func:`place_starts` (metres, radians).

    Attributes:
        cell_size: 2-D grid resolution.
        n_yaws: yaws tried, evenly spaced over a full turn starting at ``yaw_offset``.
        yaw_offset: the first yaw (set it to the target yaw to try that exact yaw).
        clearance: the scene occupancy is dilated by this margin.
        min_height: scene points at least this far above the table are obstacles.
        max_starts: k-means clusters, i.e. at most this many starts are returned.
        max_cluster_samples: k-means is fitted on at most this many candidates (seeded
            subsample), then every candidate is assigned to its nearest centre.
        yaw_weight: metres per radian of yaw in the clustering features; None uses the
            footprint's radius (how far its edge moves per radian).
        seed: k-means and subsampling seed.
    """

    cell_size: float = 0.01
    n_yaws: int = 8
    yaw_offset: float = 0.0
    clearance: float = 0.01
    min_height: float = 0.005
    max_starts: int = 100
    max_cluster_samples: int = 2000
    yaw_weight: float | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.cell_size) and self.cell_size > 0.0):
            raise InputError("place_starts.cell_size", f"must be > 0, got {self.cell_size}")
        if self.n_yaws < 4:
            raise InputError("place_starts.n_yaws", f"must be >= 4, got {self.n_yaws}")
        if not math.isfinite(self.yaw_offset):
            raise InputError("place_starts.yaw_offset", "must be finite")
        if not (math.isfinite(self.clearance) and self.clearance >= 0.0):
            raise InputError("place_starts.clearance", f"must be >= 0, got {self.clearance}")
        if not math.isfinite(self.min_height):
            raise InputError("place_starts.min_height", "must be finite")
        if self.max_starts < 1:
            raise InputError("place_starts.max_starts", f"must be >= 1, got {self.max_starts}")
        if self.max_cluster_samples < self.max_starts:
            raise InputError("place_starts.max_cluster_samples", "must be >= max_starts")
        if self.yaw_weight is not None and not self.yaw_weight >= 0.0:
            raise InputError("place_starts.yaw_weight", "must be >= 0 or None")


@dataclass
class PlaceStarts:
    """Placement starts, best first.

    Attributes:
        xy_yaw: ``(C, 3)`` starts ``(x, y, yaw)`` (world, yaw in ``(-pi, pi]``).
        log_prob: ``(C,)`` placement log-likelihood of each start, descending.
        collision_free: ``(C,)`` bool: the footprint overlaps no occupied cell. All True unless
            no collision-free centre exists; then the least-overlapping centres are returned,
            flagged False, so a solver can still try to push them free.
        n_candidates: centres x yaws tried inside the region.
        n_free: of those, collision-free.
        scene_occupancy: ``(H, W)`` bool dilated 2-D scene occupancy (index ``[i, j]`` is the cell
            centred at ``grid_origin + (i, j) * cell_size``), for display and debugging.
        grid_origin: ``(2,)`` world x/y of cell ``(0, 0)``'s centre.
        timings: seconds per stage (``occupancy``, ``convolve``, ``cluster``, ``total``).
    """

    xy_yaw: np.ndarray
    log_prob: np.ndarray
    collision_free: np.ndarray
    n_candidates: int
    n_free: int
    scene_occupancy: np.ndarray = field(repr=False)
    grid_origin: np.ndarray = field(repr=False)
    timings: dict[str, float] = field(default_factory=dict)


def _region(place_region: PlaceRegion | tuple) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(place_region, PlaceRegion):
        lo, hi = place_region.min, place_region.max
    else:
        try:
            lo, hi = place_region
        except (TypeError, ValueError):
            raise InputError("place_region", "expected ((xmin, ymin), (xmax, ymax))") from None
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    if lo.shape != (2,) or hi.shape != (2,) or not np.all(np.isfinite(lo) & np.isfinite(hi)):
        raise InputError("place_region", "min and max must be finite (x, y) pairs")
    if not np.all(lo <= hi):
        raise InputError("place_region", f"min {lo.tolist()} must not exceed max {hi.tolist()}")
    return lo, hi


def footprint_mask(
    footprint_xy: np.ndarray, yaw: float, cell_size: float, radius: int
) -> np.ndarray:
    """Solid 2-D mask ``(2R+1, 2R+1)`` of footprint points ``(K, 2)`` turned by ``yaw``.

    Cell ``[R + a, R + b]`` is the offset ``(a, b) * cell_size`` from the centre. Cells holding a
    point are set, then closed (3x3) and hole-filled so a sparse cloud gives a solid footprint.
    """
    c, s = math.cos(yaw), math.sin(yaw)
    rot = footprint_xy @ np.array([[c, s], [-s, c]])  # rows: R(yaw) p
    idx = np.floor(rot / cell_size + 0.5).astype(np.int64) + radius
    size = 2 * radius + 1
    mask = np.zeros((size + 2, size + 2), dtype=bool)  # one cell of padding for the closing
    mask[idx[:, 0] + 1, idx[:, 1] + 1] = True
    mask = ndimage.binary_closing(mask, structure=np.ones((3, 3), dtype=bool))
    mask = ndimage.binary_fill_holes(mask)
    return mask[1:-1, 1:-1]


def place_starts(
    scene_points: np.ndarray,
    table_height: float,
    place_region: PlaceRegion | tuple,
    footprint_points: np.ndarray,
    likelihood: PlacementLikelihood,
    config: PlaceStartConfig | None = None,
) -> PlaceStarts:
    """Collision-free, likelihood-ranked placement starts; see the module docstring.

    Args:
        scene_points: ``(M, 3)`` world points of the scene's obstacles (``Z_E``, or better
            ``SceneSDF.occupied_points()``); points not above the table are ignored.
        table_height: world z of the table top.
        place_region: ``PlaceRegion`` or ``((xmin, ymin), (xmax, ymax))``: allowed centres.
        footprint_points: ``(K, 3)`` or ``(K, 2)`` object + hand points in a frame centred on
            the object cloud's centroid (x/y; only x/y are used).
        likelihood: ranks the starts (``log_prob`` of ``(B, 3)``).
        config: settings.

    Returns:
        :class:`PlaceStarts`, best first.
    """
    config = config or PlaceStartConfig()
    t_start = time.perf_counter()
    pts = np.asarray(scene_points, dtype=np.float64)
    if pts.size == 0:
        pts = np.zeros((0, 3))
    if pts.ndim != 2 or pts.shape[1] != 3 or not np.all(np.isfinite(pts)):
        raise InputError("scene_points", f"expected finite (M, 3) world points, got {pts.shape}")
    h = float(table_height)
    if not math.isfinite(h):
        raise InputError("table_height", f"must be a finite world z, got {table_height}")
    lo, hi = _region(place_region)
    fp = np.asarray(footprint_points, dtype=np.float64)
    if fp.ndim != 2 or fp.shape[0] == 0 or fp.shape[1] not in (2, 3):
        raise InputError("footprint_points", f"expected (K, 3) object+hand points, got {fp.shape}")
    if not np.all(np.isfinite(fp)):
        raise InputError("footprint_points", "contains NaN or infinite coordinates")
    fp_xy = fp[:, :2]
    cell = config.cell_size

    # Scene occupancy on a grid covering the region plus the footprint's reach.
    fp_radius = float(np.linalg.norm(fp_xy, axis=1).max())
    radius = math.ceil(fp_radius / cell) + 1
    pad = radius + math.ceil(config.clearance / cell) + 1
    n_region = np.floor((hi - lo) / cell + 1e-9).astype(np.int64) + 1
    origin = lo - pad * cell
    shape = tuple(int(n) for n in n_region + 2 * pad)
    occ = np.zeros(shape, dtype=bool)
    obstacles = pts[pts[:, 2] >= h + config.min_height]
    if obstacles.shape[0]:
        idx = np.floor((obstacles[:, :2] - origin) / cell + 0.5).astype(np.int64)
        ok = np.all((idx >= 0) & (idx < np.asarray(shape)), axis=1)
        occ[idx[ok, 0], idx[ok, 1]] = True
    r_clear = config.clearance / cell
    if r_clear >= 0.5 and occ.any():
        k = math.floor(r_clear)
        a = np.arange(-k, k + 1)
        disk = (a[:, None] ** 2 + a[None, :] ** 2) <= r_clear**2
        occ = ndimage.binary_dilation(occ, structure=disk)
    t_occ = time.perf_counter()

    # Footprint correlation per yaw: overlap[i, j] = cells the footprint at (i, j) covers.
    yaws = config.yaw_offset + 2.0 * math.pi * np.arange(config.n_yaws) / config.n_yaws
    yaws = math.pi - np.remainder(math.pi - yaws, 2.0 * math.pi)
    region_cells = (slice(pad, pad + int(n_region[0])), slice(pad, pad + int(n_region[1])))
    ii, jj = np.meshgrid(np.arange(int(n_region[0])), np.arange(int(n_region[1])), indexing="ij")
    cx = lo[0] + ii.ravel() * cell
    cy = lo[1] + jj.ravel() * cell
    overlaps = []
    occ_f = occ.astype(np.float64)
    for yaw in yaws:
        mask = footprint_mask(fp_xy, float(yaw), cell, radius)
        if occ.any():
            ov = signal.fftconvolve(occ_f, mask[::-1, ::-1].astype(np.float64), mode="same")
            overlaps.append(np.rint(ov[region_cells]).ravel())
        else:
            overlaps.append(np.zeros(cx.shape[0]))
    overlap = np.concatenate(overlaps)
    cand = np.column_stack(
        [np.tile(cx, len(yaws)), np.tile(cy, len(yaws)), np.repeat(yaws, cx.size)]
    )
    t_conv = time.perf_counter()

    free = overlap < 0.5
    n_free = int(free.sum())
    if n_free:
        starts = cand[free]
        logp = _log_prob(likelihood, starts)
        w = config.yaw_weight if config.yaw_weight is not None else max(fp_radius, cell)
        keep = _cluster_best(starts, logp, w, config)
        starts, logp = starts[keep], logp[keep]
        flags = np.ones(starts.shape[0], dtype=bool)
    else:
        logp_all = _log_prob(likelihood, cand)
        order = np.lexsort((-logp_all, overlap))[: config.max_starts]
        starts, logp = cand[order], logp_all[order]
        flags = np.zeros(starts.shape[0], dtype=bool)
    order = np.argsort(-logp, kind="stable")
    t_end = time.perf_counter()
    return PlaceStarts(
        xy_yaw=starts[order],
        log_prob=logp[order],
        collision_free=flags[order],
        n_candidates=int(cand.shape[0]),
        n_free=n_free,
        scene_occupancy=occ,
        grid_origin=origin,
        timings={
            "occupancy": t_occ - t_start,
            "convolve": t_conv - t_occ,
            "cluster": t_end - t_conv,
            "total": t_end - t_start,
        },
    )


def _log_prob(likelihood: PlacementLikelihood, xy_yaw: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        lp = likelihood.log_prob(torch.from_numpy(np.ascontiguousarray(xy_yaw)))
    return np.asarray(lp.detach().cpu().numpy(), dtype=np.float64).reshape(-1)


def _cluster_best(
    starts: np.ndarray, logp: np.ndarray, yaw_weight: float, config: PlaceStartConfig
) -> np.ndarray:
    """Indices of the most likely member of each k-means cluster of ``starts`` ``(N, 3)``."""
    n = starts.shape[0]
    if n <= config.max_starts:
        return np.arange(n)
    feats = np.column_stack(
        [
            starts[:, 0],
            starts[:, 1],
            yaw_weight * np.cos(starts[:, 2]),
            yaw_weight * np.sin(starts[:, 2]),
        ]
    )
    rng = np.random.default_rng(config.seed)
    fit = feats
    if n > config.max_cluster_samples:
        fit = feats[rng.choice(n, size=config.max_cluster_samples, replace=False)]
    # One BLAS/OpenMP thread: on a small shared machine sklearn's default threading is ~5x slower.
    with threadpool_limits(limits=1):
        km = KMeans(n_clusters=config.max_starts, n_init=1, random_state=config.seed).fit(fit)
        labels = km.predict(feats)
    # Most likely member per cluster (ties: the earlier candidate).
    order = np.argsort(-logp, kind="stable")
    _, first = np.unique(labels[order], return_index=True)
    return order[first]
