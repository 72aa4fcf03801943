"""The simulated grasp dataset: views of library objects, grasp candidates from their partial-view
clouds, SAPIEN trials, written chunk by chunk and merged into one ``grasps.npz``.

Layout of an output folder::

    manifest.json          the generation settings (a rerun must match them to resume)
    chunks/chunk_00012.npz one chunk of views and trials, written atomically
    grasps.npz             the merged dataset (see :func:`merge_chunks`)

A chunk is fully determined by ``(seed, chunk index)``, so an interrupted run resumes by skipping
the chunks already on disk and gives the same data as an uninterrupted one.

The merged file holds, per view ``v`` (``V`` views): ``voxels`` ``(V, 32, 32, 32)`` uint8, ``dims``
``(V, 3)``, ``view_object`` (object preset name), ``T_world_obj``, ``T_world_objframe``,
``T_world_camera`` ``(V, 4, 4)``, ``cloud_world`` ``(V, P, 3)`` float32 padded with NaN,
``cloud_size`` ``(V,)`` and ``view_neighbours`` ``(V,)`` (neighbour objects on the table: a
cluttered view, :mod:`app.sim.grasp_clutter`; absent from data made before clutter); per trial
``t``: ``view_index``, ``theta`` ``(T, 10)`` (palm pose in the object frame + preshape, see
:mod:`app.planning.grasp_model`), ``T_world_palm`` ``(T, 4, 4)``, ``preshape``, ``kind`` (0 top, 1
side), ``label`` (1 = success), ``reason`` (index into :data:`app.sim.grasp_trials.REASONS`),
``rise_m``, ``push_m``, ``slip_m``, ``slip_deg`` (how far the object moved in the hand during the
carry, translation and rotation), ``grasp_shift_m``, ``grasp_shift_deg`` (how far it moved in the
hand from the planned grasp to the end of the carry), ``carried`` (the carry ran),
``carry_heading``, ``carry_turn_sign`` (the carry's direction and turn), ``release_ran``,
``released``, ``release_rise_m`` (the trial's put-down and release: whether the open hand let go;
absent from data made before the release was part of the trial), ``open_flex`` (the open hand of
the trial, proximal flex in rad: :attr:`DatasetConfig.open_hand`; absent from data made before the
per-grasp open hand, all straight); and ``heldout_objects``, ``reasons``.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from app.errors import InputError, PerceptionError
from app.sim.grasp_candidates import (
    CandidateConfig,
    ViewConfig,
    approach_kind,
    random_camera,
    render_view_clouds,
    rest_poses,
    sample_candidates,
)
from app.sim.grasp_clutter import (
    ClutterConfig,
    clear_of_points,
    footprint,
    place_neighbours,
    settle_together,
)
from app.sim.grasp_trials import REASONS, GraspTrial, TrialConfig, run_trial

if TYPE_CHECKING:
    from app.distributed import RayConfig

__all__ = [
    "DEFAULT_HELDOUT",
    "DEFAULT_OBJECTS",
    "DatasetConfig",
    "GenerationSummary",
    "concat_datasets",
    "generate_chunk",
    "generate_dataset",
    "load_dataset",
    "merge_chunks",
    "settle_object",
    "write_chunk",
]

#: Library presets used by default (every preset of app.objects.library at the time of writing).
DEFAULT_OBJECTS: tuple[str, ...] = (
    "cracker_box",
    "sugar_box",
    "mustard_bottle",
    "tomato_soup_can",
    "pitcher",
    "gelatin_box",
    "potted_meat_can",
    "bleach_bottle",
    "mug",
    "duplo_2x2",
    "duplo_2x4",
    "duplo_1x2",
)
#: Object types kept out of training entirely (a box and a can; boxes and round objects remain).
#: How the trials open the hand (:attr:`DatasetConfig.open_hand`).
OPEN_HANDS: tuple[str, ...] = ("per_grasp", "straight")
DEFAULT_HELDOUT: tuple[str, ...] = ("sugar_box", "tomato_soup_can")

#: Default sampling weights (others 1): the three brick presets count as one object type, the
#: pitcher (wider than the open hand, almost never graspable) half.
_DEFAULT_WEIGHTS = {"duplo_2x2": 1 / 3, "duplo_2x4": 1 / 3, "duplo_1x2": 1 / 3, "pitcher": 0.5}

DATASET_FILE = "grasps.npz"
#: Per-trial arrays a chunk may add (kept by :func:`merge_chunks` when every chunk has them):
#: ``p_grasp``, the planner's F of a grasp it chose (:mod:`app.grasp_mining`).
OPTIONAL_TRIAL_KEYS: tuple[str, ...] = (
    "p_grasp",
    "release_ran",
    "released",
    "release_rise_m",
    "open_flex",
    "release_move_m",
    "release_turn_deg",
)
#: Per-view arrays a chunk may add (kept by :func:`merge_chunks` when every chunk has them):
#: ``view_neighbours``, the number of neighbour objects of the view (0: alone).
OPTIONAL_VIEW_KEYS: tuple[str, ...] = ("view_neighbours",)
#: The per-trial arrays read off a trial's outcome (:func:`trial_outcome`), with their dtypes.
TRIAL_OUTCOME_DTYPES: dict[str, type] = {
    "label": np.int8,
    "reason": np.int8,
    "rise_m": np.float32,
    "push_m": np.float32,
    "slip_m": np.float32,
    "slip_deg": np.float32,
    "grasp_shift_m": np.float32,
    "grasp_shift_deg": np.float32,
    "carried": bool,
    "wall_s": np.float32,
    "release_ran": bool,
    "released": bool,
    "release_rise_m": np.float32,
    "release_move_m": np.float32,
    "release_turn_deg": np.float32,
}
MANIFEST_FILE = "manifest.json"
_FORMAT = "pnp-grasp-dataset/2"


@dataclass(frozen=True)
class GuideConfig:
    """Model-guided trials: each view's trials are the grasps a grasp model rates best among a
    pool (the sampler's candidates and the model's prior samples), rather than the sampler's
    first ones. They are the model's own choices on views it has not seen, so their labels say
    where its top grasps fail (the top-1 benchmark's question, `scripts/bench_grasp_top1.py`).

    Attributes:
        weights: the guide model's weights file; "" = no guide (the sampler's candidates).
        pool: sampler candidates scored per view.
        prior_samples: the model's prior samples scored beside them.
        clear_table: only grasps the planner's table constraints allow are ranked: the closed
            hand at the grasp ``PlannerConfig.grasp_clearance`` above the table, the open one
            ``StraightLines.sweep_clearance`` (:func:`clear_of_table`); the planner never
            chooses the others, so their trials teach it nothing.
    """

    weights: str = ""
    pool: int = 200
    prior_samples: int = 100
    clear_table: bool = False

    def __post_init__(self) -> None:
        if self.pool < 1:
            raise InputError("guide.pool", f"must be >= 1, got {self.pool}")
        if self.prior_samples < 0:
            raise InputError("guide.prior_samples", f"must be >= 0, got {self.prior_samples}")

    @property
    def active(self) -> bool:
        return bool(self.weights)


@dataclass(frozen=True)
class DatasetConfig:
    """Settings of a generation run.

    Attributes:
        objects: the object types to sample views of: library preset names, and the random
            boxes and cylinders ``random_box``, ``random_cylinder``
            (:func:`app.objects.library.random_shape`; ``size_jitter`` does not apply to them).
        object_weights: relative sampling weights of ``objects`` (None: each brick preset
            ``duplo_*`` 1/3, the pitcher 1/2, every other object 1).
        heldout_objects: presets whose trials are for the held-out test only.
        grasps_per_view: trials per rendered view.
        chunk_trials: trials per chunk file.
        p_lying: probability of a lying rest pose where the shape has one.
        position_range: object x, y on the table (world, m): centre +- half range.
        settle_s: seconds the object alone settles before its view is rendered.
        settle_limit_m, settle_limit_rad: a rest pose that moves more is rejected (upright used).
        friction_range: object friction (static = dynamic * 1.15) drawn per view.
        size_jitter: object variety: per view, each dimension of the preset scaled by its own
            factor in ``[1 - size_jitter, 1 + size_jitter]``
            (:func:`app.objects.library.vary_size`; the mass with the volume); 0 = the presets
            as they are.
        open_hand: how each trial opens the hand: ``"per_grasp"`` as the robot does
            (:func:`app.planning.arm.open_flex_for` on the view's cloud: straight, or spread
            where the object reaches into a straight finger; stored per trial as
            ``open_flex``), or ``"straight"`` (every trial ``trial.drives.proximal_open``: the
            hand of the datasets made before the per-grasp open hand).
        clutter: the share of views with neighbour objects and how they are placed
            (:mod:`app.sim.grasp_clutter`; share 0, the default: every view alone, as the
            datasets made before clutter).
        guide: model-guided trials (:class:`GuideConfig`; none by default).
        view, candidates, trial: the components' configs.
    """

    objects: tuple[str, ...] = DEFAULT_OBJECTS
    object_weights: tuple[float, ...] | None = None
    heldout_objects: tuple[str, ...] = DEFAULT_HELDOUT
    grasps_per_view: int = 10
    chunk_trials: int = 100
    p_lying: float = 0.35
    position: tuple[float, float] = (0.6, 0.0)
    position_jitter: float = 0.1
    settle_s: float = 0.5
    settle_limit_m: float = 0.005
    settle_limit_rad: float = np.deg2rad(3.0)
    friction_range: tuple[float, float] = (0.5, 1.0)
    size_jitter: float = 0.0
    open_hand: str = "per_grasp"
    clutter: ClutterConfig = field(default_factory=ClutterConfig)
    guide: GuideConfig = field(default_factory=GuideConfig)
    view: ViewConfig = field(default_factory=ViewConfig)
    candidates: CandidateConfig = field(default_factory=CandidateConfig)
    trial: TrialConfig = field(default_factory=TrialConfig)

    def __post_init__(self) -> None:
        if self.grasps_per_view < 1:
            raise InputError("grasps_per_view", "must be >= 1")
        if self.chunk_trials < 1:
            raise InputError("chunk_trials", "must be >= 1")
        if self.open_hand not in OPEN_HANDS:
            raise InputError("open_hand", f"expected one of {OPEN_HANDS}, got {self.open_hand!r}")
        if self.object_weights is not None and (
            len(self.object_weights) != len(self.objects)
            or min(self.object_weights) < 0
            or sum(self.object_weights) <= 0
        ):
            raise InputError("object_weights", "need one non-negative weight per object")
        from app.objects.library import MAX_SIZE_FRACTION

        if not 0.0 <= self.size_jitter <= MAX_SIZE_FRACTION:
            raise InputError(
                "size_jitter", f"must be within [0, {MAX_SIZE_FRACTION}], got {self.size_jitter}"
            )
        from app.objects.library import PRESETS, RANDOM_SHAPES

        known = [*PRESETS, *RANDOM_SHAPES]
        strange = [o for o in self.objects if o not in known]
        if strange:
            raise InputError(
                "objects", f"unknown object types {strange}; valid: {', '.join(sorted(known))}"
            )
        unknown = [h for h in self.heldout_objects if h not in self.objects]
        if unknown:
            raise InputError("heldout_objects", f"{unknown} are not among the objects")

    def weights(self) -> np.ndarray:
        """Normalised sampling probabilities of :attr:`objects`."""
        if self.object_weights is None:
            w = np.array([_DEFAULT_WEIGHTS.get(o, 1.0) for o in self.objects])
        else:
            w = np.asarray(self.object_weights, dtype=np.float64)
        return w / w.sum()

    def fingerprint(self) -> dict:
        """The settings that determine the data (compared when a run resumes). ``size_jitter``,
        ``open_hand`` and ``clutter``, added after the format's first runs, are left out at 0,
        ``"straight"`` and share 0 (so those runs still resume, as what they were made with).
        The per-grasp open hand adds how far it takes the object's unseen side to reach
        (:data:`app.planning.arm.OPEN_UNSEEN_DEPTH_M`): data chosen on another reach, or on
        the observed points alone, does not resume as this. A guide adds its weights' content
        hash (``guide.sha256``): another model's choices do not resume as these."""
        d = asdict(self)
        if not self.guide.active:
            del d["guide"]
        else:
            import hashlib

            digest = hashlib.sha256(Path(self.guide.weights).read_bytes()).hexdigest()
            d["guide"] = {
                "sha256": digest,
                "pool": self.guide.pool,
                "prior_samples": self.guide.prior_samples,
            }
            if self.guide.clear_table:  # left out when off: the sets made before it resume
                d["guide"]["clear_table"] = True
        if d["size_jitter"] == 0.0:
            del d["size_jitter"]
        if d["open_hand"] == "straight":
            del d["open_hand"]
        else:
            from app.planning.arm import OPEN_UNSEEN_DEPTH_M

            d["open_unseen_depth_m"] = OPEN_UNSEEN_DEPTH_M
        if d["clutter"]["share"] == 0.0:
            del d["clutter"]
        return json.loads(json.dumps(d, default=float))


@dataclass(frozen=True)
class GenerationSummary:
    """What a generation run produced.

    Attributes:
        path: the merged dataset file.
        n_trials, n_views, n_positive: totals of the merged file.
        positive_rate: ``n_positive / n_trials``.
        chunks_total, chunks_skipped: chunk counts (skipped = already on disk).
        reasons: count per outcome reason.
        per_object: ``{name: {"trials", "positive_rate"}}``.
        wall_s: seconds of this run; trials_per_hour: the rate of the chunks generated now.
    """

    path: Path
    n_trials: int
    n_views: int
    n_positive: int
    positive_rate: float
    chunks_total: int
    chunks_skipped: int
    reasons: dict[str, int]
    per_object: dict[str, dict[str, float]]
    wall_s: float
    trials_per_hour: float

    def to_dict(self) -> dict:
        d = asdict(self)
        d["path"] = str(self.path)
        return d


# --------------------------------------------------------------------------------------------
# One view
# --------------------------------------------------------------------------------------------


def settle_object(
    convex_pieces: Sequence,
    T_world_obj: np.ndarray,
    seconds: float,
    density: float,
    friction: tuple[float, float],
    trial: TrialConfig,
) -> np.ndarray:
    """Let the object alone settle on the trial's table; return its ``(4, 4)`` rest pose."""
    return settle_together((convex_pieces, T_world_obj, density, friction), (), seconds, trial)[0]


def _rotation_angle(R: np.ndarray) -> float:
    return float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


def _draw_object(name: str, config: DatasetConfig, rng: np.random.Generator):
    """An object of type ``name`` as a view draws it: a preset sized (``config.size_jitter``),
    or a random box or cylinder (:data:`app.objects.library.RANDOM_SHAPES`, its own size), its
    friction, its rest poses, the one drawn (upright, or lying with ``config.p_lying``) and a
    yaw. Returns ``(model, friction, poses, T_rest, T_yaw)``, ``T_yaw`` ``(4, 4)`` the turn
    about z at the table's height."""
    from app.objects.library import PRESETS, RANDOM_SHAPES, build_object, random_shape, vary_size

    if name in RANDOM_SHAPES:
        spec = random_shape(name, rng)
    else:
        spec = vary_size(PRESETS[name], rng, config.size_jitter)
    model = build_object(spec)
    mu = rng.uniform(*config.friction_range)
    friction = (min(1.15 * mu, 1.2), mu)
    poses = rest_poses(model.shape, model.visual)
    T_rest = poses[0]
    if len(poses) > 1 and rng.random() < config.p_lying:
        T_rest = poses[1 + rng.integers(len(poses) - 1)]
    yaw = rng.uniform(-np.pi, np.pi)
    c, s = np.cos(yaw), np.sin(yaw)
    T_yaw = np.eye(4)
    T_yaw[:2, :2] = [[c, -s], [s, c]]
    T_yaw[2, 3] = config.trial.table_height
    return model, friction, poses, T_rest, T_yaw


def _sample_view(name: str, config: DatasetConfig, rng: np.random.Generator):
    """One view of ``name``: rest pose, settled pose, camera, cloud. Returns a dict."""
    model, friction, poses, T_rest, T_place = _draw_object(name, config, rng)
    T_place[:2, 3] = np.asarray(config.position) + rng.uniform(
        -config.position_jitter, config.position_jitter, 2
    )
    T0 = T_place @ T_rest
    T_settled = settle_object(
        model.collision, T0, config.settle_s, model.density, friction, config.trial
    )
    moved = np.linalg.norm(T_settled[:3, 3] - T0[:3, 3])
    turned = _rotation_angle(T_settled[:3, :3].T @ T0[:3, :3])
    if moved > config.settle_limit_m or turned > config.settle_limit_rad:
        T0 = T_place @ poses[0]  # not a stable rest: upright instead
        T_settled = settle_object(
            model.collision, T0, config.settle_s, model.density, friction, config.trial
        )
    neighbours = []
    if config.clutter.share > 0.0 and rng.random() < config.clutter.share:
        T_settled, neighbours = _clutter(model, friction, T_settled, config, rng)
    visual = model.visual.copy()
    visual.apply_transform(T_settled)
    others = []
    for n in neighbours:
        m = n.model.visual.copy()
        m.apply_transform(n.T_world_obj)
        others.append(m)
    centre = np.asarray(visual.bounds).mean(axis=0)
    for _ in range(8):
        T_cam = random_camera(centre, rng, config.view)
        try:
            cloud, other_cloud = render_view_clouds(visual, T_cam, rng, config.view, others)
            break
        except PerceptionError:
            continue
    else:
        return None
    return {
        "model": model,
        "friction": friction,
        "T_world_obj": T_settled,
        "T_world_camera": T_cam,
        "cloud": cloud,
        "neighbours": neighbours,
        "neighbour_cloud": other_cloud,
    }


def _clutter(model, friction, T_settled: np.ndarray, config: DatasetConfig, rng):
    """Neighbours around a settled view object (:mod:`app.sim.grasp_clutter`), settled with it.

    Neighbours are drawn from the objects that are not held out (their sampling weights), sized,
    rested and turned as a view's object is. Returns the object's pose and the neighbours; when
    settling them moved the object beyond the view's settle limits, the object's pose before and
    no neighbours (the view stays alone).
    """
    cc = config.clutter
    names = [o for o in config.objects if o not in config.heldout_objects]
    if not names:
        return T_settled, []
    w = config.weights()[[config.objects.index(o) for o in names]]
    w = w / w.sum()
    cands = []
    for _ in range(int(rng.integers(cc.neighbours[0], cc.neighbours[1] + 1))):
        name = names[rng.choice(len(names), p=w)]
        nm, nm_friction, _, T_rest, T_yaw = _draw_object(name, config, rng)
        cands.append((name, nm, T_yaw @ T_rest, nm_friction))
    visual = model.visual.copy()
    visual.apply_transform(T_settled)
    neighbours = place_neighbours(footprint(visual), cands, rng, cc)
    if not neighbours:
        return T_settled, []
    T_pick, T_others = settle_together(
        (model.collision, T_settled, model.density, friction),
        neighbours,
        config.settle_s,
        config.trial,
    )
    moved = np.linalg.norm(T_pick[:3, 3] - T_settled[:3, 3])
    turned = _rotation_angle(T_pick[:3, :3].T @ T_settled[:3, :3])
    if moved > config.settle_limit_m or turned > config.settle_limit_rad:
        return T_settled, []
    for n, T in zip(neighbours, T_others, strict=True):
        n.T_world_obj = T
    return T_pick, neighbours


# --------------------------------------------------------------------------------------------
# Chunks
# --------------------------------------------------------------------------------------------


def _chunk_path(out_dir: Path, index: int) -> Path:
    return Path(out_dir) / "chunks" / f"chunk_{index:05d}.npz"


def trial_outcome(r: GraspTrial) -> dict[str, object]:
    """The dataset's per-trial values of an outcome (the keys of :data:`TRIAL_OUTCOME_DTYPES`);
    the sampled and the mined trials store the same."""
    return {
        "label": int(r.success),
        "reason": r.reason_code,
        "rise_m": r.rise_m,
        "push_m": r.push_m,
        "slip_m": r.slip_m,
        "slip_deg": r.slip_deg,
        "grasp_shift_m": r.grasp_shift_m,
        "grasp_shift_deg": r.grasp_shift_deg,
        "carried": r.carried,
        "wall_s": r.wall_s,
        "release_ran": r.release_ran,
        "released": r.released,
        "release_rise_m": r.release_rise_m,
        "release_move_m": r.release_move_m,
        "release_turn_deg": r.release_turn_deg,
    }


def _open_flex(
    T_world_palm: np.ndarray,
    preshape: np.ndarray,
    cloud: np.ndarray,
    T_world_camera: np.ndarray,
    config: DatasetConfig,
) -> list[float]:
    """Each candidate's open hand (proximal flex, rad) by ``config.open_hand``, chosen on the
    view's cloud and its unseen side as the planner chooses it."""
    if config.open_hand == "straight":
        return [float(config.trial.drives.proximal_open)] * len(preshape)
    import torch

    from app.planning.arm import open_flex_for, with_unseen_side

    points = with_unseen_side(
        torch.as_tensor(np.asarray(cloud, dtype=np.float64)),
        torch.as_tensor(np.asarray(T_world_camera, dtype=np.float64)[:3, 3]),
    )
    flex = open_flex_for(
        torch.as_tensor(np.asarray(T_world_palm, dtype=np.float64)),
        torch.as_tensor(np.asarray(preshape, dtype=np.float64)),
        points,
        config.trial.drives,
    )
    return [float(f) for f in flex]


_GUIDES: dict[str, object] = {}  # this process's guide models, by weights path


def clear_of_table(
    T_world_palm: np.ndarray, preshape: np.ndarray, open_flex: np.ndarray, table_height: float
) -> np.ndarray:
    """``(n,)`` whether each grasp's hand clears the table as the planner requires at the grasp
    pose: the closed hand's points (the planner's, ``PlannerConfig.hand_points_per_link``)
    ``PlannerConfig.grasp_clearance`` above it, the open hand's (``open_flex``, distal
    straight) ``StraightLines.sweep_clearance``."""
    import torch

    from app.planning.arm import hand_points_palm
    from app.planning.planner import PlannerConfig, StraightLines

    c = PlannerConfig()
    T = torch.as_tensor(np.asarray(T_world_palm, dtype=np.float64))
    s = torch.as_tensor(np.asarray(preshape, dtype=np.float64))
    flex = np.asarray(open_flex, dtype=np.float64)

    def lowest(points: torch.Tensor, rows: np.ndarray) -> np.ndarray:  # palm frame -> world z
        z = points @ T[rows, 2, :3, None] + T[rows, 2, 3, None, None]
        return z[..., 0].amin(1).numpy() - table_height

    rows = np.arange(len(s))
    closed = hand_points_palm(s, points_per_link=c.hand_points_per_link)
    ok = lowest(closed, rows) >= c.grasp_clearance
    for f in np.unique(flex):  # the open hands, straight and spread
        rows = np.flatnonzero(flex == f)
        opened = hand_points_palm(
            s[rows], proximal=float(f), distal=0.0, points_per_link=c.hand_points_per_link
        )
        ok[rows] &= lowest(opened, rows) >= StraightLines().sweep_clearance
    return ok


def _guide_model(path: str):
    from app.planning.grasp_model import GraspModel

    if path not in _GUIDES:
        _GUIDES[path] = GraspModel.load(path)
    return _GUIDES[path]


def _view_grasps(view: dict, k: int, rng: np.random.Generator, config: DatasetConfig):
    """The grasps tried on a view: ``(T_world_palm (n, 4, 4), preshape (n,), kind (n,),
    open_flex (n,), p_grasp (n,) or None)``, ``n <= k``; None when a cluttered view has no
    candidate whose open hand clears the neighbours.

    Unguided, the sampler's first ``k`` candidates (of a cluttered view: the first ``k`` of
    ``k * clutter.candidate_factor`` that clear the neighbours' points); guided
    (:class:`GuideConfig`), the ``k`` best by the guide's F among ``guide.pool`` candidates and
    ``guide.prior_samples`` samples of its prior (those that clear the neighbours), with their F.
    """
    guide = config.guide
    neighbours = view["neighbours"]
    if guide.active:
        n_c = guide.pool
    elif neighbours:
        n_c = k * config.clutter.candidate_factor
    else:
        n_c = k
    cands = sample_candidates(view["cloud"], n_c, rng, config.candidates, config.trial.table_height)
    T, pre, kind = cands.T_world_palm, cands.preshape, cands.kind
    p = None
    if guide.active:
        import torch

        scorer = _guide_model(guide.weights).for_object(view["cloud"])
        with torch.no_grad():
            theta = scorer.theta_from_world(torch.as_tensor(T), torch.as_tensor(pre))
            if guide.prior_samples:
                seed = int(rng.integers(1 << 31))
                theta_p = scorer.sample(guide.prior_samples, seed=seed).double()
                T_p, pre_p = scorer.world_from_theta(theta_p)
                T = np.concatenate([T, T_p.numpy()])
                pre = np.concatenate([pre, np.clip(pre_p.numpy(), 0.0, 0.5 * math.pi)])
                # a prior sample's kind by its approach, as the mined grasps'
                kind = np.concatenate([kind, approach_kind(T_p.numpy()).astype(kind.dtype)])
                theta = torch.cat([theta, theta_p])
            p = scorer.success(theta).double().numpy()
    flex = np.asarray(_open_flex(T, pre, view["cloud"], view["T_world_camera"], config))
    clear = np.ones(len(pre), dtype=bool)
    if neighbours:  # only candidates whose open hand clears the neighbours' points
        clear &= clear_of_points(
            T, pre, flex, view["neighbour_cloud"], config.trial.approach_m, config.clutter
        )
    if guide.active and guide.clear_table:
        clear &= clear_of_table(T, pre, flex, config.trial.table_height)
    ok = np.flatnonzero(clear)
    if len(ok) == 0:
        return None
    keep = ok[np.argsort(-p[ok], kind="stable")][:k] if p is not None else ok[:k]
    return (
        T[keep],
        pre[keep],
        kind[keep],
        [float(f) for f in flex[keep]],
        None if p is None else p[keep],
    )


def generate_chunk(
    index: int,
    n_trials: int,
    seed: int,
    config: DatasetConfig,
    out_dir: Path | None = None,
    on_trial: Callable[[], None] | None = None,
) -> dict[str, np.ndarray]:
    """Generate chunk ``index`` (``n_trials`` trials, seeded by ``(seed, index)``).

    Written atomically to ``out_dir/chunks/chunk_XXXXX.npz`` when ``out_dir`` is given.
    Returns the chunk's arrays (views: ``view_object``, ``T_world_obj``, ``T_world_camera``,
    ``cloud_world`` (V, P, 3) NaN-padded, ``cloud_size``, ``view_neighbours``; trials:
    ``view_index``, ``T_world_palm``, ``preshape``, ``open_flex``, ``kind``, ``label``,
    ``reason``, ``rise_m``, ``push_m``, ``slip_m``, ``slip_deg``,
    ``grasp_shift_m``, ``grasp_shift_deg``, ``carried``, ``carry_heading``, ``carry_turn_sign``,
    ``wall_s``, ``release_ran``, ``released``, ``release_rise_m``).
    """
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(index)]))
    P = config.view.max_points
    views: dict[str, list] = {
        k: [] for k in ("view_object", "T_world_obj", "T_world_camera", "view_neighbours")
    }
    clouds: list[np.ndarray] = []
    trials: dict[str, list] = {
        k: []
        for k in (
            "view_index",
            "T_world_palm",
            "preshape",
            "open_flex",
            "kind",
            "carry_heading",
            "carry_turn_sign",
            *TRIAL_OUTCOME_DTYPES,
        )
    }
    guided: list[float] = []  # the guide's F of each trial (guided runs only)
    done = 0
    while done < n_trials:
        name = config.objects[rng.choice(len(config.objects), p=config.weights())]
        view = _sample_view(name, config, rng)
        if view is None:
            continue
        k = min(config.grasps_per_view, n_trials - done)
        neighbours = view["neighbours"]
        chosen = _view_grasps(view, k, rng, config)
        if chosen is None:
            continue
        T_palm, preshape, kind, flex, p_guide = chosen
        v = len(clouds)
        views["view_object"].append(name)
        views["T_world_obj"].append(view["T_world_obj"])
        views["T_world_camera"].append(view["T_world_camera"])
        views["view_neighbours"].append(len(neighbours))
        clouds.append(view["cloud"].astype(np.float32))
        others = [(n.model.collision, n.T_world_obj) for n in neighbours]
        for j in range(len(preshape)):
            # the carry goes in any horizontal direction, turning either way
            heading = float(rng.uniform(0.0, 2.0 * math.pi))
            turn_sign = float(rng.choice((-1.0, 1.0)))
            r = run_trial(
                view["model"].collision,
                view["T_world_obj"],
                T_palm[j],
                float(preshape[j]),
                replace(config.trial, drives=replace(config.trial.drives, proximal_open=flex[j])),
                object_friction=view["friction"],
                object_density=view["model"].density,
                carry_heading=heading,
                carry_turn_sign=turn_sign,
                neighbours=others,
            )
            trials["view_index"].append(v)
            trials["T_world_palm"].append(T_palm[j])
            trials["preshape"].append(preshape[j])
            trials["open_flex"].append(flex[j])
            trials["kind"].append(kind[j])
            if p_guide is not None:
                guided.append(p_guide[j])
            trials["carry_heading"].append(heading)
            trials["carry_turn_sign"].append(turn_sign)
            for key, value in trial_outcome(r).items():
                trials[key].append(value)
            if on_trial is not None:
                on_trial()
        done += len(preshape)
    cloud_arr = np.full((len(clouds), P, 3), np.nan, dtype=np.float32)
    for i, cl in enumerate(clouds):
        cloud_arr[i, : len(cl)] = cl
    out = {
        "view_object": np.array(views["view_object"]),
        "T_world_obj": np.array(views["T_world_obj"], dtype=np.float64),
        "T_world_camera": np.array(views["T_world_camera"], dtype=np.float64),
        "cloud_world": cloud_arr,
        "cloud_size": np.array([len(c) for c in clouds], dtype=np.int32),
        "view_neighbours": np.array(views["view_neighbours"], dtype=np.int8),
        "view_index": np.array(trials["view_index"], dtype=np.int32),
        "T_world_palm": np.array(trials["T_world_palm"], dtype=np.float64),
        "preshape": np.array(trials["preshape"], dtype=np.float64),
        "open_flex": np.array(trials["open_flex"], dtype=np.float32),
        "kind": np.array(trials["kind"], dtype=np.int8),
        "carry_heading": np.array(trials["carry_heading"], dtype=np.float32),
        "carry_turn_sign": np.array(trials["carry_turn_sign"], dtype=np.int8),
        **{k: np.array(trials[k], dtype=dt) for k, dt in TRIAL_OUTCOME_DTYPES.items()},
    }
    if config.guide.active:
        out["p_grasp"] = np.array(guided, dtype=np.float32)
    if out_dir is not None:
        write_chunk(out_dir, index, out)
    return out


def write_chunk(out_dir: Path, index: int, chunk: dict[str, np.ndarray]) -> Path:
    """Write ``chunk`` (:func:`generate_chunk`'s arrays) atomically as chunk ``index``."""
    path = _chunk_path(Path(out_dir), index)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.npz")
    np.savez_compressed(tmp, **chunk)
    os.replace(tmp, path)
    return path


def _worker(args: tuple) -> tuple[int, int, float]:
    index, n, seed, config, out_dir = args
    t0 = time.perf_counter()
    out = generate_chunk(index, n, seed, config, out_dir)
    return index, len(out["label"]), time.perf_counter() - t0


def _chunk_sizes(n_trials: int, chunk_trials: int) -> list[int]:
    n_chunks = math.ceil(n_trials / chunk_trials)
    return [min(chunk_trials, n_trials - i * chunk_trials) for i in range(n_chunks)]


def _check_manifest(out_dir: Path, n_trials: int, seed: int, config: DatasetConfig) -> None:
    manifest = {
        "format": _FORMAT,
        "trials": int(n_trials),
        "seed": int(seed),
        "config": config.fingerprint(),
    }
    path = out_dir / MANIFEST_FILE
    if path.is_file():
        old = json.loads(path.read_text())
        same = old.get("seed") == manifest["seed"] and old.get("config") == manifest["config"]
        if not same:
            raise InputError(
                "out",
                f"{out_dir} holds a run with other settings (seed or config); use a new --out "
                "folder or the same settings to resume",
            )
        if old.get("trials") == manifest["trials"]:
            return
    out_dir.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(manifest, indent=1))


def generate_dataset(
    out_dir: Path,
    n_trials: int,
    *,
    workers: int = 2,
    seed: int = 0,
    config: DatasetConfig | None = None,
    progress: bool = True,
    ray: RayConfig | None = None,
) -> GenerationSummary:
    """Generate ``n_trials`` trials into ``out_dir`` (resuming), then merge to ``grasps.npz``.

    Chunks already on disk are skipped, so rerunning an interrupted command continues it.
    ``workers`` processes run chunks in parallel (1 = in this process). With ``ray`` the chunks
    are Ray tasks instead (:func:`app.distributed.ray_map`; ``workers`` is the CPU count of a
    local start) and this process writes each chunk as its task finishes: the same files.
    A tqdm bar on stderr counts trials when ``progress``.
    """
    config = config or DatasetConfig()
    if n_trials < 1:
        raise InputError("trials", f"must be >= 1, got {n_trials}")
    if workers < 1:
        raise InputError("workers", f"must be >= 1, got {workers}")
    if ray is not None:
        ray.check()  # a wrong --ray address fails before the output folder is touched
    out_dir = Path(out_dir)
    _check_manifest(out_dir, n_trials, seed, config)
    sizes = _chunk_sizes(n_trials, config.chunk_trials)
    todo = [i for i in range(len(sizes)) if not _chunk_path(out_dir, i).is_file()]
    skipped = len(sizes) - len(todo)
    t0 = time.perf_counter()
    from tqdm import tqdm

    bar = tqdm(
        total=n_trials,
        initial=sum(sizes[i] for i in range(len(sizes)) if i not in set(todo)),
        unit="trial",
        file=sys.stderr,
        disable=not progress,
        smoothing=0.05,
    )
    made = 0
    try:
        if ray is not None:
            from contextlib import closing

            from app.distributed import ray_map

            if ray.address is None and ray.num_cpus is None:
                ray = replace(ray, num_cpus=workers)
            jobs = [(i, sizes[i], seed, config) for i in todo]
            with closing(ray_map(generate_chunk, jobs, ray)) as results:
                for k, chunk in results:
                    write_chunk(out_dir, todo[k], chunk)
                    bar.update(len(chunk["label"]))
                    made += len(chunk["label"])
        elif workers == 1 or len(todo) <= 1:
            for i in todo:
                generate_chunk(i, sizes[i], seed, config, out_dir, on_trial=lambda: bar.update(1))
                made += sizes[i]
        else:
            import multiprocessing as mp

            ctx = mp.get_context("spawn")
            jobs = [(i, sizes[i], seed, config, out_dir) for i in todo]
            with ctx.Pool(processes=workers) as pool:
                for _, n, _ in pool.imap_unordered(_worker, jobs):
                    bar.update(n)
                    made += n
    finally:
        bar.close()
    wall = time.perf_counter() - t0
    path = merge_chunks(out_dir, n_chunks=len(sizes), config=config)
    data = load_dataset(path)
    label = data["label"]
    names = data["view_object"][data["view_index"]]
    per_object = {}
    for name in sorted(set(names.tolist())):
        m = names == name
        per_object[name] = {"trials": int(m.sum()), "positive_rate": float(label[m].mean())}
    reasons = {r: int((data["reason"] == i).sum()) for i, r in enumerate(REASONS)}
    return GenerationSummary(
        path=path,
        n_trials=len(label),
        n_views=len(data["view_object"]),
        n_positive=int(label.sum()),
        positive_rate=float(label.mean()) if len(label) else 0.0,
        chunks_total=len(sizes),
        chunks_skipped=skipped,
        reasons=reasons,
        per_object=per_object,
        wall_s=wall,
        trials_per_hour=3600.0 * made / wall if made and wall > 0 else 0.0,
    )


# --------------------------------------------------------------------------------------------
# Merge and load
# --------------------------------------------------------------------------------------------


def merge_chunks(
    out_dir: Path, n_chunks: int | None = None, config: DatasetConfig | None = None
) -> Path:
    """Merge the chunk files of ``out_dir`` into ``out_dir/grasps.npz`` and return its path.

    Computes per view the object frame and 32^3 voxels of the cloud and per trial ``theta`` in
    that frame (:mod:`app.planning.grasp_model`). ``n_chunks`` limits the merge to chunks
    ``0..n_chunks-1`` (all present chunks by default).
    """
    import torch

    from app.planning.grasp_model import matrix_to_grasp, object_frame, voxelize

    config = config or DatasetConfig()
    out_dir = Path(out_dir)
    files = sorted((out_dir / "chunks").glob("chunk_*.npz"))
    if n_chunks is not None:
        files = [f for f in files if int(f.stem.split("_")[1]) < n_chunks]
    if not files:
        raise InputError("out", f"no chunk files under {out_dir / 'chunks'}")
    view_keys = ("view_object", "T_world_obj", "T_world_camera", "cloud_world", "cloud_size")
    trial_keys = (
        "T_world_palm",
        "preshape",
        "kind",
        "label",
        "reason",
        "rise_m",
        "push_m",
        "slip_m",
        "slip_deg",
        "grasp_shift_m",
        "grasp_shift_deg",
        "carried",
        "carry_heading",
        "carry_turn_sign",
        "wall_s",
    )
    acc: dict[str, list] = {
        k: [] for k in (*view_keys, *trial_keys, *OPTIONAL_TRIAL_KEYS, *OPTIONAL_VIEW_KEYS)
    }
    acc["view_index"] = []
    offset = 0
    for f in files:
        with np.load(f) as z:
            for k in (*view_keys, *trial_keys):
                acc[k].append(z[k])
            for k in (*OPTIONAL_TRIAL_KEYS, *OPTIONAL_VIEW_KEYS):
                if k in z.files:
                    acc[k].append(z[k])
            acc["view_index"].append(z["view_index"].astype(np.int64) + offset)
            offset += len(z["view_object"])
    # per-trial arrays that only some producers write (the planner's F of a mined grasp): kept
    # when every chunk has them
    for k in (*OPTIONAL_TRIAL_KEYS, *OPTIONAL_VIEW_KEYS):
        if len(acc[k]) != len(files):
            del acc[k]
    merged = {k: np.concatenate(v) for k, v in acc.items()}
    n_views = len(merged["view_object"])
    voxels = np.zeros((n_views, 32, 32, 32), dtype=np.uint8)
    dims = np.zeros((n_views, 3))
    T_objframe = np.zeros((n_views, 4, 4))
    for v in range(n_views):
        pts = merged["cloud_world"][v, : merged["cloud_size"][v]].astype(np.float64)
        T, d = object_frame(pts)
        T_objframe[v], dims[v] = T, d
        pts_obj = (pts - T[:3, 3]) @ T[:3, :3]
        voxels[v] = (voxelize(pts_obj, 32)[0] > 0).astype(np.uint8)
    T_obj_palm = np.linalg.inv(T_objframe[merged["view_index"]]) @ merged["T_world_palm"]
    theta = (
        matrix_to_grasp(
            torch.as_tensor(T_obj_palm, dtype=torch.float64),
            torch.as_tensor(merged["preshape"], dtype=torch.float64),
        )
        .numpy()
        .astype(np.float32)
    )
    path = out_dir / DATASET_FILE
    tmp = out_dir / f".{DATASET_FILE}.{os.getpid()}.tmp.npz"
    np.savez_compressed(
        tmp,
        format=np.array(_FORMAT),
        voxels=voxels,
        dims=dims.astype(np.float32),
        T_world_objframe=T_objframe,
        theta=theta,
        heldout_objects=np.array(list(config.heldout_objects)),
        reasons=np.array(list(REASONS)),
        **merged,
    )
    os.replace(tmp, path)
    return path


def load_dataset(path: Path) -> dict[str, np.ndarray]:
    """Load a merged dataset (a ``grasps.npz`` file or the folder holding it) as arrays.

    Raises:
        InputError: ``data`` when the file is missing or not a grasp dataset.
    """
    path = Path(path)
    if path.is_dir():
        path = path / DATASET_FILE
    if not path.is_file():
        raise InputError("data", f"no grasp dataset at {path} (run `pnp grasp gen` first)")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise InputError("data", f"{path} is not a readable .npz file: {exc}") from None
    if str(data.get("format", "")) != _FORMAT:
        raise InputError("data", f"{path} is not a grasp dataset ({_FORMAT})")
    return data


def concat_datasets(datasets: Sequence[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """One dataset of several loaded ones (:func:`load_dataset`): their views one after the
    other, the trials' ``view_index`` shifted to match, the clouds padded to the widest.

    Arrays that not every dataset has are left out. ``reasons`` is the longest of theirs (the
    reason codes only ever grew at the end, so an older list is a prefix of a newer one).
    ``view_source`` ``(V,)`` says which of them each view came from (0, 1, ...; a joined dataset's
    own sources counted on).

    Raises:
        InputError: ``data`` when a type that one dataset holds out has trials in another
            that does not hold it out (datasets that hold out different types are joined
            holding out all of them, as long as none of them trains on one), or when their
            reason lists disagree on a code.
    """
    if not datasets:
        raise InputError("data", "give at least one dataset")
    if len(datasets) == 1:
        return datasets[0]
    held = [d["heldout_objects"].tolist() for d in datasets]
    union = list(dict.fromkeys(n for h in held for n in h))
    for d, h in zip(datasets, held, strict=True):
        # A type one dataset holds out may not be training data of another.
        trained = sorted(set(d["view_object"].tolist()) & (set(union) - set(h)))
        if trained:
            raise InputError(
                "data",
                f"the datasets hold out different objects: {[tuple(x) for x in held]}, and "
                f"one of them has trials of {trained} that it does not hold out",
            )
    common = set(datasets[0]).intersection(*datasets[1:])
    meta = {"format", "heldout_objects", "reasons", "view_source"}
    width = max(d["cloud_world"].shape[1] for d in datasets)
    out: dict[str, np.ndarray] = {"format": datasets[0]["format"]}
    out["heldout_objects"] = np.array(union)
    reasons = max((d["reasons"].tolist() for d in datasets), key=len)
    for d in datasets:
        r = d["reasons"].tolist()
        if r != reasons[: len(r)]:
            raise InputError("data", f"the datasets' reason codes disagree: {r} against {reasons}")
    out["reasons"] = np.array(reasons)
    for k in sorted(common - meta):
        parts = []
        offset = 0
        for d in datasets:
            a = d[k]
            if k == "cloud_world" and a.shape[1] < width:
                pad = np.full((a.shape[0], width - a.shape[1], 3), np.nan, dtype=a.dtype)
                a = np.concatenate([a, pad], axis=1)
            if k == "view_index":
                a = a.astype(np.int64) + offset
                offset += len(d["view_object"])
            parts.append(a)
        out[k] = np.concatenate(parts)
    # Which dataset each view came from, so that a split can split each one as it would alone
    # (app.sim.grasp_learning.split_dataset).
    sources = [
        np.asarray(d.get("view_source", np.zeros(len(d["view_object"]), np.int64)))
        for d in datasets
    ]
    shift = np.cumsum([0] + [int(s.max()) + 1 if len(s) else 1 for s in sources[:-1]])
    out["view_source"] = np.concatenate(
        [s.astype(np.int64) + o for s, o in zip(sources, shift, strict=True)]
    )
    return out
