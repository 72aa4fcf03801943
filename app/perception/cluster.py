"""Euclidean clustering of a cloud: voxel-downsample, DBSCAN the voxels, label every point."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
from sklearn.cluster import DBSCAN

from app.perception.cloud import voxel_downsample

__all__ = ["attach_floating_clusters", "euclidean_clusters"]


def euclidean_clusters(
    points: np.ndarray, voxel: float, eps: float, min_samples: int
) -> tuple[np.ndarray, np.ndarray]:
    """Cluster points by Euclidean connectivity.

    The cloud is reduced to one mean point per ``voxel`` cube (so dense near surfaces and sparse
    far ones count alike), DBSCAN runs on those voxel centroids, and each input point takes its
    voxel's label. Deterministic: DBSCAN with a fixed order of voxels.

    Args:
        points: ``(N, 3)``.
        voxel: voxel side (metres).
        eps: neighbourhood radius (metres) between voxel centroids.
        min_samples: DBSCAN core-point count (voxels, the point itself included).

    Returns:
        ``(labels (N,) int64, voxel_counts (K,) int64)``: cluster id per point in ``0..K-1``, or
        -1 for noise, with clusters numbered by decreasing size in voxels; and the number of
        voxels in each cluster.
    """
    points = np.asarray(points, dtype=np.float64)
    if len(points) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    centroids, inverse = voxel_downsample(points, voxel)
    raw = DBSCAN(eps=eps, min_samples=min_samples, algorithm="kd_tree").fit_predict(centroids)
    raw = raw.astype(np.int64)
    voxel_labels, sizes = _renumber_by_size(raw)
    return voxel_labels[inverse], sizes


def _renumber_by_size(voxel_labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Relabel ``(V,)`` voxel labels (-1 noise) to ``0..K-1`` by decreasing voxel count."""
    k = int(voxel_labels.max(initial=-1)) + 1
    if k == 0:
        return np.full(len(voxel_labels), -1, dtype=np.int64), np.zeros(0, dtype=np.int64)
    sizes = np.bincount(voxel_labels[voxel_labels >= 0], minlength=k)
    present = sizes > 0
    # Decreasing size; ties by label (stable sort): deterministic. Empty labels vanish.
    order = np.argsort(-sizes, kind="stable")[: int(present.sum())]
    remap = np.full(k, -1, dtype=np.int64)
    remap[order] = np.arange(len(order))
    out = np.where(voxel_labels >= 0, remap[np.maximum(voxel_labels, 0)], -1)
    return out, sizes[order]


def attach_floating_clusters(
    points: np.ndarray,
    labels: np.ndarray,
    heights: np.ndarray,
    voxel: float,
    support_height: float,
    max_gap: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Join clusters that float above the table to the nearby cluster they must rest on.

    Objects rest on the table, so a cluster whose lowest point is more than ``support_height``
    above it is a piece of another object cut off by a band of invalid depth (the inside of a
    mug seen over its rim, the top of a box) when some lower cluster lies within ``max_gap`` of
    it. Such a cluster takes that cluster's label; floating clusters with nothing near stay
    (e.g. an object whose bottom is hidden behind another one farther away).

    Args:
        points: ``(N, 3)`` clustered points.
        labels: ``(N,)`` labels from :func:`euclidean_clusters` (-1 noise).
        heights: ``(N,)`` heights of the points above the table.
        voxel: voxel side used for the sizes (as in :func:`euclidean_clusters`).
        support_height: a cluster whose lowest point is higher than this floats (metres).
        max_gap: largest point-to-point gap (metres) across which a floating cluster is joined.

    Returns:
        ``(labels (N,), voxel_counts (K,))`` renumbered by decreasing size, as
        :func:`euclidean_clusters` returns them.
    """
    labels = np.asarray(labels, dtype=np.int64).copy()
    centroids, inverse = voxel_downsample(points, voxel)
    k = int(labels.max(initial=-1)) + 1
    if k > 1:
        lowest = np.full(k, np.inf)
        np.minimum.at(lowest, labels[labels >= 0], heights[labels >= 0])
        # Each voxel carries one label (all its points share it).
        voxel_labels = np.full(len(centroids), -1, dtype=np.int64)
        voxel_labels[inverse] = labels
        # Highest first, so a chain of floating pieces ends on the one that touches the table.
        for c in np.argsort(-lowest, kind="stable"):
            if lowest[c] <= support_height:
                continue
            mine = voxel_labels == c
            others = (voxel_labels >= 0) & ~mine
            others &= lowest[np.maximum(voxel_labels, 0)] < lowest[c]
            if not mine.any() or not others.any():
                continue
            dist, nearest = cKDTree(centroids[others]).query(centroids[mine])
            j = int(np.argmin(dist))
            if dist[j] <= max_gap:
                target = voxel_labels[np.flatnonzero(others)[nearest[j]]]
                voxel_labels[mine] = target
                lowest[target] = min(lowest[target], lowest[c])
        labels = voxel_labels[inverse]
    else:
        voxel_labels = np.full(len(centroids), -1, dtype=np.int64)
        voxel_labels[inverse] = labels
    voxel_labels, sizes = _renumber_by_size(voxel_labels)
    return voxel_labels[inverse], sizes
