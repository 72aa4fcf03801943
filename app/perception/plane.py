"""Seeded, vectorised RANSAC plane fitting with a least-squares refinement (numpy only)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["PlaneFit", "fit_plane_ransac", "signed_distance"]


@dataclass
class PlaneFit:
    """A plane ``n . p + d = 0`` fitted to a cloud.

    Attributes:
        found: False when no acceptable plane exists (too few or degenerate points, or every
            candidate rejected by ``max_tilt``); then ``coefficients`` are NaN and no point is an
            inlier.
        coefficients: ``(4,)`` ``[a, b, c, d]`` with ``(a, b, c)`` the unit normal, oriented as the
            caller asked (toward ``up`` or toward ``viewpoint``).
        inliers: ``(N,)`` bool mask over the input points within the threshold of the plane.
        inlier_rms: RMS of the inliers' distances to the refined plane (metres).
        tilt: angle (radians) between the normal and ``up`` (0 when ``up`` is not given).
        best_tilt_rejected: when ``max_tilt`` rejected a larger plane, its tilt (radians), else
            None; lets the caller say *why* no acceptable plane was found.
        n_rejected_inliers: the inlier count (on the scoring subsample) of that rejected plane.
    """

    found: bool
    coefficients: np.ndarray
    inliers: np.ndarray
    inlier_rms: float
    tilt: float
    best_tilt_rejected: float | None = None
    n_rejected_inliers: int = 0

    @property
    def normal(self) -> np.ndarray:
        """``(3,)`` unit normal."""
        return self.coefficients[:3]

    @property
    def n_inliers(self) -> int:
        return int(self.inliers.sum())


def signed_distance(coefficients: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Signed distances ``(N,)`` of points ``(N, 3)`` to the plane ``coefficients (4,)``."""
    # einsum, not BLAS: skinny products are faster without BLAS threads on a busy CPU.
    return np.einsum("ij,j->i", points, coefficients[:3]) + coefficients[3]


def _lstsq_plane(points: np.ndarray) -> np.ndarray:
    """Total-least-squares plane through points ``(N, 3)``; returns ``[a, b, c, d]``."""
    centre = points.mean(axis=0)
    q = points - centre
    _, vecs = np.linalg.eigh(np.einsum("ij,ik->jk", q, q))
    normal = vecs[:, 0]  # eigenvalues ascending: the direction of least spread
    return np.append(normal, -normal @ centre)


def _not_found(n: int, rejected_tilt: float | None = None, rejected_count: int = 0) -> PlaneFit:
    return PlaneFit(
        found=False,
        coefficients=np.full(4, np.nan),
        inliers=np.zeros(n, dtype=bool),
        inlier_rms=float("nan"),
        tilt=float("nan"),
        best_tilt_rejected=rejected_tilt,
        n_rejected_inliers=rejected_count,
    )


def _orient(coeffs: np.ndarray, up: np.ndarray | None, viewpoint: np.ndarray | None) -> np.ndarray:
    if up is not None:
        flip = coeffs[..., :3] @ up < 0.0
    elif viewpoint is not None:
        flip = coeffs[..., :3] @ viewpoint + coeffs[..., 3] < 0.0
    else:
        return coeffs
    return np.where(np.asarray(flip)[..., None], -coeffs, coeffs)


def fit_plane_ransac(
    points: np.ndarray,
    threshold: float,
    iterations: int,
    seed: int,
    *,
    up: np.ndarray | None = None,
    max_tilt: float | None = None,
    viewpoint: np.ndarray | None = None,
    n_score: int = 1500,
    refine_steps: int = 3,
) -> PlaneFit:
    """Find the plane with the most inliers, optionally only among planes near-perpendicular to
    ``up``.

    Candidate planes through random point triples are scored on a seeded subsample of at most
    ``n_score`` points; the winner is refined by total least squares on all its inliers
    (``refine_steps`` times). Deterministic for a given ``seed``.

    Args:
        points: ``(N, 3)``.
        threshold: inlier distance (metres).
        iterations: number of candidate triples.
        seed: RNG seed.
        up: ``(3,)`` unit vector; orients the normal to ``n . up >= 0``.
        max_tilt: if given (radians, needs ``up``), planes whose normal is more than this from
            ``up`` are rejected.
        viewpoint: ``(3,)`` point (e.g. the camera centre); without ``up``, orients the normal
            toward it.

    Returns:
        The fit; ``found`` is False when no acceptable candidate exists.
    """
    points = np.asarray(points, dtype=np.float64)
    n = len(points)
    if n < 3:
        return _not_found(n)
    rng = np.random.default_rng(seed)
    sample = points if n <= n_score else points[rng.choice(n, n_score, replace=False)]
    m = len(sample)
    tri = rng.integers(0, m, size=(iterations, 3))
    p0, p1, p2 = sample[tri[:, 0]], sample[tri[:, 1]], sample[tri[:, 2]]
    normals = np.cross(p1 - p0, p2 - p0)
    norms = np.linalg.norm(normals, axis=1)
    ok = norms > 1e-12
    normals = normals[ok] / norms[ok, None]
    p0 = p0[ok]
    if len(normals) == 0:
        return _not_found(n)
    coeffs = np.concatenate([normals, -(normals * p0).sum(axis=1, keepdims=True)], axis=1)
    coeffs = _orient(coeffs, up, viewpoint)

    counts = np.empty(len(coeffs), dtype=np.int64)
    chunk = max(1, 2_000_000 // max(m, 1))
    for s in range(0, len(coeffs), chunk):
        c = coeffs[s : s + chunk]
        dist = np.abs(np.einsum("ij,kj->ik", sample, c[:, :3]) + c[:, 3])
        counts[s : s + chunk] = (dist < threshold).sum(axis=0)

    tilt = np.zeros(len(coeffs))
    if up is not None:
        tilt = np.arccos(np.clip(coeffs[:, :3] @ up, -1.0, 1.0))
    allowed = np.ones(len(coeffs), dtype=bool)
    if max_tilt is not None and up is not None:
        allowed = tilt <= max_tilt
    best_any = int(np.argmax(counts))
    rejected_tilt: float | None = None
    rejected_count = 0
    if not allowed[best_any]:
        rejected_tilt = float(tilt[best_any])
        rejected_count = int(counts[best_any])
    if not allowed.any():
        return _not_found(n, rejected_tilt, rejected_count)
    best = int(np.argmax(np.where(allowed, counts, -1)))
    plane = coeffs[best]

    inliers = np.abs(signed_distance(plane, points)) < threshold
    for _ in range(refine_steps):
        if inliers.sum() < 3:
            break
        refined = _orient(_lstsq_plane(points[inliers]), up, viewpoint)
        new_inliers = np.abs(signed_distance(refined, points)) < threshold
        if new_inliers.sum() < 3:
            break
        plane, inliers = refined, new_inliers
    dist = signed_distance(plane, points[inliers])
    rms = float(np.sqrt(np.mean(dist**2))) if len(dist) else float("nan")
    final_tilt = float(np.arccos(np.clip(plane[:3] @ up, -1.0, 1.0))) if up is not None else 0.0
    return PlaneFit(
        found=True,
        coefficients=plane,
        inliers=inliers,
        inlier_rms=rms,
        tilt=final_tilt,
        best_tilt_rejected=rejected_tilt,
        n_rejected_inliers=rejected_count,
    )
