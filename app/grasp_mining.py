"""The planner's own grasps, tried: on-policy grasp trials for the classifier.

The classifier is trained on grasp candidates sampled around lone objects, but the planner does
not sample: it climbs the classifier's F, and where F is wrong it climbs into the error (the
benchmark's executed grasps are overconfident in the middle of F's range). This module runs the
planner on generated scenes (:mod:`app.bench.scenes`, a seed other than the benchmark's), takes
the distinct final grasps of its feasible starts, and tries each as a floating-hand grasp trial
(:func:`app.sim.grasp_trials.run_trial`, the same trial and label as the dataset's) on the pick
object at its true pose (alone, or with the scene's other objects at theirs:
:attr:`MiningConfig.in_scene`), carried the way that start's transfer goes. The view stored with
the trials is the perceived cloud the planner scored (the pick's segment of the scene capture),
so the classifier learns from exactly what it was asked.

Output folder: ``manifest.json`` (the settings; a resumed run must match them),
``scenes/*.yaml`` (the generated scenes), ``chunks/chunk_XXXXX.npz`` (one per scene, in the
format of :mod:`app.sim.grasp_dataset`, written atomically; a scene whose pick object is held out
of training, or that has no feasible start, gives an empty chunk) and ``grasps.npz`` (the merged
dataset, :func:`app.sim.grasp_dataset.merge_chunks`), which ``pnp grasp train --data`` takes
beside the sampled dataset.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from app.errors import InputError

__all__ = ["MiningConfig", "MiningSummary", "distinct_starts", "mine", "mine_scene"]

_FORMAT = "pnp-grasp-mining/1"
MANIFEST_FILE = "manifest.json"


@dataclass(frozen=True)
class MiningConfig:
    """Settings of a mining run.

    Attributes:
        scenes: generated scenes to plan (``gen-s<seed>-<i>``, i < scenes).
        seed: the scene generator's seed (not the benchmark's 0), also the render, planner and
            carry seed.
        grasps_per_scene: at most this many distinct feasible starts per scene, best F * H
            first.
        min_distance_m, min_angle_deg, min_preshape: two starts' grasps are distinct when the
            palms are this far apart, or turned this much, or the preshapes differ this much.
        alpha: the requests' alpha.
        heldout_objects: pick objects whose scenes are skipped (kept out of training, as in
            :data:`app.sim.grasp_dataset.DEFAULT_HELDOUT`).
        max_points: the stored view cloud is subsampled to at most this many points.
        open_hand: ``"per_grasp"``: each trial opens the hand as the robot would for its plan's
            start (its ``open_flex``); ``"straight"``: every trial straight (the mining rounds
            made before the per-grasp open hand).
        in_scene: the trials run in the scene: the other objects of the scene stand on the
            table at their true poses, and a hand link pressing on one before the carry fails
            the trial (``hit_neighbour``); off, the pick object is alone on the table (the
            mining rounds made before clutter).
        workers: worker processes (one torch thread each).
    """

    scenes: int = 400
    seed: int = 1
    grasps_per_scene: int = 8
    min_distance_m: float = 0.01
    min_angle_deg: float = 10.0
    min_preshape: float = 0.1
    alpha: float = 10.0
    heldout_objects: tuple[str, ...] = ("sugar_box", "tomato_soup_can")
    max_points: int = 4096
    open_hand: str = "per_grasp"
    in_scene: bool = False
    workers: int = 2

    def validate(self) -> None:
        for name in ("scenes", "grasps_per_scene", "max_points", "workers"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise InputError(name, f"must be an integer >= 1, got {v!r}")
        if not (math.isfinite(self.alpha) and self.alpha > 0):
            raise InputError("alpha", f"must be a finite number > 0, got {self.alpha}")
        from app.sim.grasp_dataset import OPEN_HANDS

        if self.open_hand not in OPEN_HANDS:
            raise InputError("open_hand", f"expected one of {OPEN_HANDS}, got {self.open_hand!r}")

    def fingerprint(self) -> dict:
        """The settings a resumed run must match (``open_hand`` left out at ``"straight"``
        and ``in_scene`` when off, what the runs made before the settings were)."""
        d = asdict(self)
        d.pop("workers")
        if d["open_hand"] == "straight":
            del d["open_hand"]
        if not d["in_scene"]:
            del d["in_scene"]
        return json.loads(json.dumps(d, default=float))


@dataclass(frozen=True)
class MiningSummary:
    """What a mining run made: scenes planned, skipped (held-out pick, perception failed or no
    feasible start), trials and their successes, reasons, seconds, the merged dataset."""

    scenes: int
    skipped: int
    trials: int
    successes: int
    reasons: dict[str, int]
    mean_predicted: float
    seconds: float
    dataset: str


def distinct_starts(
    T_world_palm: np.ndarray,
    preshape: np.ndarray,
    score: np.ndarray,
    feasible: np.ndarray,
    k: int,
    min_distance_m: float,
    min_angle_deg: float,
    min_preshape: float,
) -> list[int]:
    """Up to ``k`` feasible starts, best ``score`` first, each distinct from those before it.

    Args:
        T_world_palm: ``(B, 4, 4)``; preshape, score, feasible: ``(B,)``.

    Returns:
        start indices, best first.
    """
    chosen: list[int] = []
    for b in np.argsort(-np.asarray(score), kind="stable"):
        if not feasible[b]:
            continue
        same = False
        for c in chosen:
            d = float(np.linalg.norm(T_world_palm[b, :3, 3] - T_world_palm[c, :3, 3]))
            R = T_world_palm[c, :3, :3].T @ T_world_palm[b, :3, :3]
            ang = math.degrees(math.acos(float(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))
            if (
                d < min_distance_m
                and ang < min_angle_deg
                and abs(float(preshape[b] - preshape[c])) < min_preshape
            ):
                same = True
                break
        if not same:
            chosen.append(int(b))
        if len(chosen) == k:
            break
    return chosen


def _empty_chunk(max_points: int) -> dict[str, np.ndarray]:
    from app.sim.grasp_dataset import TRIAL_OUTCOME_DTYPES

    f32, f64 = np.float32, np.float64
    return {
        "view_object": np.zeros(0, dtype="<U64"),
        "T_world_obj": np.zeros((0, 4, 4), f64),
        "T_world_camera": np.zeros((0, 4, 4), f64),
        "cloud_world": np.zeros((0, max_points, 3), f32),
        "cloud_size": np.zeros(0, np.int32),
        "view_neighbours": np.zeros(0, np.int8),
        "view_index": np.zeros(0, np.int32),
        "T_world_palm": np.zeros((0, 4, 4), f64),
        "preshape": np.zeros(0, f64),
        "open_flex": np.zeros(0, f32),
        "kind": np.zeros(0, np.int8),
        "carry_heading": np.zeros(0, f32),
        "carry_turn_sign": np.zeros(0, np.int8),
        **{k: np.zeros(0, dt) for k, dt in TRIAL_OUTCOME_DTYPES.items()},
        "p_grasp": np.zeros(0, f32),
    }


def mine_scene(scene_path: Path, config: MiningConfig, planner) -> dict[str, np.ndarray]:
    """Plan one scene (joint, the shipped planner settings) and try its distinct feasible
    grasps; the chunk's arrays (empty when the scene is skipped). Trials also store
    ``p_grasp``, the planner's F of the grasp."""
    from app.bench.replay import carry_direction
    from app.errors import CaptureError, PerceptionError
    from app.objects.library import build_object
    from app.pipeline import load_planning_inputs
    from app.planning.planner import PlanRequest
    from app.sim.grasp_candidates import approach_kind
    from app.sim.grasp_dataset import trial_outcome
    from app.sim.grasp_trials import TrialConfig, run_trial

    chunk = _empty_chunk(config.max_points)
    try:
        inputs = load_planning_inputs(str(scene_path), seed=config.seed)
    except (CaptureError, PerceptionError, InputError):
        return chunk
    spec, truth = inputs.spec, inputs.capture.truth
    pick = next(o for o in truth["objects"] if o["id"] == truth["pick"])
    if pick["name"] in config.heldout_objects:
        return chunk
    request = PlanRequest(target=spec.target, alpha=config.alpha, method="joint")
    result = planner.plan(inputs.planning_scene, request)
    st = result.starts
    chosen = distinct_starts(
        st.T_world_palm_grasp,
        st.preshape,
        st.p_grasp * st.p_place,
        st.feasible,
        config.grasps_per_scene,
        config.min_distance_m,
        config.min_angle_deg,
        config.min_preshape,
    )
    if not chosen:
        return chunk
    base_dir = None if spec.source is None else spec.source.parent
    model = build_object(spec.object(pick["id"]).spec, base_dir=base_dir)
    T_world_obj = np.asarray(pick["T_world_obj"], dtype=np.float64)
    neighbours = []
    if config.in_scene:
        for o in truth["objects"]:
            if o["id"] != truth["pick"]:
                other = build_object(spec.object(o["id"]).spec, base_dir=base_dir)
                neighbours.append((other.collision, np.asarray(o["T_world_obj"], np.float64)))
    trial_config = replace(TrialConfig(), table_height=float(spec.table.height))
    cloud = np.asarray(inputs.planning_scene.Z_O, dtype=np.float32)
    if len(cloud) > config.max_points:
        rng = np.random.default_rng([config.seed, len(cloud)])
        cloud = cloud[rng.choice(len(cloud), config.max_points, replace=False)]
    padded = np.full((1, config.max_points, 3), np.nan, dtype=np.float32)
    padded[0, : len(cloud)] = cloud
    rows: dict[str, list] = {k: [] for k in chunk if k not in _VIEW_KEYS}
    for b in chosen:
        T_palm = st.T_world_palm_grasp[b]
        preshape = float(np.clip(st.preshape[b], 0.0, np.pi / 2))
        heading, turn_sign = carry_direction(T_palm, st.T_world_palm_place[b])
        # the hand opens as the robot would open it for this plan (or straight)
        flex = trial_config.drives.proximal_open
        if config.open_hand == "per_grasp":
            flex = float(st.open_flex[b])
        drives = replace(trial_config.drives, proximal_open=flex)
        r = run_trial(
            model.collision,
            T_world_obj,
            T_palm,
            preshape,
            replace(trial_config, drives=drives),
            object_density=model.density,
            carry_heading=heading,
            carry_turn_sign=turn_sign,
            neighbours=neighbours,
        )
        values = {
            "view_index": 0,
            "T_world_palm": T_palm,
            "preshape": preshape,
            "open_flex": flex,
            "kind": int(approach_kind(T_palm)),
            "carry_heading": heading,
            "carry_turn_sign": turn_sign,
            **trial_outcome(r),
            "p_grasp": float(st.p_grasp[b]),
        }
        for k, v in values.items():
            rows[k].append(v)
    out = {
        "view_object": np.array([pick["name"]], dtype="<U64"),
        "T_world_obj": T_world_obj[None],
        "T_world_camera": np.asarray(inputs.capture.T_world_camera, dtype=np.float64)[None],
        "cloud_world": padded,
        "cloud_size": np.array([len(cloud)], np.int32),
        "view_neighbours": np.array([len(neighbours)], np.int8),
    }
    for k, v in rows.items():
        out[k] = np.asarray(v, dtype=chunk[k].dtype)
    return out


_VIEW_KEYS = (
    "view_object",
    "T_world_obj",
    "T_world_camera",
    "cloud_world",
    "cloud_size",
    "view_neighbours",
)

_WORKER: dict[str, Any] = {}


def _weights_digest(weights: Path) -> str:
    return hashlib.sha256(Path(weights).read_bytes()).hexdigest()[:16]


def _init_worker(weights: str, seed: int) -> None:
    import torch

    from app.pipeline import load_grasp_model
    from app.planning.planner import JointPlanner, PlannerConfig

    torch.set_num_threads(1)
    _WORKER["planner"] = JointPlanner(load_grasp_model(weights), PlannerConfig(seed=seed))


def _mine_job(job: tuple[str, int, str, MiningConfig]) -> tuple[int, int, int]:
    from app.sim.grasp_dataset import write_chunk

    scene_path, index, out, config = job
    chunk = mine_scene(Path(scene_path), config, _WORKER["planner"])
    write_chunk(Path(out), index, chunk)
    return index, len(chunk["label"]), int(chunk["label"].sum())


def _check_manifest(out: Path, config: MiningConfig, weights: Path) -> None:
    manifest = {
        "format": _FORMAT,
        "config": config.fingerprint(),
        "weights_sha256": _weights_digest(weights),
    }
    path = out / MANIFEST_FILE
    if path.is_file():
        old = json.loads(path.read_text(encoding="utf-8"))
        if old != manifest:
            raise InputError(
                "out",
                f"{out} holds a mining run with other settings or weights ({path}); use a new "
                "folder",
            )
    else:
        out.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(manifest, indent=2), encoding="utf-8")


def mine(
    out: Path,
    weights: Path,
    config: MiningConfig = MiningConfig(),
    progress: Callable[[int, int], None] | None = None,
) -> MiningSummary:
    """Run (or resume) a mining run into ``out``; merge it into ``out/grasps.npz``.

    Raises:
        InputError: bad settings, missing weights, a folder holding another run.
    """
    from multiprocessing import get_context

    from app.bench.runner import write_scenes
    from app.bench.scenes import generate_scenes
    from app.sim.grasp_dataset import DatasetConfig, _chunk_path, load_dataset, merge_chunks
    from app.sim.grasp_trials import REASONS

    config.validate()
    out, weights = Path(out), Path(weights)
    if not weights.is_file():
        raise InputError("weights", f"no weights file at {weights}")
    t0 = time.perf_counter()
    _check_manifest(out, config, weights)
    scenes = generate_scenes(config.scenes, seed=config.seed)
    paths = write_scenes(scenes, out / "scenes")
    jobs = [
        (str(p), i, str(out), config)
        for i, p in enumerate(paths)
        if not _chunk_path(out, i).is_file()
    ]
    done = len(paths) - len(jobs)
    if progress is not None:
        progress(done, len(paths))
    if jobs:
        init = (str(weights), config.seed)
        if config.workers == 1:
            _init_worker(*init)
            results = map(_mine_job, jobs)
            for _ in results:
                done += 1
                if progress is not None:
                    progress(done, len(paths))
        else:
            ctx = get_context("spawn")
            with ctx.Pool(config.workers, initializer=_init_worker, initargs=init) as pool:
                for _ in pool.imap_unordered(_mine_job, jobs):
                    done += 1
                    if progress is not None:
                        progress(done, len(paths))
    path = merge_chunks(
        out, n_chunks=len(paths), config=DatasetConfig(heldout_objects=config.heldout_objects)
    )
    data = load_dataset(path)
    labels = data["label"]
    return MiningSummary(
        scenes=len(paths),
        skipped=len(paths) - len(data["view_object"]),
        trials=len(labels),
        successes=int(labels.sum()),
        reasons={r: int((data["reason"] == i).sum()) for i, r in enumerate(REASONS)},
        mean_predicted=float(data["p_grasp"].mean()) if len(labels) else 0.0,
        seconds=time.perf_counter() - t0,
        dataset=str(path),
    )
