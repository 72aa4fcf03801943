"""Tests of app.planning.placement."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from app.errors import InputError
from app.planning.placement import GaussianTargetLikelihood, PlacementLikelihood, wrap_angle
from app.types import SE2


def test_values_and_peak_at_target() -> None:
    H = GaussianTargetLikelihood((0.6, 0.2, 0.5), alpha=10.0)
    x = torch.tensor([[0.6, 0.2, 0.5], [0.7, 0.2, 0.5], [0.6, 0.0, 0.6]], dtype=torch.float64)
    lp = H.log_prob(x)
    np.testing.assert_allclose(lp.numpy(), [0.0, -0.5 * 10 * 0.01, -0.5 * 10 * (0.04 + 0.01)])
    p = H.prob(x)
    assert p[0].item() == 1.0 and torch.all(p[1:] < 1.0) and torch.all(p > 0.0)
    assert isinstance(H, PlacementLikelihood)


def test_yaw_wraps_across_pi() -> None:
    H = GaussianTargetLikelihood(SE2(0.0, 0.0, math.pi - 0.1), alpha=2.0)
    e = H.error(torch.tensor([[0.0, 0.0, -math.pi + 0.1]], dtype=torch.float64))
    assert e[0, 2].item() == pytest.approx(0.2)
    assert H.log_prob(torch.tensor([[0.0, 0.0, -math.pi + 0.1]])).item() == pytest.approx(
        -0.5 * 2.0 * 0.04, rel=1e-5
    )
    w = wrap_angle(torch.tensor([math.pi, -math.pi, 3 * math.pi, 0.5, -7.0], dtype=torch.float64))
    np.testing.assert_allclose(w.numpy(), [math.pi, math.pi, math.pi, 0.5, -7.0 + 2 * math.pi])


def test_gradient_matches_analytic() -> None:
    alpha = 3.0
    t = np.array([0.5, -0.1, 3.0])
    H = GaussianTargetLikelihood(t, alpha)
    x = torch.tensor([[0.4, 0.1, -3.0], [0.55, -0.2, 2.0]], dtype=torch.float64, requires_grad=True)
    H.log_prob(x).sum().backward()
    d = x.detach().numpy() - t
    d[:, 2] = (d[:, 2] + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(x.grad.numpy(), -alpha * d, atol=1e-12)
    assert torch.autograd.gradcheck(H.log_prob, (x.detach().clone().requires_grad_(True),))


def test_yaw_symmetry() -> None:
    H2 = GaussianTargetLikelihood((0.0, 0.0, 0.3), alpha=1.0, yaw_symmetry=2)
    x = torch.tensor(
        [[0.0, 0.0, 0.3 + math.pi], [0.0, 0.0, 0.3 + math.pi / 2]], dtype=torch.float64
    )
    lp = H2.log_prob(x)
    assert lp[0].item() == pytest.approx(0.0, abs=1e-12)
    assert lp[1].item() == pytest.approx(-0.5 * (math.pi / 2) ** 2)
    H1 = GaussianTargetLikelihood((0.0, 0.0, 0.3), alpha=1.0)
    assert H1.log_prob(x[:1]).item() == pytest.approx(-0.5 * math.pi**2)


@pytest.mark.parametrize("alpha", [0.0, -1.0, float("nan"), float("inf"), "a"])
def test_bad_alpha(alpha) -> None:
    with pytest.raises(InputError) as e:
        GaussianTargetLikelihood((0.0, 0.0, 0.0), alpha)
    assert e.value.field == "alpha"


@pytest.mark.parametrize("target", [(0.0, float("nan"), 0.0), (0.0, 0.0, float("inf")), (1.0, 2.0)])
def test_bad_target(target) -> None:
    with pytest.raises(InputError) as e:
        GaussianTargetLikelihood(target, 1.0)
    assert e.value.field == "target"


def test_bad_shapes_and_symmetry() -> None:
    H = GaussianTargetLikelihood((0.0, 0.0, 0.0), 1.0)
    with pytest.raises(InputError) as e:
        H.log_prob(torch.zeros(3))
    assert e.value.field == "x_p"
    with pytest.raises(InputError) as e:
        GaussianTargetLikelihood((0.0, 0.0, 0.0), 1.0, yaw_symmetry=0)
    assert e.value.field == "yaw_symmetry"
