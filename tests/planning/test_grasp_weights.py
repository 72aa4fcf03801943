"""The shipped grasp weights and their held-out companion on a small held-out set shipped with
the tests.

The planner's model (``grasp_model.pt``) is trained on every object type; its companion
(``grasp_model_heldout.pt``) on the same trials less the two held-out types, and is what the
held-out measures are of (``scripts/make_grasp_model.sh`` makes both).
``tests/fixtures/grasp_heldout_small.npz`` holds 60 simulated views of those two types (made by
``scripts/make_grasp_fixture.py`` from the generated dataset) with their 600 labelled trials.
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
HELDOUT_WEIGHTS = ROOT / "app" / "planning" / "weights" / "grasp_model_heldout.pt"
HELDOUT_TYPES = {"sugar_box", "tomato_soup_can"}
FIXTURE = ROOT / "tests" / "fixtures" / "grasp_heldout_small.npz"


@pytest.fixture(scope="module")
def heldout():
    d = np.load(FIXTURE)
    voxels = np.unpackbits(d["voxels_packed"], axis=-1, count=32).astype(np.float32)
    return voxels[:, None], d["dims"], d["view_index"], d["theta"], d["label"], d["view_object"]


def test_shipped_weights_and_their_held_out_companion_load_and_are_small():
    model, companion = GraspModel.load(WEIGHTS), GraspModel.load(HELDOUT_WEIGHTS)
    for path in (WEIGHTS, HELDOUT_WEIGHTS):
        assert path.stat().st_size < 20 * 2**20
    # The planner's model has seen every type; the companion all but the held-out two.
    assert model.meta["heldout_objects"] == []
    assert set(model.meta["train_objects"]) >= HELDOUT_TYPES
    assert set(companion.meta["heldout_objects"]) == HELDOUT_TYPES
    assert not set(companion.meta["train_objects"]) & HELDOUT_TYPES
    assert set(model.meta["train_objects"]) - HELDOUT_TYPES == set(companion.meta["train_objects"])
    # The same trials less the held-out types' (the same data, two splits).
    assert companion.meta["train_trials"] < model.meta["train_trials"]


def test_the_held_out_companion_separates_held_out_successes(heldout):
    voxels, dims, view_index, theta, label, view_object = heldout
    # The fixture is of objects the companion never saw in training.
    model = GraspModel.load(HELDOUT_WEIGHTS)
    assert set(view_object.tolist()) <= HELDOUT_TYPES
    assert not set(view_object.tolist()) & set(model.meta.get("train_objects", []))
    logits = predict_logits(model, voxels, dims, view_index, theta)
    p = 1.0 / (1.0 + np.exp(-logits))
    assert label.sum() >= 50 and (1 - label).sum() >= 50  # both classes are well represented
    assert roc_auc(label, p) >= 0.85
    assert expected_calibration_error(label, p) <= 0.10
