"""Learned grasp-success model of the Reflex hand (after Lu et al. 2020).

Pieces, all pure torch/numpy:

* :func:`object_frame`: the object-centred frame of a partial-view cloud ``Z_O``: z = world z,
  x = principal axis of the xy footprint, origin = centre of the points' bounding box in that
  yawed frame. Also gives the object dims (that box's extent).
* The grasp configuration ``theta`` ``(10,)``: ``[t (3), a (3), b (3), s (1)]`` = palm origin in
  the object frame, palm z axis (approach, unit), palm x axis (unit, orthogonal to a), preshape
  in [0, pi/2]. :func:`grasp_to_matrix`, :func:`matrix_to_grasp`, :func:`normalize_grasp`.
* :func:`voxelize`: 32^3 occupancy in the object frame, voxel = max extent / 26, centred.
* :class:`GraspClassifier`: 3-D conv trunk over the voxels (+ object dims) -> features; grasp MLP;
  head -> logit of success. The trunk runs once per object, the head is batched over grasps.
  Optionally (``GraspModelConfig.local_points``) the head also counts the view's occupied cells
  near learned points of each grasp's palm frame.
* :class:`GraspPrior`: a mixture density network (K full-covariance Gaussians) over ``theta`` on
  the trunk features, trained on successful grasps only.
* :class:`GraspModel`: both, with save/load, and :meth:`GraspModel.for_object` returning an
  :class:`ObjectGraspScorer` for a planner (log F, prior, samples, world-frame conversions).
"""

from __future__ import annotations

import copy
import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from app.errors import InputError

__all__ = [
    "PRESHAPE_MAX",
    "THETA_DIM",
    "GraspClassifier",
    "GraspModel",
    "GraspModelConfig",
    "GraspPrior",
    "ObjectGraspScorer",
    "ObjectView",
    "grasp_to_matrix",
    "matrix_to_grasp",
    "normalize_grasp",
    "object_frame",
    "prepare_object_view",
    "voxelize",
    "voxelize_many",
]

THETA_DIM = 10
PRESHAPE_MAX = math.pi / 2.0
VOXELS_PER_EXTENT = 26.0
_FORMAT = "pnp-grasp-model/1"


# --------------------------------------------------------------------------------------------
# Object frame and voxels
# --------------------------------------------------------------------------------------------


def _check_points(points: np.ndarray, name: str) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(name, f"expected an (N, 3) point cloud, got shape {pts.shape}")
    if pts.shape[0] < 3:
        raise InputError(name, f"the object cloud has {pts.shape[0]} points; need at least 3")
    if not np.all(np.isfinite(pts)):
        raise InputError(name, "the object cloud contains NaN or infinite points")
    return pts


def object_frame(points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Object-centred frame of a partial-view object cloud.

    Args:
        points_world: ``(N, 3)`` object points in the world frame (z up; the object on a table).

    Returns:
        ``(T_world_objframe (4, 4), dims (3,))``: z axis = world z; x axis = principal axis of the
        points' xy footprint (PCA), signed so that its world-x component is >= 0 (ties: world-y
        >= 0); origin = centre of the points' axis-aligned bounding box in that yawed frame;
        ``dims`` = that bounding box's extent along (x, y, z), metres.
    """
    pts = _check_points(points_world, "points_world")
    xy = pts[:, :2] - pts[:, :2].mean(axis=0)
    cov = xy.T @ xy / pts.shape[0]
    _, vecs = np.linalg.eigh(cov)  # ascending eigenvalues
    x2 = vecs[:, 1]
    if x2[0] < -1e-12 or (abs(x2[0]) <= 1e-12 and x2[1] < 0.0):
        x2 = -x2
    x_axis = np.array([x2[0], x2[1], 0.0])
    x_axis /= np.linalg.norm(x_axis)
    z_axis = np.array([0.0, 0.0, 1.0])
    y_axis = np.cross(z_axis, x_axis)
    R = np.stack([x_axis, y_axis, z_axis], axis=1)
    local = pts @ R  # rows: R^T p
    lo, hi = local.min(axis=0), local.max(axis=0)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = R @ (0.5 * (lo + hi))
    return T, hi - lo


def voxelize(points_obj: np.ndarray, grid: int = 32, max_extent: float | None = None) -> np.ndarray:
    """Occupancy grid of an object cloud in its object frame.

    The voxel size is ``max_extent / 26`` (``max_extent`` defaults to the largest extent of the
    points' bounding box) and the grid is centred on the object frame's origin, so a cloud
    centred there leaves a margin of ``(grid - 26) / 2`` voxels on each side.

    Args:
        points_obj: ``(N, 3)`` points in the object frame (see :func:`object_frame`).
        grid: cells per side.
        max_extent: the object's largest dimension in metres, if known.

    Returns:
        ``(1, grid, grid, grid)`` float32 occupancy (1 = a point fell in the cell), indexed
        ``[0, ix, iy, iz]``.
    """
    pts = _check_points(points_obj, "points_obj")
    if grid < 4:
        raise InputError("grid", f"a voxel grid needs at least 4 cells per side, got {grid}")
    if max_extent is None:
        max_extent = float(np.max(pts.max(axis=0) - pts.min(axis=0)))
    if not (max_extent > 1e-6):
        raise InputError("points_obj", "the object cloud has no extent (all points coincide)")
    voxel = max_extent / VOXELS_PER_EXTENT
    idx = np.floor(pts / voxel + grid / 2.0).astype(np.int64)
    idx = np.clip(idx, 0, grid - 1)
    occ = np.zeros((1, grid, grid, grid), dtype=np.float32)
    occ[0, idx[:, 0], idx[:, 1], idx[:, 2]] = 1.0
    return occ


def voxelize_many(clouds_obj: list[np.ndarray], grid: int = 32) -> np.ndarray:
    """:func:`voxelize` for several clouds: ``O`` arrays ``(N_i, 3)`` -> ``(O, 1, g, g, g)``."""
    if len(clouds_obj) == 0:
        return np.zeros((0, 1, grid, grid, grid), dtype=np.float32)
    return np.stack([voxelize(c, grid) for c in clouds_obj], axis=0)


@dataclass(frozen=True)
class ObjectView:
    """One partial view of an object, ready for the grasp model.

    Attributes:
        T_world_obj: ``(4, 4)`` object frame in the world (:func:`object_frame`).
        dims: ``(3,)`` bounding-box extent in the object frame, metres.
        voxels: ``(1, g, g, g)`` float32 occupancy (:func:`voxelize`).
        points_obj: ``(N, 3)`` the cloud in the object frame.
    """

    T_world_obj: np.ndarray
    dims: np.ndarray
    voxels: np.ndarray
    points_obj: np.ndarray = field(repr=False)


def prepare_object_view(points_world: np.ndarray, grid: int = 32) -> ObjectView:
    """Frame, dims and voxels of an object cloud ``(N, 3)`` in the world frame."""
    T_world_obj, dims = object_frame(points_world)
    pts = np.asarray(points_world, dtype=np.float64)
    points_obj = (pts - T_world_obj[:3, 3]) @ T_world_obj[:3, :3]
    voxels = voxelize(points_obj, grid, max_extent=float(dims.max()))
    return ObjectView(T_world_obj=T_world_obj, dims=dims, voxels=voxels, points_obj=points_obj)


# --------------------------------------------------------------------------------------------
# Grasp configuration <-> palm pose
# --------------------------------------------------------------------------------------------


def _orthonormal_axes(a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Gram-Schmidt ``(B, 3)``: unit ``z`` along ``a``, unit ``x`` from ``b`` orthogonal to it."""
    z = a / torch.linalg.vector_norm(a, dim=-1, keepdim=True).clamp_min(1e-9)
    x = b - (b * z).sum(dim=-1, keepdim=True) * z
    x = x / torch.linalg.vector_norm(x, dim=-1, keepdim=True).clamp_min(1e-9)
    return z, x


def normalize_grasp(theta: torch.Tensor) -> torch.Tensor:
    """Make the rotation part of ``theta`` ``(B, 10)`` orthonormal (Gram-Schmidt of a then b).

    ``t`` and ``s`` pass through unchanged. Differentiable.
    """
    z, x = _orthonormal_axes(theta[..., 3:6], theta[..., 6:9])
    return torch.cat([theta[..., 0:3], z, x, theta[..., 9:10]], dim=-1)


def grasp_to_matrix(theta: torch.Tensor) -> torch.Tensor:
    """Palm pose in the object frame ``T_obj_palm`` ``(B, 4, 4)`` from ``theta`` ``(B, 10)``.

    The rotation's columns are ``x = b`` (orthogonalised), ``y = z x x``, ``z = a`` (normalised).
    """
    if theta.shape[-1] != THETA_DIM:
        raise InputError(
            "theta", f"a grasp configuration has {THETA_DIM} values, got {theta.shape}"
        )
    z, x = _orthonormal_axes(theta[..., 3:6], theta[..., 6:9])
    y = torch.linalg.cross(z, x, dim=-1)
    R = torch.stack([x, y, z], dim=-1)
    top = torch.cat([R, theta[..., 0:3].unsqueeze(-1)], dim=-1)
    bottom = torch.zeros(*theta.shape[:-1], 1, 4, dtype=theta.dtype, device=theta.device)
    bottom[..., 0, 3] = 1.0
    return torch.cat([top, bottom], dim=-2)


def matrix_to_grasp(T_obj_palm: torch.Tensor, preshape: torch.Tensor) -> torch.Tensor:
    """``theta`` ``(B, 10)`` from palm poses ``T_obj_palm`` ``(B, 4, 4)`` and preshapes ``(B,)``."""
    if T_obj_palm.shape[-2:] != (4, 4):
        raise InputError("T_obj_palm", f"expected (B, 4, 4) transforms, got {T_obj_palm.shape}")
    s = torch.as_tensor(preshape, dtype=T_obj_palm.dtype, device=T_obj_palm.device)
    s = s.expand(T_obj_palm.shape[:-2]).unsqueeze(-1)
    return torch.cat(
        [T_obj_palm[..., :3, 3], T_obj_palm[..., :3, 2], T_obj_palm[..., :3, 0], s], dim=-1
    )


# --------------------------------------------------------------------------------------------
# Networks
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GraspModelConfig:
    """Architecture of the grasp classifier and prior.

    Attributes:
        grid: voxel cells per side.
        conv_channels: output channels of each conv3d (3x3x3, ReLU, 2x max-pool after each).
        trunk_hidden: width of the trunk's fully connected layer (object dims appended after it).
        grasp_hidden: widths of the grasp-config MLP.
        head_hidden: widths of the classifier head MLP.
        dropout: dropout before the head's last layer (training only).
        mdn_components: mixture components K of the prior (>= 2).
        mdn_hidden: width of the prior's MLP on the trunk features.
        mdn_min_std: floor of each Cholesky diagonal entry (normalised units).
        local_points: occupied cells the classifier sees in each grasp's palm frame (0: none,
            the object is seen only through the trunk). When > 0, :meth:`GraspClassifier.encode`
            appends that many of the view's occupied cell centres (chosen by a fixed
            pseudo-random priority, so the same voxels give the same cells) to the features,
            and the head reads, for each grasp, how many of them lie near each of
            ``local_probes`` learned points of the palm frame (compact kernels with learned
            radii): the geometry between the fingers, in metres, smooth in the grasp.
        local_probes: the palm-frame probe points (initialised in the hand's reach).
        local_radius: the probes' initial kernel radius, metres.
    """

    grid: int = 32
    conv_channels: tuple[int, ...] = (8, 16, 32)
    trunk_hidden: int = 128
    grasp_hidden: tuple[int, ...] = (64, 64)
    head_hidden: tuple[int, ...] = (128, 64)
    dropout: float = 0.1
    mdn_components: int = 4
    mdn_hidden: int = 128
    mdn_min_std: float = 1e-3
    local_points: int = 0
    local_probes: int = 48
    local_radius: float = 0.03

    def __post_init__(self) -> None:
        if self.local_points < 0 or self.local_points > self.grid**3:
            raise InputError(
                "local_points", f"must be in [0, {self.grid**3}], got {self.local_points}"
            )
        if self.local_points and self.local_probes < 1:
            raise InputError("local_probes", f"must be >= 1, got {self.local_probes}")
        if not (self.local_radius > 0.0):
            raise InputError("local_radius", f"must be > 0, got {self.local_radius}")
        if self.grid % (2 ** len(self.conv_channels)) != 0:
            raise InputError("grid", "grid must be divisible by 2^(number of conv layers)")
        if self.mdn_components < 2:
            raise InputError("mdn_components", "the prior needs at least 2 mixture components")
        if not 0.0 <= self.dropout < 1.0:
            raise InputError("dropout", "dropout must be in [0, 1)")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> GraspModelConfig:
        names = {f.name for f in fields(cls)}
        kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items() if k in names}
        return cls(**kw)


def _mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers += [nn.Linear(sizes[i], sizes[i + 1]), nn.ReLU()]
    return nn.Sequential(*layers)


class GraspClassifier(nn.Module):
    """Grasp-success classifier: voxels + dims -> features (once per object); features + theta ->
    logit (batched over grasps).

    Buffers (set by training, saved with the model): ``theta_mean``/``theta_std`` ``(10,)`` and
    ``dims_mean``/``dims_std`` ``(3,)`` input normalisation, ``temperature`` (scalar) dividing
    the logit (calibration).
    """

    def __init__(self, config: GraspModelConfig | None = None) -> None:
        super().__init__()
        cfg = config or GraspModelConfig()
        self.config = cfg
        convs: list[nn.Module] = []
        c_in = 1
        for c in cfg.conv_channels:
            convs += [nn.Conv3d(c_in, c, 3, padding=1), nn.ReLU(), nn.MaxPool3d(2)]
            c_in = c
        self.conv = nn.Sequential(*convs)
        side = cfg.grid // (2 ** len(cfg.conv_channels))
        self.trunk_fc = nn.Linear(c_in * side**3, cfg.trunk_hidden)
        # ``feature_dim``: the trunk's features (what the prior reads); ``encode`` appends the
        # local cells (3 coordinates and a mask each) after them when ``local_points`` > 0.
        self.feature_dim = cfg.trunk_hidden + 3
        self.encoded_dim = self.feature_dim + 4 * cfg.local_points
        self.grasp_mlp = _mlp([THETA_DIM, *cfg.grasp_hidden])
        g_out = cfg.grasp_hidden[-1] if cfg.grasp_hidden else THETA_DIM
        h1 = cfg.head_hidden[0]
        # First head layer split in two: W [f; g] + c = W_f f + W_g g + c, so the object part is
        # computed once per object, not once per grasp.
        self.head_obj = nn.Linear(self.feature_dim, h1)
        self.head_grasp = nn.Linear(g_out, h1, bias=False)
        if cfg.local_points:
            gen = torch.Generator().manual_seed(0)
            self.register_buffer(
                "cell_priority", torch.rand(cfg.grid**3, generator=gen), persistent=False
            )
            lo = torch.tensor([-0.07, -0.07, -0.02])
            hi = torch.tensor([0.07, 0.07, 0.14])
            self.probes = nn.Parameter(lo + (hi - lo) * torch.rand(cfg.local_probes, 3))
            self.log_radius = nn.Parameter(
                torch.full((cfg.local_probes,), math.log(cfg.local_radius))
            )
            self.head_local = nn.Linear(cfg.local_probes, h1, bias=False)
        rest: list[nn.Module] = []
        sizes = list(cfg.head_hidden)
        for i in range(len(sizes) - 1):
            rest += [nn.Linear(sizes[i], sizes[i + 1]), nn.ReLU()]
        rest += [nn.Dropout(cfg.dropout), nn.Linear(sizes[-1], 1)]
        self.head_rest = nn.Sequential(*rest)
        self.register_buffer("theta_mean", torch.zeros(THETA_DIM))
        self.register_buffer("theta_std", torch.ones(THETA_DIM))
        self.register_buffer("dims_mean", torch.zeros(3))
        self.register_buffer("dims_std", torch.ones(3))
        self.register_buffer("temperature", torch.ones(()))

    def encode(self, voxels: torch.Tensor, dims: torch.Tensor) -> torch.Tensor:
        """Features ``(O, encoded_dim)`` of views: voxels ``(O, 1, g, g, g)``, dims ``(O, 3)``.

        The first ``feature_dim`` are the trunk's (conv features and normalised dims); with
        ``local_points`` = P > 0 the view's cells follow: ``(P, 3)`` centres in the object
        frame (metres, flattened), then ``(P,)`` 1 for an occupied cell, 0 for padding.
        """
        h = self.conv(voxels).flatten(1)
        h = F.relu(self.trunk_fc(h))
        d = (dims - self.dims_mean) / self.dims_std
        parts = [h, d]
        if self.config.local_points:
            cells, mask = self.local_cells(voxels, dims)
            parts += [cells.flatten(1), mask]
        return torch.cat(parts, dim=-1)

    def local_cells(
        self, voxels: torch.Tensor, dims: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``local_points`` = P occupied cells of each view: centres ``(O, P, 3)`` in the object
        frame (metres; the voxel is the largest dim / 26, as :func:`voxelize` made it) and a
        mask ``(O, P)`` (0 where a view has fewer occupied cells than P)."""
        g, P = self.config.grid, self.config.local_points
        occ = voxels.flatten(1) > 0.5  # (O, g^3)
        prio = self.cell_priority.to(voxels.dtype)
        top = torch.where(occ, prio + 1.0, prio - 1.0).topk(P, dim=1).indices  # (O, P)
        mask = occ.gather(1, top).to(dims.dtype)
        idx = torch.stack([top // (g * g), (top // g) % g, top % g], dim=-1).to(dims.dtype)
        voxel = dims.amax(dim=-1) / VOXELS_PER_EXTENT
        return (idx + 0.5 - g / 2.0) * voxel[:, None, None], mask

    def _local(self, features: torch.Tensor, theta: torch.Tensor) -> torch.Tensor:
        """``log(1 + n_k)`` ``(B, K)``: the kernel-weighted count of the view's cells near each
        probe ``k`` in each grasp's palm frame."""
        D0, P = self.feature_dim, self.config.local_points
        cells = features[..., D0 : D0 + 3 * P].unflatten(-1, (P, 3))  # (P, 3) or (B, P, 3)
        mask = features[..., D0 + 3 * P :]
        z, x = _orthonormal_axes(theta[..., 3:6], theta[..., 6:9])
        R_obj_palm = torch.stack([x, torch.linalg.cross(z, x, dim=-1), z], dim=-1)  # (B, 3, 3)
        p_palm = (cells - theta[..., None, 0:3]) @ R_obj_palm  # (B, P, 3): R^T (p - t)
        c = self.probes  # (K, 3)
        d2 = (p_palm * p_palm).sum(-1, keepdim=True) - 2.0 * p_palm @ c.T + (c * c).sum(-1)
        # Compact kernel (1 - d^2 / r^2)^2 within r, 0 beyond: smooth at r, no exp of far cells.
        w = (1.0 - d2 * torch.exp(-2.0 * self.log_radius)).clamp_min(0.0)  # (B, P, K)
        n = (w * w * mask[..., None]).sum(dim=-2)
        return torch.log1p(n)

    def head(
        self, features: torch.Tensor, theta: torch.Tensor, obj: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Calibrated logits ``(B,)`` of grasps ``theta`` ``(B, 10)``.

        ``features`` is ``(D,)`` (one object, shared by all grasps) or ``(B, D)`` (one per
        grasp), as :meth:`encode` gives them; ``obj``, if given, is :meth:`object_term` of
        them (a caller scoring many grasps of one object computes it once).
        """
        u = (theta - self.theta_mean) / self.theta_std
        g = self.head_grasp(self.grasp_mlp(u))
        h = (self.object_term(features) if obj is None else obj) + g
        if self.config.local_points:
            h = h + self.head_local(self._local(features, theta))
        h = F.relu(h)
        return self.head_rest(h).squeeze(-1) / self.temperature

    def object_term(self, features: torch.Tensor) -> torch.Tensor:
        """The head's first layer's part from the object's features (``(..., H)``)."""
        return self.head_obj(features[..., : self.feature_dim])

    def forward(
        self, voxels: torch.Tensor, dims: torch.Tensor, theta: torch.Tensor
    ) -> torch.Tensor:
        """Logits ``(B,)``: one grasp ``(B, 10)`` per view ``(B, 1, g, g, g)``, dims ``(B, 3)``."""
        return self.head(self.encode(voxels, dims), theta)


class GraspPrior(nn.Module):
    """Mixture density network over ``theta`` conditioned on the classifier's trunk features.

    K full-covariance Gaussians in normalised theta space ``u = (theta - mean) / std``;
    covariances as Cholesky factors with a softplus-positive diagonal. ``log_prob`` is the density
    of raw ``theta`` (the normalisation's Jacobian is included).
    """

    def __init__(self, feature_dim: int, config: GraspModelConfig | None = None) -> None:
        super().__init__()
        cfg = config or GraspModelConfig()
        self.config = cfg
        K, d = cfg.mdn_components, THETA_DIM
        self.n_components = K
        self.feature_dim = feature_dim
        self.n_tril = d * (d - 1) // 2
        self.body = _mlp([feature_dim, cfg.mdn_hidden, cfg.mdn_hidden])
        self.out = nn.Linear(cfg.mdn_hidden, K * (1 + d + d + self.n_tril))
        rows, cols = torch.tril_indices(d, d, offset=-1)
        self.register_buffer("tril_rows", rows, persistent=False)
        self.register_buffer("tril_cols", cols, persistent=False)
        self.register_buffer("theta_mean", torch.zeros(d))
        self.register_buffer("theta_std", torch.ones(d))

    def mixture(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Mixture parameters for features ``(..., D)`` (the first ``feature_dim`` are read).

        Returns:
            ``(log_weights (..., K), means (..., K, 10), scale_tril (..., K, 10, 10))`` in
            normalised theta units.
        """
        K, d = self.n_components, THETA_DIM
        o = self.out(self.body(features[..., : self.feature_dim]))
        lead = o.shape[:-1]
        logits, mu, diag, off = torch.split(o, [K, K * d, K * d, K * self.n_tril], dim=-1)
        log_w = torch.log_softmax(logits, dim=-1)
        mu = mu.reshape(*lead, K, d)
        diag = F.softplus(diag.reshape(*lead, K, d)) + self.config.mdn_min_std
        L = torch.diag_embed(diag)
        L = _fill_tril(L, off.reshape(*lead, K, self.n_tril), self.tril_rows, self.tril_cols)
        return log_w, mu, L

    def log_prob(self, features: torch.Tensor, theta: torch.Tensor) -> torch.Tensor:
        """Log density ``(B,)`` of grasps ``theta`` ``(B, 10)``; features ``(D,)`` or ``(B, D)``."""
        return self.log_prob_of(self.mixture(features), theta)

    def log_prob_of(
        self, mixture: tuple[torch.Tensor, torch.Tensor, torch.Tensor], theta: torch.Tensor
    ) -> torch.Tensor:
        """:meth:`log_prob` from the :meth:`mixture` of the features (a caller that scores
        many grasps of one object computes it once)."""
        log_w, mu, L = mixture
        u = (theta - self.theta_mean) / self.theta_std  # (B, d)
        diff = u.unsqueeze(-2) - mu  # (B, K, d)
        if L.dim() == 3 and diff.dim() == 3:
            # One object: solve each component once with all B grasps as right-hand sides.
            rhs = diff.permute(1, 2, 0)  # (K, d, B)
            z = torch.linalg.solve_triangular(L, rhs, upper=False).permute(2, 0, 1)
        else:
            Lb = L.expand(*diff.shape[:-2], *L.shape[-3:])
            z = torch.linalg.solve_triangular(Lb, diff.unsqueeze(-1), upper=False).squeeze(-1)
        log_det = torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)  # (..., K)
        comp = -0.5 * (z * z).sum(-1) - log_det - 0.5 * THETA_DIM * math.log(2.0 * math.pi)
        return torch.logsumexp(log_w + comp, dim=-1) - torch.log(self.theta_std).sum()

    @torch.no_grad()
    def sample(
        self, features: torch.Tensor, n: int, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """``n`` grasps ``(n, 10)`` for one object (features ``(D,)``).

        The rotation part is re-orthonormalised and the preshape clipped to [0, pi/2].
        """
        if features.dim() != 1:
            raise InputError("features", "sample() takes the features (D,) of one object")
        log_w, mu, L = self.mixture(features)
        k = torch.multinomial(log_w.exp(), n, replacement=True, generator=generator)
        eps = torch.randn(n, THETA_DIM, 1, generator=generator, dtype=mu.dtype)
        u = mu[k] + (L[k] @ eps).squeeze(-1)
        theta = normalize_grasp(u * self.theta_std + self.theta_mean)
        theta[:, 9] = theta[:, 9].clamp(0.0, PRESHAPE_MAX)
        return theta


def _fill_tril(
    L: torch.Tensor, off: torch.Tensor, rows: torch.Tensor, cols: torch.Tensor
) -> torch.Tensor:
    """``L`` ``(..., d, d)`` with its strictly-lower entries set to ``off`` ``(..., d(d-1)/2)``."""
    d = L.shape[-1]
    flat = torch.zeros(*off.shape[:-1], d * d, dtype=off.dtype, device=off.device)
    flat = flat.index_copy(-1, rows * d + cols, off)
    return L + flat.reshape(*off.shape[:-1], d, d)


# --------------------------------------------------------------------------------------------
# The bundled model and the per-object scorer
# --------------------------------------------------------------------------------------------


def ensemble_logit(logits: torch.Tensor) -> torch.Tensor:
    """The logit of the members' mean success probability: ``(K, B)`` -> ``(B,)``.

    ``log(mean_k p_k) - log(mean_k (1 - p_k))``, from log-sigmoids (no rounding to 0 or 1 where
    every member is sure); one member's logit is returned as it is.
    """
    if logits.shape[0] == 1:
        return logits[0]
    log_k = math.log(logits.shape[0])
    log_p = torch.logsumexp(F.logsigmoid(logits), dim=0) - log_k
    log_q = torch.logsumexp(F.logsigmoid(-logits), dim=0) - log_k
    return log_p - log_q


class GraspModel(nn.Module):
    """Classifier (or an ensemble of classifiers) + prior, saved and loaded as one torch file.

    An ensemble's success probability is the mean of its members' calibrated probabilities
    (:func:`ensemble_logit`); the prior is the first member's, on its trunk features. Training
    trains :attr:`classifier` (one member); :meth:`ensemble_of` joins trained models.

    Attributes:
        config: the architecture (every member's).
        classifier: :class:`GraspClassifier`, the first member.
        ensemble: the further members (``nn.ModuleList``, empty for a single model).
        prior: :class:`GraspPrior` on the first member's trunk features.
        meta: free JSON-like metadata saved with the weights (e.g. the training report).
    """

    def __init__(self, config: GraspModelConfig | None = None, members: int = 1) -> None:
        super().__init__()
        if members < 1:
            raise InputError("members", f"an ensemble needs >= 1 member, got {members}")
        self.config = config or GraspModelConfig()
        self.classifier = GraspClassifier(self.config)
        self.ensemble = nn.ModuleList(GraspClassifier(self.config) for _ in range(members - 1))
        self.prior = GraspPrior(self.classifier.feature_dim, self.config)
        self.meta: dict = {}

    @property
    def members(self) -> list[GraspClassifier]:
        """Every classifier, the first one first."""
        return [self.classifier, *self.ensemble]

    def encode(self, voxels: torch.Tensor, dims: torch.Tensor) -> torch.Tensor:
        """Every member's trunk features ``(K, O, D)`` of views ``(O, 1, g, g, g)``, ``(O, 3)``."""
        return torch.stack([m.encode(voxels, dims) for m in self.members])

    def head(self, features: torch.Tensor, theta: torch.Tensor) -> torch.Tensor:
        """Calibrated ensemble logits ``(B,)`` of grasps ``(B, 10)``; ``features`` ``(K, D)``
        (one object) or ``(K, B, D)`` (one per grasp), as :meth:`encode` gives them."""
        return ensemble_logit(
            torch.stack([m.head(f, theta) for m, f in zip(self.members, features, strict=True)])
        )

    @classmethod
    def ensemble_of(cls, models: list[GraspModel]) -> GraspModel:
        """One model whose members are the classifiers of ``models`` (single models of one
        architecture), with the first one's prior; ``meta["ensemble"]`` holds each one's meta.

        Raises:
            InputError: no models, an ensemble among them, or architectures that differ.
        """
        if not models:
            raise InputError("models", "an ensemble needs at least one model")
        for i, m in enumerate(models):
            if m.ensemble:
                raise InputError("models", f"model {i} is already an ensemble")
            if m.config != models[0].config:
                raise InputError("models", f"model {i} has another architecture than model 0")
        out = cls(models[0].config, members=len(models)).to(models[0].dtype)
        for mine, theirs in zip(out.members, models, strict=True):
            mine.load_state_dict(theirs.classifier.state_dict())
        out.prior.load_state_dict(models[0].prior.state_dict())
        out.meta = dict(models[0].meta)
        out.meta["ensemble"] = [dict(m.meta) for m in models]
        return out.eval()

    @property
    def dtype(self) -> torch.dtype:
        return self.classifier.trunk_fc.weight.dtype

    def save(self, path: str | Path) -> None:
        """Write config, state dicts (weights, normalisation, temperature) and meta to ``path``."""
        state = {
            "format": _FORMAT,
            "config": self.config.to_dict(),
            "classifier": {k: v.detach().cpu() for k, v in self.classifier.state_dict().items()},
            "ensemble": [
                {k: v.detach().cpu() for k, v in m.state_dict().items()} for m in self.ensemble
            ],
            "prior": {k: v.detach().cpu() for k, v in self.prior.state_dict().items()},
            "meta": self.meta,
        }
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save(state, path)

    @classmethod
    def load(cls, path: str | Path) -> GraspModel:
        """Read a model written by :meth:`save` (float32, eval mode)."""
        path = Path(path)
        if not path.is_file():
            raise InputError("path", f"no grasp model file at {path}")
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # corrupted or not a torch file
            raise InputError("path", f"{path} is not a readable grasp model file: {exc}") from exc
        if not isinstance(state, dict) or state.get("format") != _FORMAT:
            raise InputError("path", f"{path} is not a grasp model file (format {_FORMAT})")
        further = state.get("ensemble") or []
        model = cls(GraspModelConfig.from_dict(state["config"]), members=1 + len(further))
        try:
            model.classifier.load_state_dict(state["classifier"])
            for member, member_state in zip(model.ensemble, further, strict=True):
                member.load_state_dict(member_state)
            model.prior.load_state_dict(state["prior"])
        except RuntimeError as exc:
            raise InputError(
                "path", f"{path}: weights do not match the saved config: {exc}"
            ) from exc
        model.meta = dict(state.get("meta") or {})
        return model.eval()

    def for_view(self, view: ObjectView) -> ObjectGraspScorer:
        """Scorer for a prepared object view (see :func:`prepare_object_view`)."""
        return ObjectGraspScorer(self, view)

    def for_object(self, points_world: np.ndarray) -> ObjectGraspScorer:
        """Scorer for an object cloud ``(N, 3)`` in the world: frame, voxels, trunk once."""
        return self.for_view(prepare_object_view(points_world, self.config.grid))


class _StackedHeads:
    """An ensemble's heads bound to one object as batched products: one ``baddbmm`` per layer
    for all ``K`` members (the object's part of the first head layer computed once), so an
    evaluation costs about the ops of one member. Equal to each member's
    :meth:`GraspClassifier.head` up to float rounding (eval mode: no dropout)."""

    def __init__(self, members: list[GraspClassifier], features: torch.Tensor) -> None:
        def stack(layers: list[nn.Linear]) -> tuple[torch.Tensor, torch.Tensor | None]:
            W = torch.stack([layer.weight.T for layer in layers])  # (K, in, out)
            if layers[0].bias is None:
                return W, None
            return W, torch.stack([layer.bias for layer in layers])[:, None, :]

        def linears(seq: nn.Sequential) -> list[nn.Linear]:
            return [m for m in seq if isinstance(m, nn.Linear)]

        with torch.no_grad():
            self.mean = torch.stack([m.theta_mean for m in members])[:, None, :]
            self.std = torch.stack([m.theta_std for m in members])[:, None, :]
            grasp = [linears(m.grasp_mlp) for m in members]
            self.grasp = [stack([g[i] for g in grasp]) for i in range(len(grasp[0]))]
            self.to_hidden = stack([m.head_grasp for m in members])[0]
            obj = [m.object_term(f) for m, f in zip(members, features, strict=True)]
            self.obj = torch.stack(obj)[:, None, :]
            rest = [linears(m.head_rest) for m in members]
            self.rest = [stack([r[i] for r in rest]) for i in range(len(rest[0]))]
            self.temperature = torch.stack([m.temperature for m in members])[:, None]

    def __call__(self, theta: torch.Tensor) -> torch.Tensor:
        """Every member's calibrated logits ``(K, B)`` of grasps ``(B, 10)``."""
        h = (theta[None] - self.mean) / self.std
        for W, b in self.grasp:
            h = F.relu(torch.baddbmm(b, h, W))
        h = F.relu(self.obj + torch.bmm(h, self.to_hidden))
        for i, (W, b) in enumerate(self.rest):
            h = torch.baddbmm(b, h, W)
            if i < len(self.rest) - 1:
                h = F.relu(h)
        return h.squeeze(-1) / self.temperature


class ObjectGraspScorer:
    """The grasp model bound to one observed object; what a planner calls.

    The trunk runs once here; every method is batched over grasps ``theta`` ``(B, 10)`` in the
    object frame and differentiable in ``theta`` (not in the weights: the scorer holds a frozen
    copy of the model). Inputs of any float dtype are accepted and outputs come back in it.

    Attributes:
        T_world_obj: ``(4, 4)`` float64 object frame in the world.
        dims: ``(3,)`` object dims, metres.
        view: the :class:`ObjectView`.
        features: ``(K, D)`` the view's features for the model's ``K`` members
            (:meth:`GraspClassifier.encode`).
    """

    def __init__(self, model: GraspModel, view: ObjectView) -> None:
        self.model = copy.deepcopy(model).eval().requires_grad_(False)
        self.view = view
        self.T_world_obj = view.T_world_obj
        self.dims = view.dims
        dtype = self.model.dtype
        vox = torch.as_tensor(view.voxels, dtype=dtype).unsqueeze(0)
        dims = torch.as_tensor(view.dims, dtype=dtype).unsqueeze(0)
        with torch.no_grad():
            self.features = self.model.encode(vox, dims)[:, 0]
        members = self.model.members
        stacked = len(members) > 1 and not self.model.config.local_points
        self._heads = _StackedHeads(members, self.features) if stacked else None
        self._T_world_obj = torch.as_tensor(view.T_world_obj, dtype=torch.float64)
        self._T_obj_world = torch.linalg.inv(self._T_world_obj)
        # Constants of this view, computed once rather than per evaluation: the prior's
        # mixture and (one member's head; the stacked heads hold their own) its object term.
        with torch.no_grad():
            self._mixture = self.model.prior.mixture(self.features[0])
            self._object_term = (
                self.model.classifier.object_term(self.features[0])
                if self._heads is None and len(self.features) == 1
                else None
            )

    def _cast(self, theta: torch.Tensor) -> tuple[torch.Tensor, torch.dtype]:
        theta = torch.as_tensor(theta)
        if theta.shape[-1] != THETA_DIM:
            raise InputError("theta", f"grasps must be (B, {THETA_DIM}), got {tuple(theta.shape)}")
        out_dtype = theta.dtype if theta.is_floating_point() else torch.float64
        return theta.to(self.model.dtype), out_dtype

    def _logit(self, th: torch.Tensor) -> torch.Tensor:
        if self._heads is not None:
            return ensemble_logit(self._heads(th))
        if len(self.features) == 1:
            return self.model.classifier.head(self.features[0], th, obj=self._object_term)
        return self.model.head(self.features, th)

    def logit(self, theta: torch.Tensor) -> torch.Tensor:
        """Calibrated success logits ``(B,)``."""
        th, dt = self._cast(theta)
        return self._logit(th).to(dt)

    def log_success(self, theta: torch.Tensor) -> torch.Tensor:
        """``log F(theta; Z_O)`` ``(B,)``: log of the predicted success probability."""
        th, dt = self._cast(theta)
        return F.logsigmoid(self._logit(th)).to(dt)

    def success(self, theta: torch.Tensor) -> torch.Tensor:
        """Predicted success probability ``F`` ``(B,)`` in (0, 1)."""
        th, dt = self._cast(theta)
        return torch.sigmoid(self._logit(th)).to(dt)

    def log_prior(self, theta: torch.Tensor) -> torch.Tensor:
        """Log density of the MDN prior ``(B,)``."""
        th, dt = self._cast(theta)
        return self.model.prior.log_prob_of(self._mixture, th).to(dt)

    def sample(self, n: int, seed: int = 0) -> torch.Tensor:
        """``n`` grasps ``(n, 10)`` (model dtype) from the prior, reproducible for a seed."""
        if n < 1:
            raise InputError("n", f"number of samples must be >= 1, got {n}")
        gen = torch.Generator().manual_seed(int(seed))
        return self.model.prior.sample(self.features[0], int(n), gen)

    def theta_from_world(self, T_world_palm: torch.Tensor, preshape: torch.Tensor) -> torch.Tensor:
        """``theta`` ``(B, 10)`` from world palm poses ``(B, 4, 4)`` and preshapes ``(B,)``.

        Differentiable; computed in the dtype of ``T_world_palm``.
        """
        T_world_palm = torch.as_tensor(T_world_palm)
        T_obj_world = self._T_obj_world.to(T_world_palm.dtype)
        return matrix_to_grasp(T_obj_world @ T_world_palm, preshape)

    def world_from_theta(self, theta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(T_world_palm (B, 4, 4), preshape (B,))`` of grasps ``theta`` ``(B, 10)``."""
        theta = torch.as_tensor(theta)
        T_world_obj = self._T_world_obj.to(theta.dtype)
        return T_world_obj @ grasp_to_matrix(theta), theta[..., 9]
