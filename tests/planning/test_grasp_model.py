"""Grasp model: object frame, voxels, grasp parameterisation, classifier, MDN prior."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from app.errors import InputError
from app.planning.grasp_model import (
    PRESHAPE_MAX,
    GraspModel,
    GraspModelConfig,
    ensemble_logit,
    grasp_to_matrix,
    matrix_to_grasp,
    normalize_grasp,
    object_frame,
    prepare_object_view,
    voxelize,
)


def box_cloud(
    dims: tuple[float, float, float],
    yaw: float,
    center_xy=(0.6, 0.1),
    n: int = 3000,
    seed: int = 0,
    faces: tuple[str, ...] = ("top", "-x", "-y"),
) -> np.ndarray:
    """Points on some faces of a box resting on z = 0, world frame ``(n, 3)``."""
    rng = np.random.default_rng(seed)
    dims_a = np.array(dims)
    u = rng.uniform(-0.5, 0.5, size=(n, 3)) * dims_a
    face = rng.integers(0, len(faces), size=n)
    for i, f in enumerate(faces):
        axis = {"x": 0, "y": 1, "top": 2}[f.lstrip("+-")]
        sign = -1.0 if f.startswith("-") else 1.0
        u[face == i, axis] = sign * dims_a[axis] / 2
    u[:, 2] += dims[2] / 2
    c, s = math.cos(yaw), math.sin(yaw)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return u @ R.T + np.array([center_xy[0], center_xy[1], 0.0])


ALL_SIDES = ("top", "-x", "+x", "-y", "+y")


def random_theta(n: int, seed: int = 0, dtype=torch.float64) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    t = (torch.rand(n, 3, generator=g, dtype=dtype) - 0.5) * 0.3
    a = torch.randn(n, 3, generator=g, dtype=dtype)
    b = torch.randn(n, 3, generator=g, dtype=dtype)
    s = torch.rand(n, 1, generator=g, dtype=dtype) * PRESHAPE_MAX
    return normalize_grasp(torch.cat([t, a, b, s], dim=1))


SMALL = GraspModelConfig(
    conv_channels=(4, 8, 8),
    trunk_hidden=32,
    grasp_hidden=(16,),
    head_hidden=(32, 16),
    mdn_hidden=32,
    mdn_components=3,
)


# ---------------------------------------------------------------------------------------------
# Object frame and voxels
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("yaw", [0.3, 2.0, -1.2])
def test_object_frame_recovers_box_pose(yaw: float) -> None:
    dims = (0.16, 0.06, 0.21)
    pts = box_cloud(dims, yaw, faces=ALL_SIDES)
    T, d = object_frame(pts)
    R = T[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(R[:, 2], [0, 0, 1], atol=1e-12)
    x_true = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    assert abs(R[:, 0] @ x_true) > 0.999  # principal axis = long side
    assert R[0, 0] >= 0.0  # sign rule
    np.testing.assert_allclose(d, dims, atol=2e-3)
    np.testing.assert_allclose(T[:3, 3], [0.6, 0.1, dims[2] / 2], atol=2e-3)
    # A partial view (top and two sides) biases the PCA a little, not much.
    T_partial, _ = object_frame(box_cloud(dims, yaw))
    assert abs(T_partial[:3, 0] @ x_true) > 0.99


def test_object_frame_sign_rule_and_tie() -> None:
    # Long axis exactly along world y: x has zero world-x component, so it must point to +y.
    grid = np.stack(np.meshgrid(np.linspace(-0.025, 0.025, 6), np.linspace(-0.1, 0.1, 21)), -1)
    pts = np.concatenate([grid.reshape(-1, 2), np.full((126, 1), 0.1)], axis=1)
    T, _ = object_frame(pts)
    np.testing.assert_allclose(T[:3, 0], [0.0, 1.0, 0.0], atol=1e-12)
    # Any yaw of the same box gives an x axis with a non-negative world-x component.
    for yaw in np.linspace(-3.0, 3.0, 13):
        Ty, _ = object_frame(box_cloud((0.05, 0.2, 0.1), yaw, faces=ALL_SIDES))
        assert Ty[0, 0] >= 0.0
        assert abs(Ty[:3, 0] @ [-math.sin(yaw), math.cos(yaw), 0.0]) > 0.999


def test_object_frame_rejects_bad_clouds() -> None:
    with pytest.raises(InputError, match="points_world"):
        object_frame(np.zeros((2, 3)))
    with pytest.raises(InputError, match="points_world"):
        object_frame(np.zeros((10, 2)))
    bad = np.ones((10, 3))
    bad[3, 1] = np.nan
    with pytest.raises(InputError):
        object_frame(bad)
    with pytest.raises(InputError, match="extent"):
        voxelize(np.ones((10, 3)))


def test_voxelize_is_centred_with_margin() -> None:
    view = prepare_object_view(box_cloud((0.16, 0.06, 0.21), 0.7))
    vox = view.voxels
    assert vox.shape == (1, 32, 32, 32) and vox.dtype == np.float32
    assert set(np.unique(vox)) <= {0.0, 1.0}
    occ = np.argwhere(vox[0] > 0)
    lo, hi = occ.min(axis=0), occ.max(axis=0)
    # Largest extent (z, 0.21 m) spans 26 cells: indices 3..29 (29 only for the exact max point).
    assert lo[2] == 3 and hi[2] in (28, 29)
    assert np.all(lo >= 3) and np.all(hi <= 29)
    # The x extent 0.16 -> ~19.8 cells, centred.
    assert abs((lo[0] + hi[0]) / 2 - 15.5) <= 1.0
    # Points in the object frame are centred on the bbox.
    bb = view.points_obj.max(axis=0) + view.points_obj.min(axis=0)
    np.testing.assert_allclose(bb, 0.0, atol=1e-9)


# ---------------------------------------------------------------------------------------------
# Grasp parameterisation
# ---------------------------------------------------------------------------------------------


def test_grasp_matrix_round_trip() -> None:
    theta = random_theta(50)
    T = grasp_to_matrix(theta)
    assert T.shape == (50, 4, 4)
    R = T[:, :3, :3]
    eye = torch.eye(3, dtype=theta.dtype).expand(50, 3, 3)
    torch.testing.assert_close(R.transpose(1, 2) @ R, eye)
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(50, dtype=theta.dtype))
    torch.testing.assert_close(
        T[:, 3], torch.tensor([0, 0, 0, 1.0], dtype=theta.dtype).expand(50, 4)
    )
    back = matrix_to_grasp(T, theta[:, 9])
    torch.testing.assert_close(back, theta)
    # normalize_grasp makes unnormalised axes orthonormal and is idempotent.
    raw = theta.clone()
    raw[:, 3:6] *= 3.0
    raw[:, 6:9] += 0.5 * raw[:, 3:6]
    n1 = normalize_grasp(raw)
    torch.testing.assert_close(normalize_grasp(n1), n1)
    torch.testing.assert_close(n1, theta)


# ---------------------------------------------------------------------------------------------
# Classifier, prior, scorer
# ---------------------------------------------------------------------------------------------


def _scorer(dtype=torch.float32, config: GraspModelConfig = SMALL):
    torch.manual_seed(0)
    model = GraspModel(config).to(dtype)
    # Non-trivial normalisation buffers, as training sets them.
    model.classifier.theta_std.fill_(0.5)
    model.classifier.dims_mean.fill_(0.1)
    model.classifier.temperature.fill_(1.5)
    model.prior.theta_std.fill_(0.7)
    return model, model.for_object(box_cloud((0.09, 0.04, 0.175), 0.4))


def test_acceptance_gradients_match_finite_differences() -> None:
    """Acceptance: d log F / d theta and d log prior / d theta match finite differences."""
    _, sc = _scorer(torch.float64)
    theta = random_theta(6, seed=3).requires_grad_(True)
    assert torch.autograd.gradcheck(sc.log_success, (theta,), eps=1e-6, atol=1e-6, rtol=1e-4)
    assert torch.autograd.gradcheck(sc.log_prior, (theta,), eps=1e-6, atol=1e-6, rtol=1e-4)
    # Through the world-frame conversion too (what a planner differentiates).
    T_world_palm = sc._T_world_obj @ grasp_to_matrix(theta.detach())
    T_world_palm.requires_grad_(True)
    s = theta.detach()[:, 9]

    def logf_world(T: torch.Tensor) -> torch.Tensor:
        return sc.log_success(sc.theta_from_world(T, s))

    assert torch.autograd.gradcheck(logf_world, (T_world_palm,), eps=1e-6, atol=1e-6, rtol=1e-4)
    # Manual central difference on one coordinate, in plain numbers.
    th = theta.detach()
    (g,) = torch.autograd.grad(sc.log_success(th.requires_grad_(True)).sum(), th)
    h = 1e-6
    e = torch.zeros_like(th)
    e[:, 1] = h
    fd = (sc.log_success(th + e) - sc.log_success(th - e)) / (2 * h)
    torch.testing.assert_close(g[:, 1], fd, atol=1e-6, rtol=1e-4)


def test_theta_world_round_trip_and_dtypes() -> None:
    _, sc = _scorer()
    theta = random_theta(20, seed=1)
    T_world_palm, s = sc.world_from_theta(theta)
    back = sc.theta_from_world(T_world_palm, s)
    torch.testing.assert_close(back, theta)
    # The palm position in the world is the object frame applied to t.
    p = sc.T_world_obj[:3, :3] @ theta[0, :3].numpy() + sc.T_world_obj[:3, 3]
    np.testing.assert_allclose(T_world_palm[0, :3, 3].numpy(), p, atol=1e-12)
    out = sc.log_success(theta)
    assert out.dtype == torch.float64 and out.shape == (20,)
    assert torch.all(out <= 0)
    torch.testing.assert_close(sc.success(theta), out.exp())
    assert sc.log_prior(theta.float()).dtype == torch.float32


def test_trunk_once_equals_full_forward() -> None:
    model, sc = _scorer()
    model.eval()
    theta = random_theta(16, seed=2).float()
    vox = torch.as_tensor(sc.view.voxels).expand(16, 1, 32, 32, 32)
    dims = torch.as_tensor(sc.view.dims, dtype=torch.float32).expand(16, 3)
    with torch.no_grad():
        full = model.classifier(vox, dims, theta)
        feats = model.classifier.encode(vox[:1], dims[:1])
        per_grasp = model.classifier.head(feats.expand(16, -1), theta)
    assert full.shape == (16,)
    torch.testing.assert_close(sc.logit(theta), full, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(per_grasp, full, atol=1e-5, rtol=1e-5)
    # The scorer's per-object constants (the head's object term, the prior's mixture), computed
    # once, give the values computed from the features at every call, to the bit.
    with torch.no_grad():
        f0 = sc.features[0]
        assert torch.equal(sc.logit(theta), model.classifier.head(f0, theta))
        assert torch.equal(sc.log_prior(theta), model.prior.log_prob(f0, theta))
    # The scorer is independent of later changes to the model (it holds a frozen copy).
    with torch.no_grad():
        model.classifier.head_rest[-1].bias.add_(1.0)
        model.prior.out.bias.add_(1.0)
    torch.testing.assert_close(sc.logit(theta), full, atol=1e-5, rtol=1e-5)
    assert not torch.equal(sc.log_prior(theta), model.prior.log_prob(f0, theta))


def test_save_load_round_trip(tmp_path) -> None:
    model, sc = _scorer()
    model.meta = {"note": "test", "auc": 0.9}
    path = tmp_path / "m" / "grasp.pt"
    model.save(path)
    loaded = GraspModel.load(path)
    assert loaded.config == SMALL and loaded.meta == model.meta
    sc2 = loaded.for_object(box_cloud((0.09, 0.04, 0.175), 0.4))
    theta = random_theta(32, seed=5).float()
    # Equal up to float rounding (the thread count other tests set may change summation order).
    assert torch.allclose(sc2.logit(theta), sc.logit(theta), rtol=0, atol=1e-5)
    assert torch.allclose(sc2.log_prior(theta), sc.log_prior(theta), rtol=0, atol=1e-4)
    assert torch.allclose(sc2.sample(8, seed=3), sc.sample(8, seed=3), rtol=0, atol=1e-5)
    # The default architecture's file stays small.
    big = tmp_path / "default.pt"
    GraspModel().save(big)
    assert big.stat().st_size < 20e6
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a model")
    with pytest.raises(InputError, match="path"):
        GraspModel.load(bad)
    with pytest.raises(InputError, match="path"):
        GraspModel.load(tmp_path / "missing.pt")


# ---------------------------------------------------------------------------------------------
# Palm-frame cells (local_points > 0)
# ---------------------------------------------------------------------------------------------

LOCAL = GraspModelConfig(**{**SMALL.to_dict(), "local_points": 64, "local_probes": 6})


def _local_scorer(dtype=torch.float64):
    torch.manual_seed(1)
    model = GraspModel(LOCAL).to(dtype).eval()
    with torch.no_grad():  # probes where the cells are, so that the kernels see some
        model.classifier.probes.copy_(0.04 * torch.randn(6, 3, dtype=dtype))
    return model, model.for_object(box_cloud((0.09, 0.04, 0.175), 0.4))


def test_local_cells_are_the_views_occupied_cells() -> None:
    model, sc = _local_scorer()
    vox = torch.as_tensor(sc.view.voxels, dtype=torch.float64)[None]
    dims = torch.as_tensor(sc.view.dims)[None]
    cells, mask = model.classifier.local_cells(vox, dims)
    assert cells.shape == (1, 64, 3) and mask.shape == (1, 64)
    n_occ = int(sc.view.voxels.sum())
    assert n_occ > 64 and int(mask.sum()) == 64
    # Each cell centre falls back into an occupied voxel, no cell twice.
    g, voxel = 32, float(sc.view.dims.max()) / 26.0
    idx = np.floor(cells[0].numpy() / voxel + g / 2).astype(int)
    assert np.all(sc.view.voxels[0, idx[:, 0], idx[:, 1], idx[:, 2]] == 1.0)
    assert len({tuple(i) for i in idx}) == 64
    # The same voxels give the same cells in another model (fixed priority, not the weights).
    other = GraspModel(LOCAL).double()
    torch.testing.assert_close(other.classifier.local_cells(vox, dims)[0], cells)
    # Fewer occupied cells than asked: all of them, the rest masked out.
    sparse = torch.zeros_like(vox)
    sparse[0, 0, 16, 16, 16] = sparse[0, 0, 3, 20, 9] = 1.0
    c2, m2 = model.classifier.local_cells(sparse, dims)
    assert int(m2.sum()) == 2
    np.testing.assert_allclose(
        np.sort(c2[0][m2[0] > 0].numpy(), axis=0),
        np.sort((np.array([[16, 16, 16], [3, 20, 9]]) + 0.5 - 16) * voxel, axis=0),
    )


def test_local_features_count_cells_near_each_probe() -> None:
    """The head reads log(1 + sum_cells (1 - d^2/r^2)_+^2) per probe, d in the palm frame."""
    model, sc = _local_scorer()
    clf = model.classifier
    theta = random_theta(5, seed=7)
    theta[:, 0:3] *= 0.2  # palms among the object's cells
    feats = sc.features[0]
    got = clf._local(feats, theta).detach().numpy()
    D0, P = clf.feature_dim, LOCAL.local_points
    cells = feats[D0 : D0 + 3 * P].reshape(P, 3).numpy()
    T = grasp_to_matrix(theta).numpy()
    probes = clf.probes.detach().numpy()
    r = np.exp(clf.log_radius.detach().numpy())
    for b in range(5):
        p_palm = (cells - T[b, :3, 3]) @ T[b, :3, :3]
        d2 = ((p_palm[:, None, :] - probes[None]) ** 2).sum(-1)
        want = np.log1p((np.clip(1 - d2 / r**2, 0, None) ** 2).sum(0))
        np.testing.assert_allclose(got[b], want, rtol=1e-9, atol=1e-12)
    assert np.any(got > 0.1)  # some probes see cells: the check above is not all zeros
    # A grasp moved away from the object sees nothing.
    far = theta.clone()
    far[:, 0:3] += 1.0
    assert float(clf._local(feats, far).detach().abs().max()) == 0.0


def test_local_scorer_gradients_save_load_and_ensemble(tmp_path) -> None:
    model, sc = _local_scorer()
    theta = random_theta(6, seed=3)
    theta[:, 0:3] *= 0.2  # palms among the object's cells: the kernels' gradients count
    with torch.no_grad():
        assert float(model.classifier._local(sc.features[0], theta).amax()) > 0.1
    theta.requires_grad_(True)
    assert torch.autograd.gradcheck(sc.log_success, (theta,), eps=1e-6, atol=1e-6, rtol=1e-4)
    th = theta.detach()
    # The palm-frame cells change the score: the same model without their term scores otherwise.
    with torch.no_grad():
        full = sc.logit(th)
        u = (th - model.classifier.theta_mean) / model.classifier.theta_std
        h = model.classifier.head_obj(sc.features[0, : model.classifier.feature_dim])
        h = h + model.classifier.head_grasp(model.classifier.grasp_mlp(u))
        without = model.classifier.head_rest(torch.relu(h)).squeeze(-1)
    assert not torch.allclose(full, without)
    # The prior reads the trunk features only.
    torch.testing.assert_close(
        sc.log_prior(th), model.prior.log_prob(sc.features[0, : model.prior.feature_dim], th)
    )
    path = tmp_path / "local.pt"
    model.save(path)
    loaded = GraspModel.load(path)
    assert loaded.config == LOCAL
    cloud = box_cloud((0.09, 0.04, 0.175), 0.4)
    torch.testing.assert_close(loaded.for_object(cloud).logit(th.float()), full.float())
    # An ensemble of such models scores the mean of its members' probabilities.
    other = GraspModel(LOCAL).double().eval()
    ens = GraspModel.ensemble_of([model, other])
    want = (sc.success(th) + other.for_object(cloud).success(th)) / 2
    torch.testing.assert_close(ens.for_object(cloud).success(th), want)


def test_ensemble_logit_is_the_mean_probability() -> None:
    z = torch.tensor(
        [[2.0, -30.0, 0.3, 40.0], [-1.0, -35.0, 0.3, 45.0], [0.5, -32.0, -2.0, 38.0]],
        dtype=torch.float64,
    )
    want = torch.sigmoid(z).mean(0)
    got = torch.sigmoid(ensemble_logit(z))
    torch.testing.assert_close(got[[0, 2]], want[[0, 2]])
    # Sure members stay finite and keep their order of magnitude (no rounding to 0 or 1).
    assert torch.all(torch.isfinite(ensemble_logit(z)))
    assert -36.0 < float(ensemble_logit(z)[1]) < -30.0 and 38.0 < float(ensemble_logit(z)[3]) < 45.0
    torch.testing.assert_close(torch.nn.functional.logsigmoid(ensemble_logit(z)), want.log())
    torch.testing.assert_close(ensemble_logit(z[:1]), z[0])
    zz = z.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(ensemble_logit, (zz,), eps=1e-6, atol=1e-6, rtol=1e-4)


def _member(seed: int, dtype=torch.float64) -> GraspModel:
    torch.manual_seed(seed)
    m = GraspModel(SMALL).to(dtype)
    m.classifier.temperature.fill_(1.0 + 0.2 * seed)
    m.meta = {"seed": seed}
    return m.eval()


def test_ensemble_scores_the_mean_of_its_members(tmp_path) -> None:
    members = [_member(s) for s in (0, 1, 2)]
    ens = GraspModel.ensemble_of(members)
    assert len(ens.members) == 3 and ens.meta["ensemble"] == [{"seed": 0}, {"seed": 1}, {"seed": 2}]
    cloud = box_cloud((0.09, 0.04, 0.175), 0.4)
    theta = random_theta(12, seed=4)
    scorers = [m.for_object(cloud) for m in members]
    sc = ens.for_object(cloud)
    assert sc.features.shape == (3, members[0].classifier.feature_dim)
    want = torch.stack([s.success(theta) for s in scorers]).mean(0)
    torch.testing.assert_close(sc.success(theta), want)
    torch.testing.assert_close(sc.log_success(theta), want.log())
    assert not torch.allclose(scorers[0].success(theta), want)  # the members differ
    # The prior is the first member's; the gradient is the mean probability's.
    torch.testing.assert_close(sc.log_prior(theta), scorers[0].log_prior(theta))
    th = theta.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(sc.log_success, (th,), eps=1e-6, atol=1e-6, rtol=1e-4)
    # Saved and loaded as one file; a single model's file loads as one member.
    path = tmp_path / "ens.pt"
    ens.save(path)
    loaded = GraspModel.load(path)
    assert len(loaded.members) == 3
    torch.testing.assert_close(loaded.for_object(cloud).success(theta), want, rtol=0, atol=1e-6)
    members[1].save(tmp_path / "one.pt")
    assert len(GraspModel.load(tmp_path / "one.pt").members) == 1
    # Evaluation on trial data (what `pnp grasp eval` reports) scores the ensemble too.
    from app.planning.grasp_training import predict_logits

    vox = sc.view.voxels[None].astype(np.float32)
    z = predict_logits(
        ens.float(), vox, sc.view.dims[None], np.zeros(12, dtype=np.int64), theta.float()
    )
    np.testing.assert_allclose(1 / (1 + np.exp(-z)), want.numpy(), atol=1e-4)


def test_ensemble_of_refuses_what_it_cannot_join() -> None:
    with pytest.raises(InputError, match="models"):
        GraspModel.ensemble_of([])
    other = GraspModel(GraspModelConfig(conv_channels=(4, 8, 8), trunk_hidden=16)).double()
    with pytest.raises(InputError, match="architecture"):
        GraspModel.ensemble_of([_member(0), other])
    with pytest.raises(InputError, match="already an ensemble"):
        GraspModel.ensemble_of([GraspModel.ensemble_of([_member(0), _member(1)]), _member(2)])
    with pytest.raises(InputError, match="members"):
        GraspModel(SMALL, members=0)


def test_mdn_density_matches_torch_distributions() -> None:
    model, sc = _scorer(torch.float64)
    prior = sc.model.prior
    log_w, mu, L = prior.mixture(sc.features[0])
    K = model.config.mdn_components
    assert log_w.shape == (K,) and mu.shape == (K, 10) and L.shape == (K, 10, 10)
    assert torch.all(torch.diagonal(L, dim1=-2, dim2=-1) > 0)
    assert torch.all(torch.triu(L, diagonal=1) == 0)
    std, mean = prior.theta_std, prior.theta_mean
    ref = torch.distributions.MixtureSameFamily(
        torch.distributions.Categorical(logits=log_w),
        torch.distributions.MultivariateNormal(mu * std + mean, scale_tril=L * std[:, None]),
    )
    theta = random_theta(40, seed=7)
    torch.testing.assert_close(sc.log_prior(theta), ref.log_prob(theta))
    # Per-grasp features (B, D) take the batched path and agree.
    feats = sc.features[0].expand(40, -1)
    torch.testing.assert_close(prior.log_prob(feats, theta), ref.log_prob(theta))


def test_mdn_samples_are_valid_and_seeded() -> None:
    _, sc = _scorer()
    th = sc.sample(500, seed=11)
    assert th.shape == (500, 10)
    assert torch.all(torch.isfinite(th))
    a, b, s = th[:, 3:6], th[:, 6:9], th[:, 9]
    torch.testing.assert_close(a.norm(dim=1), torch.ones(500))
    torch.testing.assert_close(b.norm(dim=1), torch.ones(500))
    assert (a * b).sum(dim=1).abs().max() < 1e-5
    assert torch.all((s >= 0) & (s <= PRESHAPE_MAX))
    assert torch.allclose(sc.sample(500, seed=11), th, rtol=0, atol=1e-5)
    assert not torch.equal(sc.sample(500, seed=12), th)
    assert torch.all(torch.isfinite(sc.log_prior(th)))
    with pytest.raises(InputError):
        sc.sample(0)
    with pytest.raises(InputError, match="theta"):
        sc.log_success(torch.zeros(3, 9))


def test_config_validation() -> None:
    with pytest.raises(InputError, match="mdn_components"):
        GraspModelConfig(mdn_components=1)
    with pytest.raises(InputError, match="grid"):
        GraspModelConfig(grid=30)
    for bad in ({"local_points": -1}, {"local_points": 8, "local_probes": 0}):
        with pytest.raises(InputError, match=next(iter(bad)) if len(bad) == 1 else "local_probes"):
            GraspModelConfig(**bad)
    with pytest.raises(InputError, match="local_radius"):
        GraspModelConfig(local_radius=0.0)
    cfg = GraspModelConfig(conv_channels=(4, 8))
    assert GraspModelConfig.from_dict(cfg.to_dict()) == cfg
