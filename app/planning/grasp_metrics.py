"""Evaluation metrics of a binary grasp-success classifier (pure numpy).

Every function takes ``y`` ``(N,)`` labels in {0, 1} (bool or int) and ``p`` ``(N,)`` predicted
success probabilities in [0, 1]. The definitions match scikit-learn's (``roc_auc_score``,
``roc_curve(drop_intermediate=False)``, ``accuracy_score``, ``brier_score_loss``,
``calibration_curve(strategy="uniform")``); the tests check that.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from app.errors import InputError

__all__ = [
    "GraspEvalMetrics",
    "ReliabilityCurve",
    "accuracy",
    "brier",
    "evaluate_predictions",
    "expected_calibration_error",
    "reliability_curve",
    "roc_auc",
    "roc_curve",
]


def _check(y: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    y = np.asarray(y)
    p = np.asarray(p, dtype=np.float64)
    if y.ndim != 1 or p.ndim != 1 or y.shape != p.shape:
        raise InputError("y", f"labels {y.shape} and predictions {p.shape} must match, 1-D")
    if y.size == 0:
        raise InputError("y", "no samples to evaluate")
    yb = y.astype(np.float64)
    if not np.all((yb == 0.0) | (yb == 1.0)):
        raise InputError("y", "labels must be 0/1 (failure/success)")
    if not np.all(np.isfinite(p)) or p.min() < 0.0 or p.max() > 1.0:
        raise InputError("p", "predicted probabilities must be finite and in [0, 1]")
    return yb.astype(bool), p


def _rankdata(x: np.ndarray) -> np.ndarray:
    """Ranks 1..N of ``x`` ``(N,)`` with ties given their average rank."""
    order = np.argsort(x, kind="mergesort")
    xs = x[order]
    # Start index of each run of equal values.
    starts = np.flatnonzero(np.r_[True, xs[1:] != xs[:-1]])
    ends = np.r_[starts[1:], xs.size]
    avg = 0.5 * (starts + ends - 1) + 1.0
    ranks_sorted = np.repeat(avg, ends - starts)
    ranks = np.empty_like(ranks_sorted)
    ranks[order] = ranks_sorted
    return ranks


def roc_auc(y: np.ndarray, p: np.ndarray) -> float:
    """Area under the ROC curve (Mann-Whitney U with ties counted half).

    Raises InputError when ``y`` holds only one class (the AUC is undefined then).
    """
    yb, p = _check(y, p)
    n_pos = int(yb.sum())
    n_neg = yb.size - n_pos
    if n_pos == 0 or n_neg == 0:
        raise InputError("y", "ROC AUC needs both successes and failures among the labels")
    ranks = _rankdata(p)
    u = ranks[yb].sum() - n_pos * (n_pos + 1) / 2.0
    return float(u / (n_pos * n_neg))


def roc_curve(y: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ROC curve: ``(fpr (T,), tpr (T,), thresholds (T,))``.

    One point per distinct score (descending), preceded by ``(0, 0)`` at threshold ``inf``, as
    scikit-learn's ``roc_curve(..., drop_intermediate=False)``. A point is "predict success when
    p >= threshold".
    """
    yb, p = _check(y, p)
    n_pos = int(yb.sum())
    n_neg = yb.size - n_pos
    if n_pos == 0 or n_neg == 0:
        raise InputError("y", "an ROC curve needs both successes and failures among the labels")
    order = np.argsort(-p, kind="mergesort")
    ps = p[order]
    ys = yb[order]
    last_of_run = np.r_[np.flatnonzero(ps[1:] != ps[:-1]), ps.size - 1]
    tps = np.cumsum(ys)[last_of_run].astype(np.float64)
    fps = (last_of_run + 1) - tps
    fpr = np.r_[0.0, fps / n_neg]
    tpr = np.r_[0.0, tps / n_pos]
    thresholds = np.r_[np.inf, ps[last_of_run]]
    return fpr, tpr, thresholds


def accuracy(y: np.ndarray, p: np.ndarray, thr: float = 0.5) -> float:
    """Fraction of samples where ``p >= thr`` equals the label."""
    yb, p = _check(y, p)
    return float(np.mean((p >= thr) == yb))


def brier(y: np.ndarray, p: np.ndarray) -> float:
    """Brier score: mean squared error of the probabilities, ``mean((p - y)^2)``."""
    yb, p = _check(y, p)
    return float(np.mean((p - yb) ** 2))


@dataclass(frozen=True)
class ReliabilityCurve:
    """Reliability diagram over equal-width probability bins; non-empty bins only.

    Attributes (all ``(K,)``, K <= n_bins):
        mean_predicted: mean predicted probability in the bin.
        fraction_positive: observed success rate in the bin.
        count: number of samples in the bin.
        bin_lower, bin_upper: the bin's edges.
    """

    mean_predicted: np.ndarray
    fraction_positive: np.ndarray
    count: np.ndarray
    bin_lower: np.ndarray
    bin_upper: np.ndarray


def _bin_ids(p: np.ndarray, n_bins: int) -> tuple[np.ndarray, np.ndarray]:
    if n_bins < 1:
        raise InputError("n_bins", "needs at least one bin")
    edges = np.linspace(0.0, 1.0, n_bins + 1)
    # Same convention as sklearn: a value on an inner edge falls in the lower bin.
    return np.searchsorted(edges[1:-1], p), edges


def reliability_curve(y: np.ndarray, p: np.ndarray, n_bins: int = 10) -> ReliabilityCurve:
    """Binned observed success rate against mean predicted probability (uniform bins)."""
    yb, p = _check(y, p)
    ids, edges = _bin_ids(p, n_bins)
    count = np.bincount(ids, minlength=n_bins)
    sum_p = np.bincount(ids, weights=p, minlength=n_bins)
    sum_y = np.bincount(ids, weights=yb.astype(np.float64), minlength=n_bins)
    nz = count > 0
    return ReliabilityCurve(
        mean_predicted=sum_p[nz] / count[nz],
        fraction_positive=sum_y[nz] / count[nz],
        count=count[nz],
        bin_lower=edges[:-1][nz],
        bin_upper=edges[1:][nz],
    )


def expected_calibration_error(y: np.ndarray, p: np.ndarray, n_bins: int = 10) -> float:
    """ECE: count-weighted mean over uniform bins of ``|success rate - mean probability|``."""
    curve = reliability_curve(y, p, n_bins)
    w = curve.count / curve.count.sum()
    return float(np.sum(w * np.abs(curve.fraction_positive - curve.mean_predicted)))


@dataclass(frozen=True)
class GraspEvalMetrics:
    """Summary of a classifier on a labelled set.

    ``roc_auc`` is NaN when the set holds a single class (``to_dict`` writes it as None).
    """

    roc_auc: float
    accuracy: float
    brier: float
    ece: float
    n: int
    n_success: int = 0

    def to_dict(self) -> dict:
        d = asdict(self)
        return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in d.items()}


def evaluate_predictions(y: np.ndarray, p: np.ndarray, n_bins: int = 10) -> GraspEvalMetrics:
    """All metrics of predictions ``p`` ``(N,)`` against labels ``y`` ``(N,)``."""
    yb, p = _check(y, p)
    n_pos = int(yb.sum())
    auc = roc_auc(yb, p) if 0 < n_pos < yb.size else float("nan")
    return GraspEvalMetrics(
        roc_auc=auc,
        accuracy=accuracy(yb, p),
        brier=brier(yb, p),
        ece=expected_calibration_error(yb, p, n_bins),
        n=int(yb.size),
        n_success=n_pos,
    )
