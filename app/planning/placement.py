"""Placement likelihoods H(x_p) over planar placements (paper Sec. III-A, Eq. 5).

A placement ``x_p`` is SE(2): ``(x, y, yaw)`` of the object cloud's centroid on the table, world
frame, metres and radians. A likelihood maps a batch ``(B, 3)`` of placements to ``(B,)`` log
values, differentiably (torch autograd), so the solver can use ``-log H`` in its objective.
"""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

import numpy as np
import torch

from app.errors import InputError
from app.types import SE2

__all__ = ["GaussianTargetLikelihood", "PlacementLikelihood", "wrap_angle"]


@runtime_checkable
class PlacementLikelihood(Protocol):
    """Anything that scores placements: analytic targets now, learned models later."""

    def log_prob(self, x_p: torch.Tensor) -> torch.Tensor:
        """Log-likelihood ``(B,)`` of placements ``x_p`` ``(B, 3)`` (x, y, yaw); differentiable."""
        ...


def wrap_angle(a: torch.Tensor) -> torch.Tensor:
    """Angles wrapped to ``(-pi, pi]`` (same shape; gradient 1 almost everywhere)."""
    return math.pi - torch.remainder(math.pi - a, 2.0 * math.pi)


class GaussianTargetLikelihood:
    """``H = exp(-0.5 * alpha * ||e||^2)`` with ``e = (x - x_t, y - y_t, wrap(yaw - yaw_t))``.

    Unnormalised: ``H`` lies in ``(0, 1]`` and is 1 exactly at the target. With
    ``yaw_symmetry = n`` the object looks the same after a turn of ``2 pi / n`` (2 for a box
    turned by 180 degrees, 4 for a square one), so the yaw error is taken to the nearest
    equivalent target yaw: ``e_yaw = wrap(n * (yaw - yaw_t)) / n``, in ``(-pi/n, pi/n]``.

    Args:
        target: ``(3,)`` target placement ``(x_t, y_t, yaw_t)`` or an :class:`SE2`.
        alpha: precision (> 0, finite); larger prefers placements closer to the target.
        yaw_symmetry: order ``n >= 1`` of the object's rotational symmetry about z.
    """

    def __init__(
        self,
        target: SE2 | np.ndarray | tuple[float, float, float],
        alpha: float,
        yaw_symmetry: int = 1,
    ) -> None:
        t = target.as_array() if isinstance(target, SE2) else np.asarray(target, dtype=np.float64)
        if t.shape != (3,):
            raise InputError("target", f"expected (x, y, yaw), got shape {t.shape}")
        if not np.all(np.isfinite(t)):
            raise InputError("target", f"must be finite numbers, got {t.tolist()}")
        try:
            a = float(alpha)
        except (TypeError, ValueError):
            raise InputError("alpha", f"must be a number > 0, got {alpha!r}") from None
        if not (math.isfinite(a) and a > 0.0):
            raise InputError("alpha", f"must be a finite number > 0, got {alpha}")
        if isinstance(yaw_symmetry, bool) or int(yaw_symmetry) != yaw_symmetry or yaw_symmetry < 1:
            raise InputError("yaw_symmetry", f"must be an integer >= 1, got {yaw_symmetry}")
        self.target = t
        self.alpha = a
        self.yaw_symmetry = int(yaw_symmetry)

    def error(self, x_p: torch.Tensor) -> torch.Tensor:
        """SE(2) error ``(B, 3)`` of placements ``x_p`` ``(B, 3)`` to the target."""
        if not isinstance(x_p, torch.Tensor):
            x_p = torch.as_tensor(np.asarray(x_p, dtype=np.float64))
        if x_p.ndim != 2 or x_p.shape[1] != 3:
            raise InputError(
                "x_p", f"expected (B, 3) placements (x, y, yaw), got {tuple(x_p.shape)}"
            )
        t = torch.as_tensor(self.target, dtype=x_p.dtype, device=x_p.device)
        d = x_p - t
        n = self.yaw_symmetry
        e_yaw = wrap_angle(n * d[:, 2]) / n
        return torch.cat([d[:, :2], e_yaw[:, None]], dim=1)

    def log_prob(self, x_p: torch.Tensor) -> torch.Tensor:
        """``log H`` ``(B,)`` = ``-0.5 * alpha * ||e||^2`` (<= 0, 0 at the target)."""
        e = self.error(x_p)
        return -0.5 * self.alpha * (e**2).sum(dim=1)

    def prob(self, x_p: torch.Tensor) -> torch.Tensor:
        """``H`` ``(B,)`` in ``(0, 1]``."""
        return torch.exp(self.log_prob(x_p))
