"""Statistics of the benchmark: Wilson intervals, the paired sign test, how well a predicted
probability ranks and matches the observed outcomes (ROC-AUC, reliability bins, ECE)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "Z95",
    "CalibrationBin",
    "PairedComparison",
    "calibration_bins",
    "expected_calibration_error",
    "paired_comparison",
    "roc_auc",
    "sign_test_p",
    "wilson_interval",
]

#: The standard normal's 97.5 % quantile (two-sided 95 %).
Z95 = 1.959963984540054


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval ``(lo, hi)`` of a binomial proportion ``successes / n``.

    ``z`` is the normal quantile (95 %: :data:`Z95`). With ``n == 0`` nothing is known:
    ``(0.0, 1.0)``.
    """
    k, n = int(successes), int(n)
    if n < 0 or not 0 <= k <= max(n, 0):
        raise ValueError(f"need 0 <= successes <= n, got {successes} of {n}")
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1.0 - p) / n + z2 / (4 * n * n))
    lo, hi = max(0.0, centre - half), min(1.0, centre + half)
    if k == 0:
        lo = 0.0
    if k == n:
        hi = 1.0
    return (lo, hi)


def sign_test_p(wins: int, losses: int) -> float:
    """Exact two-sided sign test p-value of ``wins`` against ``losses`` (ties already left out):
    the probability, with each non-tied pair a fair coin, of a split at least as uneven,
    ``min(1, 2 * P(X <= min(wins, losses)))`` with ``X ~ Binomial(wins + losses, 1/2)``; 1 with
    no untied pair."""
    w, lo = int(wins), int(losses)
    if w < 0 or lo < 0:
        raise ValueError(f"counts must be >= 0, got {wins} and {losses}")
    n = w + lo
    if n == 0:
        return 1.0
    k = min(w, lo)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)


@dataclass(frozen=True)
class PairedComparison:
    """One method against another on the same scenes (place success per scene).

    Attributes:
        wins: scenes the first method placed and the second did not; losses: the reverse.
        ties: scenes both placed or both failed (left out of the test).
        p_value: exact two-sided sign test on wins vs losses (:func:`sign_test_p`).
    """

    wins: int
    losses: int
    ties: int
    p_value: float


def paired_comparison(a: dict[str, bool], b: dict[str, bool]) -> PairedComparison:
    """Compare ``a`` and ``b`` (scene -> success) over the scenes both have."""
    scenes = sorted(set(a) & set(b))
    wins = sum(1 for s in scenes if a[s] and not b[s])
    losses = sum(1 for s in scenes if b[s] and not a[s])
    ties = len(scenes) - wins - losses
    return PairedComparison(wins, losses, ties, sign_test_p(wins, losses))


def _check(scores: Sequence[float], labels: Sequence[bool]) -> tuple[np.ndarray, np.ndarray]:
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    y = np.asarray(labels, dtype=bool).reshape(-1)
    if s.shape != y.shape:
        raise ValueError(f"{len(s)} scores for {len(y)} labels")
    if not np.all(np.isfinite(s)):
        raise ValueError("scores must be finite")
    return s, y


def roc_auc(scores: Sequence[float], labels: Sequence[bool]) -> float | None:
    """Area under the ROC curve of ``scores`` for ``labels``: the probability that a random
    positive scores above a random negative, ties counting one half (Mann-Whitney U with
    average ranks). None unless there is at least one positive and one negative."""
    from scipy.stats import rankdata

    s, y = _check(scores, labels)
    n_pos, n_neg = int(y.sum()), int((~y).sum())
    if n_pos == 0 or n_neg == 0:
        return None
    ranks = rankdata(s)
    u = float(ranks[y].sum()) - n_pos * (n_pos + 1) / 2.0
    return u / (n_pos * n_neg)


@dataclass(frozen=True)
class CalibrationBin:
    """One bin of a reliability diagram.

    Attributes:
        lo, hi: the bin's range of predicted probability (``[lo, hi)``, the last one closed).
        n: predictions in the bin.
        mean_predicted: their mean prediction (None when empty).
        observed_rate: the share of them that succeeded (None when empty).
    """

    lo: float
    hi: float
    n: int
    mean_predicted: float | None
    observed_rate: float | None


def calibration_bins(
    scores: Sequence[float], labels: Sequence[bool], n_bins: int = 10
) -> list[CalibrationBin]:
    """``n_bins`` equal-width bins of predicted probability on [0, 1] (scores clipped to it)."""
    if n_bins < 1:
        raise ValueError(f"n_bins must be >= 1, got {n_bins}")
    s, y = _check(scores, labels)
    s = np.clip(s, 0.0, 1.0)
    idx = np.minimum((s * n_bins).astype(int), n_bins - 1)
    out = []
    for b in range(n_bins):
        m = idx == b
        n = int(m.sum())
        out.append(
            CalibrationBin(
                lo=b / n_bins,
                hi=(b + 1) / n_bins,
                n=n,
                mean_predicted=float(s[m].mean()) if n else None,
                observed_rate=float(y[m].mean()) if n else None,
            )
        )
    return out


def expected_calibration_error(bins: Sequence[CalibrationBin]) -> float | None:
    """Sum over bins of (share of predictions) x |mean prediction - observed rate|; None with
    no prediction."""
    total = sum(b.n for b in bins)
    if total == 0:
        return None
    return float(
        sum(
            b.n / total * abs(b.mean_predicted - b.observed_rate)
            for b in bins
            if b.n and b.mean_predicted is not None and b.observed_rate is not None
        )
    )
