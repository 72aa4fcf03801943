"""Costs and constraints of the pick-and-place problem (paper Eq. 4) as small pure functions.

Each function maps batched tensors to batched tensors and is differentiable; the planner
(:mod:`app.planning.planner`) composes them into an objective and constraint vectors. Frames are
in the names: ``T_world_palm_grasp`` is the palm at the grasp, ``T_move`` is the rigid motion the
plan applies to the held object (``T_world_palm_place @ inv(T_world_palm_grasp)``).

Shapes: ``B`` starts, ``P`` points.
"""

from __future__ import annotations

import torch

__all__ = [
    "above_table",
    "inverse_rigid",
    "place_pose",
    "region_margins",
    "transform_points",
    "upright_residual",
]


def inverse_rigid(T: torch.Tensor) -> torch.Tensor:
    """Inverse of rigid transforms ``(B, 4, 4)``."""
    R = T[:, :3, :3].transpose(1, 2)
    out = torch.zeros_like(T)
    out[:, :3, :3] = R
    out[:, :3, 3] = -(R @ T[:, :3, 3:4])[..., 0]
    out[:, 3, 3] = 1.0
    return out


def transform_points(T: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """``T (B, 4, 4)`` applied to ``points (P, 3)`` or ``(B, P, 3)`` -> ``(B, P, 3)``."""
    if points.ndim == 2:
        return torch.einsum("bij,pj->bpi", T[:, :3, :3], points) + T[:, None, :3, 3]
    return torch.einsum("bij,bpj->bpi", T[:, :3, :3], points) + T[:, None, :3, 3]


def upright_residual(T_move: torch.Tensor) -> torch.Tensor:
    """``(B, 2)`` equality residual: the object keeps its up axis (same face down).

    The rotation of ``T_move`` must be a pure yaw, i.e. its third column is world z: the x and
    y components of that column are zero.
    """
    return T_move[:, :2, 2]


def place_pose(T_move: torch.Tensor, centroid_pick: torch.Tensor, yaw_pick: float) -> torch.Tensor:
    """``x_p (B, 3)``: (x, y) of the object cloud's centroid after the move and the yaw of the
    object frame (its yaw at pick plus the move's yaw)."""
    c = T_move[:, :3, :3] @ centroid_pick + T_move[:, :3, 3]
    yaw = yaw_pick + torch.atan2(T_move[:, 1, 0], T_move[:, 0, 0])
    return torch.stack([c[:, 0], c[:, 1], yaw], dim=1)


def region_margins(x_p: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
    """``(B, 4)`` inequality values (>= 0 inside): distances of ``x_p``'s xy to the region's
    edges ``lo (2,)``, ``hi (2,)``."""
    xy = x_p[:, :2]
    return torch.cat([xy - lo, hi - xy], dim=1)


def above_table(
    centres: torch.Tensor, radii: torch.Tensor, table_height: float, clearance: float = 0.0
) -> torch.Tensor:
    """``(B, S)`` inequality values: spheres ``centres (B, S, 3)``, ``radii (S,)`` clear of the
    table top by ``clearance``."""
    return centres[..., 2] - radii - table_height - clearance
