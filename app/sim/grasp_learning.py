"""Train and evaluate the grasp model on a generated grasp dataset (``grasps.npz``).

Splits (:func:`split_dataset`):

* ``heldout_objects``: every trial on the dataset's held-out object types (never trained on);
* ``heldout_trials``: the trials of a random share of the *views* of the other objects (never
  trained on; split by view so no cloud is in both);
* ``train``: the rest (:func:`app.planning.grasp_training.train_grasp_model` splits its own
  validation views off it for early stopping and calibration).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.errors import InputError

__all__ = [
    "DEFAULT_WEIGHTS",
    "DatasetSplit",
    "evaluate_on_dataset",
    "plot_evaluation",
    "split_dataset",
    "train_on_dataset",
    "with_heldout",
]

#: Where the shipped weights live.
DEFAULT_WEIGHTS = Path(__file__).resolve().parents[1] / "planning" / "weights" / "grasp_model.pt"


@dataclass(frozen=True)
class DatasetSplit:
    """Trial indices ``(n,)`` int64 of each split of a dataset."""

    train: np.ndarray
    heldout_trials: np.ndarray
    heldout_objects: np.ndarray


def with_heldout(data: dict[str, np.ndarray], names: Sequence[str]) -> dict[str, np.ndarray]:
    """``data`` with other held-out object types than those it was generated with (a shallow
    copy): ``names`` empty trains on every type (a model to ship, whose held-out ranking is
    measured by one trained with the types held out).

    Raises:
        InputError: (field ``heldout``) a name that is no object type of ``data``.
    """
    types = set(data["view_object"].tolist())
    unknown = [n for n in names if n not in types]
    if unknown:
        raise InputError(
            "heldout", f"{unknown} are not object types of the data; its types: {sorted(types)}"
        )
    return {**data, "heldout_objects": np.asarray(list(names), dtype=data["view_object"].dtype)}


def split_dataset(
    data: dict[str, np.ndarray], heldout_view_fraction: float = 0.1, seed: int = 0
) -> DatasetSplit:
    """Split a loaded dataset (:func:`app.sim.grasp_dataset.load_dataset`) into trial sets.

    The held-out types' trials are ``heldout_objects``; of the other views, a share
    ``heldout_view_fraction`` drawn by ``seed`` holds out its trials (``heldout_trials``). A
    joined dataset (:func:`app.sim.grasp_dataset.concat_datasets`) draws them in each of its
    datasets as it would alone, so a model trained on several is measured on the held-out
    trials of one (``pnp grasp eval --data`` that one) without a view it was trained on.
    """
    if not 0.0 <= heldout_view_fraction < 1.0:
        raise InputError("heldout_view_fraction", "must be in [0, 1)")
    names = data["view_object"]
    heldout_names = set(data["heldout_objects"].tolist())
    view_is_heldout_obj = np.array([n in heldout_names for n in names.tolist()], dtype=bool)
    source = np.asarray(data.get("view_source", np.zeros(len(names), dtype=np.int64)))
    ht_views = np.zeros(len(names), dtype=bool)
    for src in np.unique(source):
        rng = np.random.default_rng(seed)
        other_views = np.flatnonzero(~view_is_heldout_obj & (source == src))
        n_ht = round(heldout_view_fraction * len(other_views))
        ht_views[rng.permutation(other_views)[:n_ht]] = True
    vi = data["view_index"]
    return DatasetSplit(
        train=np.flatnonzero(~view_is_heldout_obj[vi] & ~ht_views[vi]),
        heldout_trials=np.flatnonzero(ht_views[vi]),
        heldout_objects=np.flatnonzero(view_is_heldout_obj[vi]),
    )


def _subset(data: dict[str, np.ndarray], trials: np.ndarray):
    """(voxels (O', 1, g, g, g), dims, view_index remapped, theta, labels) of ``trials``."""
    vi = data["view_index"][trials]
    views, remap = np.unique(vi, return_inverse=True)
    voxels = data["voxels"][views][:, None].astype(np.float32)
    return voxels, data["dims"][views], remap, data["theta"][trials], data["label"][trials]


def train_on_dataset(
    data: dict[str, np.ndarray],
    config=None,
    split: DatasetSplit | None = None,
    progress: Callable | None = None,
):
    """Train the grasp model on the ``train`` split; returns ``(GraspModel, TrainReport)``.

    The model's ``meta`` records the dataset's held-out objects and sizes.
    """
    from app.planning.grasp_training import train_grasp_model

    split = split or split_dataset(data)
    if len(split.train) == 0:
        raise InputError("data", "the dataset has no training trials")
    labels = data["label"][split.train]
    if labels.min() == labels.max():
        raise InputError("data", "the training trials are all one class; generate more trials")
    voxels, dims, vi, theta, y = _subset(data, split.train)
    model, report = train_grasp_model(voxels, dims, vi, theta, y, config, progress)
    model.meta.update(
        {
            "heldout_objects": data["heldout_objects"].tolist(),
            "train_trials": len(split.train),
            "train_objects": sorted(
                set(data["view_object"][data["view_index"][split.train]].tolist())
            ),
        }
    )
    return model, report


def _predict(model, data: dict[str, np.ndarray], trials: np.ndarray) -> np.ndarray:
    from app.planning.grasp_training import predict_logits

    if len(trials) == 0:
        return np.zeros(0)
    voxels, dims, vi, theta, _ = _subset(data, trials)
    z = predict_logits(model, voxels, dims, vi, theta)
    return 1.0 / (1.0 + np.exp(-np.asarray(z, dtype=np.float64)))


def evaluate_on_dataset(
    model, data: dict[str, np.ndarray], split: DatasetSplit | None = None
) -> tuple[dict, dict[str, tuple[np.ndarray, np.ndarray]]]:
    """Metrics of ``model`` on the held-out splits.

    Returns:
        ``(metrics, predictions)``: ``metrics = {"heldout_objects": {...}, "heldout_trials":
        {...}}`` each with ``roc_auc, accuracy, brier, ece, n, n_success`` (None where a split
        is empty or one class), and ``predictions[split] = (labels, probabilities)``.
    """
    from app.planning.grasp_metrics import evaluate_predictions

    split = split or split_dataset(data)
    metrics, preds = {}, {}
    for name in ("heldout_objects", "heldout_trials"):
        trials = getattr(split, name)
        y = data["label"][trials].astype(np.float64)
        p = _predict(model, data, trials)
        preds[name] = (y, p)
        if len(trials) == 0:
            metrics[name] = {
                "roc_auc": None,
                "accuracy": None,
                "brier": None,
                "ece": None,
                "n": 0,
                "n_success": 0,
            }
        else:
            metrics[name] = evaluate_predictions(y, p).to_dict()
    return metrics, preds


def plot_evaluation(preds: dict[str, tuple[np.ndarray, np.ndarray]], out_dir: Path) -> list[Path]:
    """ROC and reliability plots of :func:`evaluate_on_dataset`'s predictions into ``out_dir``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from app.planning.grasp_metrics import reliability_curve, roc_curve

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    fig, (ax_roc, ax_rel) = plt.subplots(1, 2, figsize=(10, 4.5))
    for name, (y, p) in preds.items():
        if len(y) == 0 or y.min() == y.max():
            continue
        fpr, tpr, _ = roc_curve(y, p)
        ax_roc.plot(fpr, tpr, label=f"{name} (n={len(y)})")
        rc = reliability_curve(y, p, 10)
        ok = np.asarray(rc.count) > 0
        ax_rel.plot(
            np.asarray(rc.mean_predicted)[ok],
            np.asarray(rc.fraction_positive)[ok],
            "o-",
            label=name,
        )
    ax_roc.plot([0, 1], [0, 1], "k:", lw=0.8)
    ax_roc.set(xlabel="false positive rate", ylabel="true positive rate", title="ROC")
    ax_rel.plot([0, 1], [0, 1], "k:", lw=0.8)
    ax_rel.set(xlabel="predicted success", ylabel="observed success", title="reliability")
    for ax in (ax_roc, ax_rel):
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="best", fontsize=8)
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
    fig.tight_layout()
    path = out_dir / "grasp_eval.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path]
