"""Grasp metrics against scikit-learn."""

from __future__ import annotations

import math

import numpy as np
import pytest
from sklearn.calibration import calibration_curve
from sklearn.metrics import accuracy_score, brier_score_loss, roc_auc_score
from sklearn.metrics import roc_curve as sk_roc_curve

from app.errors import InputError
from app.planning.grasp_metrics import (
    GraspEvalMetrics,
    accuracy,
    brier,
    evaluate_predictions,
    expected_calibration_error,
    reliability_curve,
    roc_auc,
    roc_curve,
)


def _data(seed: int, n: int = 500, ties: bool = False) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    y = rng.random(n) < 0.4
    p = np.clip(0.3 * y + 0.7 * rng.random(n), 0.0, 1.0)
    if ties:
        p = np.round(p, 1)  # many ties, values on bin edges
    return y.astype(int), p


@pytest.mark.parametrize("ties", [False, True])
@pytest.mark.parametrize("seed", [0, 1])
def test_metrics_match_sklearn(seed: int, ties: bool) -> None:
    y, p = _data(seed, ties=ties)
    assert roc_auc(y, p) == pytest.approx(roc_auc_score(y, p), abs=1e-12)
    assert accuracy(y, p) == pytest.approx(accuracy_score(y, p >= 0.5), abs=1e-12)
    assert accuracy(y, p, thr=0.3) == pytest.approx(accuracy_score(y, p >= 0.3), abs=1e-12)
    assert brier(y, p) == pytest.approx(brier_score_loss(y, p), abs=1e-12)
    fpr, tpr, thr = roc_curve(y, p)
    sfpr, stpr, sthr = sk_roc_curve(y, p, drop_intermediate=False)
    np.testing.assert_allclose(fpr, sfpr, atol=1e-12)
    np.testing.assert_allclose(tpr, stpr, atol=1e-12)
    assert np.isinf(thr[0]) and np.isinf(sthr[0])
    np.testing.assert_allclose(thr[1:], sthr[1:], atol=1e-12)
    for n_bins in (5, 10):
        curve = reliability_curve(y, p, n_bins)
        prob_true, prob_pred = calibration_curve(y, p, n_bins=n_bins, strategy="uniform")
        np.testing.assert_allclose(curve.fraction_positive, prob_true, atol=1e-12)
        np.testing.assert_allclose(curve.mean_predicted, prob_pred, atol=1e-12)
        assert curve.count.sum() == y.size
        # ECE from sklearn's curve and counts.
        ids = np.searchsorted(np.linspace(0, 1, n_bins + 1)[1:-1], p)
        counts = np.bincount(ids, minlength=n_bins)
        counts = counts[counts > 0]
        ece_ref = np.sum(counts / y.size * np.abs(prob_true - prob_pred))
        assert expected_calibration_error(y, p, n_bins) == pytest.approx(ece_ref, abs=1e-12)


def test_ece_known_values() -> None:
    y = np.array([1, 1, 0, 0])
    assert expected_calibration_error(y, np.array([1.0, 1.0, 0.0, 0.0])) == 0.0
    # All predicted 0.5 with half successes: perfectly calibrated, but useless.
    assert expected_calibration_error(y, np.full(4, 0.5)) == pytest.approx(0.0)
    # Confidently wrong: ECE 1.
    assert expected_calibration_error(y, np.array([0.0, 0.0, 1.0, 1.0])) == pytest.approx(1.0)


def test_evaluate_predictions_and_single_class() -> None:
    y, p = _data(3)
    m = evaluate_predictions(y, p)
    assert isinstance(m, GraspEvalMetrics)
    assert m.n == y.size and m.n_success == int(y.sum())
    assert m.roc_auc == pytest.approx(roc_auc_score(y, p))
    d = m.to_dict()
    assert set(d) == {"roc_auc", "accuracy", "brier", "ece", "n", "n_success"}
    one = evaluate_predictions(np.ones(5), np.full(5, 0.9))
    assert math.isnan(one.roc_auc) and one.to_dict()["roc_auc"] is None
    assert one.accuracy == 1.0
    with pytest.raises(InputError):
        roc_auc(np.ones(5), np.full(5, 0.9))


def test_bad_inputs_raise() -> None:
    with pytest.raises(InputError):
        brier(np.array([0, 1]), np.array([0.5, 1.5]))
    with pytest.raises(InputError):
        brier(np.array([0, 2]), np.array([0.5, 0.5]))
    with pytest.raises(InputError):
        brier(np.array([0, 1, 1]), np.array([0.5, 0.5]))
