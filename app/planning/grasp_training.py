"""Training of the grasp model from simulated grasp trials.

Data layout (what the grasp-trial generator produces):

* ``voxels`` ``(O, 1, g, g, g)`` and ``dims`` ``(O, 3)``: one entry per object *view* (an object
  cloud seen once, see :func:`app.planning.grasp_model.prepare_object_view`).
* ``view_index`` ``(M,)``, ``theta`` ``(M, 10)``, ``labels`` ``(M,)``: one entry per trial: which
  view, the grasp in that view's object frame, success (1) or failure (0).

The classifier is trained with binary cross-entropy, the MDN prior by maximum likelihood on the
successful trials only (on detached trunk features, so it does not change the classifier).
Batches are whole views, so the conv trunk runs once per view per epoch. The split into train and
validation is by view (no view in both). The epoch with the lowest validation loss is kept, then
the classifier is temperature-scaled on the validation split.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torch.nn import functional as F

from app.errors import InputError
from app.planning.grasp_metrics import GraspEvalMetrics, evaluate_predictions
from app.planning.grasp_model import THETA_DIM, GraspModel, GraspModelConfig

__all__ = [
    "TrainConfig",
    "TrainProgress",
    "TrainReport",
    "fit_temperature",
    "mirror_views",
    "predict_logits",
    "predict_prior_log_prob",
    "train_grasp_model",
]


@dataclass(frozen=True)
class TrainConfig:
    """Training settings.

    Attributes:
        epochs: passes over the training views.
        batch_size: trials per optimiser step (approximately: a batch is whole views).
        max_views_per_batch: cap on views (trunk passes) per step.
        lr: Adam(W) learning rate (cosine-annealed to 5% over the epochs).
        weight_decay: AdamW weight decay.
        seed: seeds the weights, the split, the shuffling and dropout.
        val_fraction: share of views held out for early stopping and calibration.
        pos_weight: BCE weight of successful trials (1 keeps the probabilities calibrated).
        prior_weight: weight of the MDN negative log-likelihood in the loss.
        num_threads: torch CPU threads during training (None: leave as is).
        keep_best: keep the epoch with the lowest validation loss (else the last).
        calibrate: temperature-scale the classifier on the validation split.
        mirror: train on the object frame's mirror images too (:func:`mirror_views`): each
            view of a batch is mirrored about its x-z and/or y-z plane at random, voxels and
            grasps alike. Exact symmetries of the data: the frame's x sign is a convention,
            the hand is symmetric about its own x-z plane (fingers 1 and 2 swap), and gravity
            is along z. Off by default: it ranks held-out candidates better but the planner's
            optimised grasps execute worse (README, "Grasp model").
        model: the architecture to train.
    """

    epochs: int = 30
    batch_size: int = 256
    max_views_per_batch: int = 64
    lr: float = 2e-3
    weight_decay: float = 1e-3
    seed: int = 0
    val_fraction: float = 0.15
    pos_weight: float = 1.0
    prior_weight: float = 0.1
    num_threads: int | None = None
    keep_best: bool = True
    calibrate: bool = True
    mirror: bool = False
    model: GraspModelConfig = field(default_factory=GraspModelConfig)

    def __post_init__(self) -> None:
        if self.epochs < 1:
            raise InputError("epochs", f"must be >= 1, got {self.epochs}")
        if self.batch_size < 1 or self.max_views_per_batch < 1:
            raise InputError("batch_size", "batch sizes must be >= 1")
        if not 0.0 <= self.val_fraction < 1.0:
            raise InputError("val_fraction", f"must be in [0, 1), got {self.val_fraction}")
        if not (self.lr > 0.0):
            raise InputError("lr", f"must be > 0, got {self.lr}")
        if not (self.pos_weight > 0.0):
            raise InputError("pos_weight", f"must be > 0, got {self.pos_weight}")


@dataclass(frozen=True)
class TrainProgress:
    """Reported after every epoch to the ``progress`` callback."""

    epoch: int
    epochs: int
    train_loss: float
    val_loss: float
    val_auc: float
    seconds: float


@dataclass
class TrainReport:
    """What training did and how good the result is on the validation split.

    Losses are per-trial mean BCE (``train_loss``, ``val_loss``) and mean MDN negative
    log-likelihood of successful trials (``prior_nll``), per epoch. ``val_before`` /
    ``val_after`` are the validation metrics before / after temperature scaling (NaN AUC when
    there is no validation split or it has one class).
    """

    epochs_run: int
    best_epoch: int
    train_loss: list[float]
    val_loss: list[float]
    val_auc: list[float]
    prior_nll: list[float]
    temperature: float
    val_before: GraspEvalMetrics | None
    val_after: GraspEvalMetrics | None
    prior_val_nll: float
    n_views: int
    n_train_views: int
    n_val_views: int
    n_train_trials: int
    n_val_trials: int
    n_success: int
    seconds: float

    def to_dict(self) -> dict:
        d = asdict(self)
        d["val_before"] = self.val_before.to_dict() if self.val_before else None
        d["val_after"] = self.val_after.to_dict() if self.val_after else None
        for k in ("train_loss", "val_loss", "val_auc", "prior_nll"):
            d[k] = [None if math.isnan(v) else v for v in d[k]]
        d["prior_val_nll"] = None if math.isnan(self.prior_val_nll) else self.prior_val_nll
        return d


# --------------------------------------------------------------------------------------------
# Inputs
# --------------------------------------------------------------------------------------------


def _as_tensors(voxels, dims, view_index, theta, labels, grid: int):
    vox = torch.as_tensor(np.asarray(voxels) if not torch.is_tensor(voxels) else voxels)
    if vox.dim() != 5 or vox.shape[1] != 1 or tuple(vox.shape[2:]) != (grid, grid, grid):
        raise InputError(
            "voxels", f"expected (O, 1, {grid}, {grid}, {grid}), got {tuple(vox.shape)}"
        )
    O = vox.shape[0]
    if O < 1:
        raise InputError("voxels", "no object views to train on")
    dims_t = torch.as_tensor(dims, dtype=torch.float32)
    if dims_t.shape != (O, 3):
        raise InputError("dims", f"expected ({O}, 3) object dims, got {tuple(dims_t.shape)}")
    vi = torch.as_tensor(view_index)
    if vi.dim() != 1 or vi.is_floating_point():
        raise InputError("view_index", "expected an (M,) integer array of view indices")
    vi = vi.long()
    M = vi.shape[0]
    if M < 2:
        raise InputError("view_index", "need at least 2 trials to train on")
    if int(vi.min()) < 0 or int(vi.max()) >= O:
        raise InputError("view_index", f"view indices must be in [0, {O})")
    th = torch.as_tensor(theta, dtype=torch.float32)
    if th.shape != (M, THETA_DIM):
        raise InputError("theta", f"expected ({M}, {THETA_DIM}) grasps, got {tuple(th.shape)}")
    y = torch.as_tensor(np.asarray(labels) if not torch.is_tensor(labels) else labels)
    y = y.to(torch.float32)
    if y.shape != (M,):
        raise InputError("labels", f"expected ({M},) labels, got {tuple(y.shape)}")
    if not bool(torch.all((y == 0) | (y == 1))):
        raise InputError("labels", "labels must be 0 (failure) or 1 (success)")
    if not (bool(torch.isfinite(th).all()) and bool(torch.isfinite(dims_t).all())):
        raise InputError("theta", "grasps and dims must be finite")
    return vox, dims_t, vi, th, y


def _split(
    O: int, view_index: torch.Tensor, val_fraction: float, rng: np.random.Generator
) -> torch.Tensor:
    """``(M,)`` bool: trial in the validation split. By view; by trial when there are < 5 views."""
    M = view_index.shape[0]
    if val_fraction <= 0.0:
        return torch.zeros(M, dtype=torch.bool)
    if O >= 5:
        n_val = min(O - 1, max(1, round(val_fraction * O)))
        val_views = torch.zeros(O, dtype=torch.bool)
        val_views[torch.as_tensor(rng.permutation(O)[:n_val])] = True
        return val_views[view_index]
    n_val = min(M - 1, max(1, round(val_fraction * M)))
    mask = torch.zeros(M, dtype=torch.bool)
    mask[torch.as_tensor(rng.permutation(M)[:n_val])] = True
    return mask


def _group_by_view(view_index: torch.Tensor, trials: torch.Tensor) -> dict[int, torch.Tensor]:
    """Trials ``(T,)`` (indices into the trial arrays) grouped by their view."""
    v = view_index[trials]
    order = torch.argsort(v, stable=True)
    v_sorted, t_sorted = v[order], trials[order]
    views, counts = torch.unique_consecutive(v_sorted, return_counts=True)
    return dict(zip(views.tolist(), torch.split(t_sorted, counts.tolist()), strict=True))


def _batches(groups: dict[int, torch.Tensor], order: list[int], cfg: TrainConfig):
    """Yield ``(views (V,), trials (T,), local_view (T,))`` batches of whole views."""
    views: list[int] = []
    trials: list[torch.Tensor] = []
    n = 0
    for v in order:
        views.append(v)
        trials.append(groups[v])
        n += groups[v].numel()
        if n >= cfg.batch_size or len(views) >= cfg.max_views_per_batch:
            yield _pack(views, trials)
            views, trials, n = [], [], 0
    if views:
        yield _pack(views, trials)


def _pack(views: list[int], trials: list[torch.Tensor]):
    local = torch.cat([torch.full((t.numel(),), i, dtype=torch.long) for i, t in enumerate(trials)])
    return torch.tensor(views, dtype=torch.long), torch.cat(trials), local


def mirror_views(
    voxels: torch.Tensor, theta: torch.Tensor, flips: torch.Tensor, local: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Mirror views and their grasps about the object frame's y-z plane (x -> -x) and/or its
    x-z plane (y -> -y).

    Args:
        voxels: ``(V, 1, g, g, g)`` occupancy grids indexed ``[v, 0, ix, iy, iz]`` (centred on
            the frame's origin, so negating x is reversing the x index; exact but for points
            on a cell boundary, such as the bounding box's faces along the largest extent,
            which land one cell inward).
        theta: ``(T, 10)`` grasps ``[t, a, b, s]`` in their view's object frame.
        flips: ``(V, 2)`` bool, per view: mirror x, mirror y.
        local: ``(T,)`` the view (row of ``voxels``) of each grasp.

    Returns:
        The mirrored ``(voxels, theta)``. The palm's z (``a``) and x (``b``) axes are mirrored
        like positions; the hand's y axis follows as ``a x b``, which is the mirrored hand's
        (fingers 1 and 2 trade places, the preshape ``s`` keeps its meaning).
    """
    fx = flips[:, 0].view(-1, 1, 1, 1, 1)
    fy = flips[:, 1].view(-1, 1, 1, 1, 1)
    voxels = torch.where(fx, voxels.flip(2), voxels)
    voxels = torch.where(fy, voxels.flip(3), voxels)
    sign = torch.ones_like(theta)
    sx = 1.0 - 2.0 * flips[local, 0].to(theta.dtype)
    sy = 1.0 - 2.0 * flips[local, 1].to(theta.dtype)
    for col in (0, 3, 6):
        sign[:, col] = sx
        sign[:, col + 1] = sy
    return voxels, theta * sign


def _norm_stats(x: torch.Tensor, floor: float) -> tuple[torch.Tensor, torch.Tensor]:
    mean = x.mean(dim=0)
    std = x.std(dim=0, unbiased=False).clamp_min(floor) if x.shape[0] > 1 else torch.ones_like(mean)
    return mean, std


# --------------------------------------------------------------------------------------------
# Evaluation helpers
# --------------------------------------------------------------------------------------------


@torch.no_grad()
def predict_logits(model: GraspModel, voxels, dims, view_index, theta) -> np.ndarray:
    """Calibrated success logits ``(M,)`` of trials (training layout), trunk once per view."""
    M = len(view_index)
    vox, dims_t, vi, th, _ = _as_tensors(
        voxels, dims, view_index, theta, np.zeros(M), model.config.grid
    )
    return _predict(model, vox, dims_t, vi, th, torch.arange(M)).numpy()


@torch.no_grad()
def predict_prior_log_prob(model: GraspModel, voxels, dims, view_index, theta) -> np.ndarray:
    """MDN prior log densities ``(M,)`` of trials (training layout), trunk once per view."""
    M = len(view_index)
    vox, dims_t, vi, th, _ = _as_tensors(
        voxels, dims, view_index, theta, np.zeros(M), model.config.grid
    )
    return _predict(model, vox, dims_t, vi, th, torch.arange(M), prior=True).numpy()


@torch.no_grad()
def _predict(model, vox, dims_t, vi, th, trials, chunk_views: int = 64, prior: bool = False):
    """Logits (or prior log densities) ``(T,)`` of ``trials`` ``(T,)``, trunk once per view."""
    was_training = model.training
    model.eval()
    out = torch.empty(th.shape[0])
    groups = _group_by_view(vi, trials)
    views = sorted(groups)
    for i in range(0, len(views), chunk_views):
        chunk = views[i : i + chunk_views]
        feats = model.encode(vox[chunk].float(), dims_t[chunk])  # (K, V, D)
        for j, v in enumerate(chunk):
            if prior:
                out[groups[v]] = model.prior.log_prob(feats[0, j], th[groups[v]])
            else:
                out[groups[v]] = model.head(feats[:, j], th[groups[v]])
    model.train(was_training)
    return out[trials]


def fit_temperature(logits: np.ndarray, labels: np.ndarray) -> float:
    """Temperature ``T`` > 0 minimising the NLL of ``sigmoid(logits / T)`` (1-D search).

    ``logits`` ``(N,)``, ``labels`` ``(N,)`` in {0, 1}. Returns 1.0 when the labels are one class.
    """
    z = np.asarray(logits, dtype=np.float64)
    y = np.asarray(labels, dtype=np.float64)
    if z.size == 0 or y.min() == y.max():
        return 1.0

    def nll(log_t: float) -> float:
        s = z / math.exp(log_t)
        # -[y log sig(s) + (1-y) log(1-sig(s))] = softplus(s) - y s
        return float(np.mean(np.logaddexp(0.0, s) - y * s))

    grid = np.linspace(-3.0, 3.0, 61)
    vals = [nll(g) for g in grid]
    i = int(np.argmin(vals))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    phi = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = lo, hi
    c, d = b - phi * (b - a), a + phi * (b - a)
    fc, fd = nll(c), nll(d)
    for _ in range(40):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - phi * (b - a)
            fc = nll(c)
        else:
            a, c, fc = c, d, fd
            d = a + phi * (b - a)
            fd = nll(d)
    return float(math.exp(0.5 * (a + b)))


# --------------------------------------------------------------------------------------------
# Training
# --------------------------------------------------------------------------------------------


def train_grasp_model(
    voxels,
    dims,
    view_index,
    theta,
    labels,
    config: TrainConfig | None = None,
    progress: Callable[[TrainProgress], None] | None = None,
) -> tuple[GraspModel, TrainReport]:
    """Train classifier and prior on grasp trials.

    Args:
        voxels: ``(O, 1, g, g, g)`` occupancy per object view (numpy or torch; any dtype).
        dims: ``(O, 3)`` object dims per view, metres.
        view_index: ``(M,)`` int, the view of each trial.
        theta: ``(M, 10)`` grasps in their view's object frame.
        labels: ``(M,)`` 1 = the grasp lifted the object, 0 = it did not.
        config: training settings (:class:`TrainConfig`).
        progress: called with a :class:`TrainProgress` after every epoch.

    Returns:
        ``(model, report)``: the trained, calibrated :class:`GraspModel` in eval mode (its
        ``meta`` holds the report) and the :class:`TrainReport`.

    Deterministic for a given ``config.seed`` and thread count.
    """
    cfg = config or TrainConfig()
    t0 = time.perf_counter()
    old_threads = torch.get_num_threads()
    if cfg.num_threads is not None:
        torch.set_num_threads(int(cfg.num_threads))
    try:
        return _train(voxels, dims, view_index, theta, labels, cfg, progress, t0)
    finally:
        if cfg.num_threads is not None:
            torch.set_num_threads(old_threads)


def _train(voxels, dims, view_index, theta, labels, cfg, progress, t0):
    vox, dims_t, vi, th, y = _as_tensors(voxels, dims, view_index, theta, labels, cfg.model.grid)
    O = vox.shape[0]
    rng = np.random.default_rng(cfg.seed)
    torch.manual_seed(cfg.seed)

    val_mask = _split(O, vi, cfg.val_fraction, rng)
    train_trials = torch.nonzero(~val_mask).squeeze(1)
    val_trials = torch.nonzero(val_mask).squeeze(1)
    y_train = y[train_trials]
    if y_train.min() == y_train.max():
        raise InputError(
            "labels", "the training trials need both successful and failed grasps to learn from"
        )
    succ_train = train_trials[y_train > 0.5]
    train_views = torch.unique(vi[train_trials])

    model = GraspModel(cfg.model)
    clf, prior = model.classifier, model.prior
    with torch.no_grad():
        m, s = _norm_stats(th[train_trials], 1e-2)
        clf.theta_mean.copy_(m)
        clf.theta_std.copy_(s)
        m, s = _norm_stats(dims_t[train_views], 1e-3)
        clf.dims_mean.copy_(m)
        clf.dims_std.copy_(s)
        m, s = _norm_stats(th[succ_train], 1e-2)
        prior.theta_mean.copy_(m)
        prior.theta_std.copy_(s)

    params = list(model.parameters())
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.epochs, eta_min=0.05 * cfg.lr)
    pos_weight = torch.tensor(cfg.pos_weight)

    groups = _group_by_view(vi, train_trials)
    group_views = sorted(groups)
    y_val = y[val_trials]
    has_val = val_trials.numel() > 0
    val_two_class = has_val and float(y_val.min()) != float(y_val.max())

    hist_train, hist_val, hist_auc, hist_nll = [], [], [], []
    best_loss, best_epoch, best_state = math.inf, 0, None
    for epoch in range(cfg.epochs):
        model.train()
        order = [group_views[i] for i in rng.permutation(len(group_views))]
        sum_bce, sum_nll, n_seen, n_succ = 0.0, 0.0, 0, 0
        for views, trials, local in _batches(groups, order, cfg):
            vb, thb = vox[views].float(), th[trials]
            if cfg.mirror:
                flips = torch.from_numpy(rng.integers(0, 2, size=(len(views), 2)).astype(bool))
                vb, thb = mirror_views(vb, thb, flips, local)
            feats = clf.encode(vb, dims_t[views])
            f_trial = feats[local]
            logits = clf.head(f_trial, thb)
            yb = y[trials]
            bce = F.binary_cross_entropy_with_logits(logits, yb, pos_weight=pos_weight)
            loss = bce
            succ = yb > 0.5
            if bool(succ.any()):
                nll = -prior.log_prob(f_trial[succ].detach(), thb[succ]).mean()
                loss = loss + cfg.prior_weight * nll
                sum_nll += float(nll.detach()) * int(succ.sum())
                n_succ += int(succ.sum())
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sum_bce += float(bce.detach()) * trials.numel()
            n_seen += trials.numel()
        sched.step()
        hist_train.append(sum_bce / max(n_seen, 1))
        hist_nll.append(sum_nll / n_succ if n_succ else math.nan)

        if has_val:
            z = _predict(model, vox, dims_t, vi, th, val_trials)
            val_loss = float(F.binary_cross_entropy_with_logits(z, y_val))
            auc = (
                evaluate_predictions(y_val.numpy(), torch.sigmoid(z).double().numpy()).roc_auc
                if val_two_class
                else math.nan
            )
        else:
            val_loss, auc = math.nan, math.nan
        hist_val.append(val_loss)
        hist_auc.append(auc)
        score = val_loss if has_val else hist_train[-1]
        if not cfg.keep_best or score < best_loss or best_state is None:
            best_loss, best_epoch = score, epoch
            best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
        if progress is not None:
            progress(
                TrainProgress(
                    epoch=epoch + 1,
                    epochs=cfg.epochs,
                    train_loss=hist_train[-1],
                    val_loss=val_loss,
                    val_auc=auc,
                    seconds=time.perf_counter() - t0,
                )
            )

    model.load_state_dict(best_state)
    model.eval()

    val_before = val_after = None
    temperature = 1.0
    prior_val_nll = math.nan
    if has_val:
        z = _predict(model, vox, dims_t, vi, th, val_trials).double().numpy()
        yv = y_val.numpy()
        val_before = evaluate_predictions(yv, 1.0 / (1.0 + np.exp(-z)))
        if cfg.calibrate and val_two_class:
            temperature = fit_temperature(z, yv)
            model.classifier.temperature.fill_(temperature)
        val_after = evaluate_predictions(yv, 1.0 / (1.0 + np.exp(-z / temperature)))
        succ_val = val_trials[y_val > 0.5]
        if succ_val.numel() > 0:
            prior_val_nll = _prior_nll(model, vox, dims_t, vi, th, succ_val)

    report = TrainReport(
        epochs_run=cfg.epochs,
        best_epoch=best_epoch + 1,
        train_loss=hist_train,
        val_loss=hist_val,
        val_auc=hist_auc,
        prior_nll=hist_nll,
        temperature=temperature,
        val_before=val_before,
        val_after=val_after,
        prior_val_nll=prior_val_nll,
        n_views=O,
        n_train_views=int(train_views.numel()),
        n_val_views=int(torch.unique(vi[val_trials]).numel()) if has_val else 0,
        n_train_trials=int(train_trials.numel()),
        n_val_trials=int(val_trials.numel()),
        n_success=int(y.sum()),
        seconds=time.perf_counter() - t0,
    )
    model.meta = {"train_report": report.to_dict(), "train_config": _config_dict(cfg)}
    return model, report


def _prior_nll(model, vox, dims_t, vi, th, trials) -> float:
    return float(-_predict(model, vox, dims_t, vi, th, trials, prior=True).mean())


def _config_dict(cfg: TrainConfig) -> dict:
    d = asdict(cfg)
    d["model"] = cfg.model.to_dict()
    return d
