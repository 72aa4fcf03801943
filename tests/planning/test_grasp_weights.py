"""The shipped grasp weights on a small held-out set shipped with the tests.

``tests/fixtures/grasp_heldout_small.npz`` holds 60 simulated views of the two object types kept
out of training (made by ``scripts/make_grasp_fixture.py`` from the generated dataset) with
their 600 labelled trials.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from app.planning.grasp_metrics import expected_calibration_error, roc_auc
from app.planning.grasp_model import GraspModel
from app.planning.grasp_training import predict_logits

ROOT = Path(__file__).resolve().parents[2]
WEIGHTS = ROOT / "app" / "planning" / "weights" / "grasp_model.pt"
FIXTURE = ROOT / "tests" / "fixtures" / "grasp_heldout_small.npz"


@pytest.fixture(scope="module")
def heldout():
    d = np.load(FIXTURE)
    voxels = np.unpackbits(d["voxels_packed"], axis=-1, count=32).astype(np.float32)
    return voxels[:, None], d["dims"], d["view_index"], d["theta"], d["label"], d["view_object"]


def test_shipped_weights_load_and_are_small():
    model = GraspModel.load(WEIGHTS)
    assert WEIGHTS.stat().st_size < 20 * 2**20
    assert set(model.meta["heldout_objects"]) == {"sugar_box", "tomato_soup_can"}


def test_shipped_weights_separate_held_out_successes(heldout):
    voxels, dims, view_index, theta, label, view_object = heldout
    # The fixture is of objects the model never saw in training.
    model = GraspModel.load(WEIGHTS)
    assert not set(view_object.tolist()) & set(model.meta.get("train_objects", []))
    logits = predict_logits(model, voxels, dims, view_index, theta)
    p = 1.0 / (1.0 + np.exp(-logits))
    assert label.sum() >= 50 and (1 - label).sum() >= 50  # both classes are well represented
    assert roc_auc(label, p) >= 0.85
    assert expected_calibration_error(label, p) <= 0.10
