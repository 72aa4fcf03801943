"""Training the grasp model on a small synthetic, learnable grasp problem."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from scipy.stats import rankdata

from app.errors import InputError
from app.planning.arm import hand_points_palm
from app.planning.grasp_metrics import evaluate_predictions, roc_auc
from app.planning.grasp_model import (
    GraspModel,
    GraspModelConfig,
    grasp_to_matrix,
    prepare_object_view,
    voxelize,
)
from app.planning.grasp_training import (
    TrainConfig,
    TrainProgress,
    fit_temperature,
    mirror_views,
    predict_logits,
    predict_prior_log_prob,
    train_grasp_model,
)

SMALL = GraspModelConfig(
    conv_channels=(4, 8, 8),
    trunk_hidden=32,
    grasp_hidden=(64, 64),
    head_hidden=(64, 32),
    mdn_hidden=64,
    mdn_components=5,
    dropout=0.0,
)
# Face normals (object frame) a palm may approach along: +-x, +-y, top.
NORMALS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]], dtype=np.float64)


def _box_view(rng: np.random.Generator):
    dims = rng.uniform([0.05, 0.04, 0.05], [0.20, 0.12, 0.25])
    n = 1500
    u = rng.uniform(-0.5, 0.5, size=(n, 3)) * dims
    face = rng.integers(0, 3, size=n)
    u[face == 0, 2] = dims[2] / 2
    u[face == 1, 0] = -dims[0] / 2
    u[face == 2, 1] = -dims[1] / 2
    u[:, 2] += dims[2] / 2
    yaw = rng.uniform(-math.pi, math.pi)
    c, s = math.cos(yaw), math.sin(yaw)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return prepare_object_view(u @ R.T + [rng.uniform(0.4, 0.8), rng.uniform(-0.3, 0.3), 0.0])


def _label(theta: np.ndarray, dims: np.ndarray) -> np.ndarray:
    """Success: the approach is within 30 deg of a face's inward normal, the approach line passes
    within 3.5 cm of the object centre, and the palm stands 0-7 cm off that face (object frame)."""
    t, a = theta[:, 0:3], theta[:, 3:6]
    dims = np.broadcast_to(dims, t.shape)
    along = (t * a).sum(axis=1)  # palm position along the approach (negative: in front)
    lateral = np.linalg.norm(t - along[:, None] * a, axis=1)
    ok = np.zeros(len(theta), dtype=bool)
    for n in NORMALS:
        half = dims @ np.abs(n) / 2
        cone = (a @ -n) > math.cos(math.radians(30))
        ok |= cone & (lateral < 0.035) & (-along > half) & (-along < half + 0.07)
    return ok


def synthetic_trials(n_views: int, per_view: int, seed: int):
    rng = np.random.default_rng(seed)
    views = [_box_view(rng) for _ in range(n_views)]
    vox = np.stack([v.voxels for v in views])
    dims = np.stack([v.dims for v in views])
    view_index = np.repeat(np.arange(n_views), per_view)
    M = len(view_index)
    k = rng.integers(0, len(NORMALS), size=M)
    n = NORMALS[k]
    d = dims[view_index]
    ideal = n * ((np.abs(n) * d).sum(1, keepdims=True) / 2 + 0.035)
    t = ideal + rng.normal(0, 0.03, size=(M, 3))
    a = -n + rng.normal(0, 0.35, size=(M, 3))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = rng.normal(size=(M, 3))
    b -= (b * a).sum(1, keepdims=True) * a
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    s = rng.uniform(0, math.pi / 2, size=(M, 1))
    theta = np.concatenate([t, a, b, s], axis=1)
    return vox, dims, view_index, theta, _label(theta, d).astype(np.float64)


@pytest.fixture(scope="module")
def data():
    return synthetic_trials(100, 60, seed=0)


@pytest.fixture(scope="module")
def trained(data):
    cfg = TrainConfig(
        epochs=15,
        batch_size=256,
        lr=5e-3,
        weight_decay=1e-2,
        seed=1,
        val_fraction=0.2,
        model=SMALL,
        num_threads=1,
    )
    seen: list[TrainProgress] = []
    model, report = train_grasp_model(*data, config=cfg, progress=seen.append)
    return model, report, seen, cfg


def test_training_learns_and_calibrates(data, trained) -> None:
    model, report, seen, cfg = trained
    y = data[4]
    assert 0.15 < y.mean() < 0.5  # the problem is balanced enough to be meaningful
    assert len(seen) == cfg.epochs and seen[-1].epoch == cfg.epochs
    assert report.n_train_views + report.n_val_views == 100
    assert report.n_train_trials + report.n_val_trials == len(y)
    assert report.train_loss[-1] < report.train_loss[0]
    assert report.val_after.roc_auc > 0.9, report.to_dict()
    assert report.val_after.ece <= 0.06, report.to_dict()
    assert report.val_after.brier <= report.val_before.brier + 5e-3  # T minimises NLL, not Brier
    assert report.prior_nll[-1] < report.prior_nll[0]
    # Fresh, unseen objects and grasps.
    vox2, dims2, vi2, theta2, y2 = synthetic_trials(30, 60, seed=99)
    z = predict_logits(model, vox2, dims2, vi2, theta2)
    test = evaluate_predictions(y2, 1.0 / (1.0 + np.exp(-z)))
    assert test.roc_auc > 0.9, test
    # The prior learned where successful grasps are: higher density on held-out successes than
    # on failures, and its samples succeed more often than the training proposals.
    lp = predict_prior_log_prob(model, vox2, dims2, vi2, theta2)
    assert np.all(np.isfinite(lp))
    assert roc_auc(y2, rankdata(lp) / lp.size) > 0.8
    sc = model.for_view(_box_view(np.random.default_rng(5)))
    samples = sc.sample(400, seed=0)
    assert samples.shape == (400, 10)
    frac = _label(samples.double().numpy(), sc.dims).mean()
    assert frac > y.mean(), frac


@pytest.mark.parametrize("mirror", [False, True])
def test_training_is_deterministic(data, mirror) -> None:
    vox, dims, vi, theta, y = data
    sel = vi < 20
    cfg = TrainConfig(epochs=2, batch_size=128, seed=4, model=SMALL, num_threads=1, mirror=mirror)
    args = (vox[:20], dims[:20], vi[sel], theta[sel], y[sel])
    model, report = train_grasp_model(*args, config=cfg)
    model2, report2 = train_grasp_model(*args, config=cfg)
    assert report2.train_loss == report.train_loss
    state2 = model2.state_dict()
    for k, v in model.state_dict().items():
        assert torch.equal(v, state2[k]), k
    model3, _ = train_grasp_model(*args, config=TrainConfig(epochs=2, seed=5, model=SMALL))
    assert not torch.equal(model3.classifier.trunk_fc.weight, model.classifier.trunk_fc.weight)


def test_mirror_training_learns(data) -> None:
    """With the mirror augmentation the synthetic problem (symmetric under both mirrors) is
    learned as well, and the augmentation changes what is learned."""
    cfg = TrainConfig(
        epochs=8,
        lr=5e-3,
        weight_decay=1e-2,
        seed=1,
        val_fraction=0.2,
        model=SMALL,
        num_threads=1,
        mirror=True,
    )
    model, _ = train_grasp_model(*data, config=cfg)
    vox2, dims2, vi2, theta2, y2 = synthetic_trials(30, 60, seed=99)
    z = predict_logits(model, vox2, dims2, vi2, theta2)
    assert evaluate_predictions(y2, 1.0 / (1.0 + np.exp(-z))).roc_auc > 0.85
    plain, _ = train_grasp_model(*data, config=dataclasses.replace(cfg, mirror=False))
    assert not torch.equal(plain.classifier.trunk_fc.weight, model.classifier.trunk_fc.weight)


def test_trained_model_save_load(tmp_path, data, trained) -> None:
    model, report, _, _ = trained
    path = tmp_path / "grasp.pt"
    model.save(path)
    loaded = GraspModel.load(path)
    assert loaded.meta["train_report"]["temperature"] == pytest.approx(report.temperature)
    vox, dims, vi, theta, _ = data
    np.testing.assert_array_equal(
        predict_logits(loaded, vox[:5], dims[:5], vi[:300], theta[:300]),
        predict_logits(model, vox[:5], dims[:5], vi[:300], theta[:300]),
    )


def test_fit_temperature_recovers_scale() -> None:
    rng = np.random.default_rng(0)
    z_true = rng.normal(0, 2.0, size=20000)
    y = rng.random(20000) < 1 / (1 + np.exp(-z_true))
    assert fit_temperature(3.0 * z_true, y) == pytest.approx(3.0, rel=0.05)
    assert fit_temperature(z_true, np.ones(10)) == 1.0


def test_bad_training_inputs() -> None:
    vox, dims, vi, theta, y = synthetic_trials(6, 5, seed=3)
    with pytest.raises(InputError, match="labels"):
        train_grasp_model(vox, dims, vi, theta, np.zeros_like(y), TrainConfig(model=SMALL))
    with pytest.raises(InputError, match="view_index"):
        train_grasp_model(vox, dims, vi + 10, theta, y, TrainConfig(model=SMALL))
    with pytest.raises(InputError, match="theta"):
        train_grasp_model(vox, dims, vi, theta[:, :9], y, TrainConfig(model=SMALL))
    with pytest.raises(InputError, match="voxels"):
        train_grasp_model(vox[:, :, :16], dims, vi, theta, y, TrainConfig(model=SMALL))
    with pytest.raises(InputError, match="epochs"):
        TrainConfig(epochs=0)


def _mirror_rows(flip_x: bool, flip_y: bool) -> np.ndarray:
    return np.diag([-1.0 if flip_x else 1.0, -1.0 if flip_y else 1.0, 1.0])


@pytest.mark.parametrize("flip", [(True, False), (False, True), (True, True)])
def test_mirror_views_is_the_mirrored_cloud(flip) -> None:
    """Mirroring a voxel grid equals voxelizing the mirrored cloud, cell for cell (points that
    lie exactly on a cell boundary aside: a margin in ``max_extent`` keeps them off)."""
    rng = np.random.default_rng(3)
    # an L-shaped cloud with a tab: no symmetry of its own
    pts = np.concatenate(
        [
            rng.uniform([-0.05, -0.02, 0.0], [0.05, 0.02, 0.08], (800, 3)),
            rng.uniform([0.02, 0.02, 0.0], [0.05, 0.06, 0.03], (300, 3)),
        ]
    )
    pts -= 0.5 * (pts.min(0) + pts.max(0))
    extent = 1.01 * float(np.max(pts.max(0) - pts.min(0)))
    vox = torch.from_numpy(voxelize(pts, max_extent=extent))[None]
    want = voxelize(pts @ _mirror_rows(*flip), max_extent=extent)
    flips = torch.tensor([flip])
    theta = torch.zeros(1, 10, dtype=torch.float64)
    got, _ = mirror_views(vox, theta, flips, torch.zeros(1, dtype=torch.long))
    assert got.shape == vox.shape
    assert torch.equal(got[0], torch.from_numpy(want))
    assert not torch.equal(got[0], vox[0])


@pytest.mark.parametrize("flip", [(True, False), (False, True), (True, True)])
def test_mirrored_grasp_is_the_same_hand_mirrored(flip) -> None:
    """The mirrored grasp puts the hand's points (palm and every finger link, at any preshape
    and flexion) where the mirror image of the original hand's points are: the hand is its own
    mirror image, with fingers 1 and 2 traded."""
    rng = np.random.default_rng(4)
    B = 16
    a = rng.normal(size=(B, 3))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = rng.normal(size=(B, 3))
    b -= (b * a).sum(1, keepdims=True) * a
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    t = rng.uniform(-0.1, 0.1, (B, 3))
    s = rng.uniform(0.0, math.pi / 2, (B, 1))
    theta = torch.from_numpy(np.concatenate([t, a, b, s], 1))
    flips = torch.tensor([flip] * B)
    _, theta_m = mirror_views(
        torch.zeros(B, 1, 4, 4, 4), theta, flips, torch.arange(B, dtype=torch.long)
    )
    assert torch.equal(theta_m[:, 9], theta[:, 9])
    M = torch.from_numpy(_mirror_rows(*flip))
    for proximal, distal in [(0.0, 0.0), (0.6, 0.4)]:
        hand = hand_points_palm(theta[:, 9], proximal=proximal, distal=distal).double()
        pts = torch.einsum("bij,bpj->bpi", grasp_to_matrix(theta)[:, :3, :3], hand)
        pts = pts + theta[:, None, 0:3]
        pts_m = torch.einsum("bij,bpj->bpi", grasp_to_matrix(theta_m)[:, :3, :3], hand)
        pts_m = pts_m + theta_m[:, None, 0:3]
        mirrored = pts @ M.T
        # the same point sets (in another order: the fingers trade places)
        d = torch.cdist(pts_m, mirrored).amin(2).amax()
        assert d < 1e-6, float(d)
        # and not trivially: the unmirrored hand is elsewhere
        assert torch.cdist(pts_m, pts).amin(2).amax() > 1e-3
