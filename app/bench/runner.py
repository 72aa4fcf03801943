"""The benchmark: joint vs sequential vs sampling over simulated scenes.

For each scene and method (one *run*): render the scene's capture (:func:`app.sim.render.
render_scene`, seed = the benchmark seed), perceive it and build the planning scene (both through
:func:`app.pipeline.load_planning_inputs`, as ``pnp plan`` does), plan with
:class:`~app.planning.planner.JointPlanner` (the shipped grasp model), build the motion
(:func:`app.planning.motion.build_motion_or_next`: the plan's, or its next feasible
alternative's where it has none) and execute it in SAPIEN
(:func:`app.sim.executor.execute_motion`, objects at the capture's settled poses). Every run is
written as ``OUT/runs/<scene>__<method>__s<seed>.json`` (atomically) as soon as it ends, so an
interrupted benchmark resumes where it stopped: runs whose file exists are not run again.

A run whose plan is infeasible, whose motion cannot be built, or whose scene cannot be perceived
counts as a failure of both the grasp and the place.

Outputs in ``OUT``: ``scenes/*.yaml`` (generated scenes), ``runs/*.json``, ``summary.json``,
``results.md`` and the plots ``success_rates.png`` (paper Fig. 6), ``p_place.png`` (Fig. 7) and
``reliability.png`` (predicted F against executed grasp success). Every run has one failure kind
(:mod:`app.bench.failures`); the summary adds per method the failure counts, Wilson intervals of
the grasp and place rates, joint's paired sign test against each baseline, and the ROC-AUC and
calibration error of predicted F against the executed grasps (:mod:`app.bench.stats`).
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import statistics
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

from app.bench.failures import FAILURE_KINDS, release_failure, run_failure
from app.bench.stats import (
    CalibrationBin,
    PairedComparison,
    calibration_bins,
    expected_calibration_error,
    paired_comparison,
    roc_auc,
    wilson_interval,
)
from app.errors import CaptureError, InputError, PerceptionError, PnpError
from app.planning.motion import MotionConfig
from app.planning.planner import METHODS, NoFeasiblePlan, PlannerConfig
from app.scenes.spec import SceneSpec, load_scene
from app.sim.executor import ExecutorConfig

if TYPE_CHECKING:
    from app.distributed import RayConfig

__all__ = [
    "RUN_FORMAT",
    "BenchConfig",
    "BenchSummary",
    "GraspCalibration",
    "MethodSummary",
    "default_weights_path",
    "executed_hold",
    "grasp_calibration",
    "load_scene_dir",
    "run_benchmark",
    "run_one",
    "summarize",
    "write_scenes",
]

#: ``format`` field of a run file.
RUN_FORMAT = "pnp-bench-run/2"
RUNS_DIR = "runs"
SCENES_DIR = "scenes"


def default_weights_path() -> Path:
    """The shipped grasp model weights (:func:`app.pipeline.default_grasp_model_path`)."""
    from app.pipeline import default_grasp_model_path

    return default_grasp_model_path()


@dataclass(frozen=True)
class BenchConfig:
    """Settings of a benchmark.

    Attributes:
        methods: the planners compared (of :data:`app.planning.planner.METHODS`).
        seed: render seed of the captures, the planner's and the executor's seed.
        alpha: precision of the target likelihood ``H`` of every request.
        workers: worker processes (each with one torch thread); 1 runs in this process.
        ray: run the runs as Ray tasks instead (:func:`app.distributed.ray_map`; ``workers`` is
            the CPU count of a local start); None: the local pool.
        weights: grasp model weights (None: :func:`default_weights_path`).
        planner, motion, executor: the components' settings.
        progress: a tqdm progress bar on stderr.
    """

    methods: tuple[str, ...] = METHODS
    seed: int = 0
    alpha: float = 10.0
    workers: int = 2
    ray: RayConfig | None = None
    weights: Path | None = None
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)
    executor: ExecutorConfig = field(default_factory=ExecutorConfig)
    progress: bool = True

    def validate(self) -> None:
        if not self.methods:
            raise InputError("methods", f"give at least one method of {list(METHODS)}")
        for m in self.methods:
            if m not in METHODS:
                raise InputError("methods", f"unknown method {m!r}; one of {list(METHODS)}")
        if len(set(self.methods)) != len(self.methods):
            raise InputError("methods", f"each method at most once, got {list(self.methods)}")
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 1:
            raise InputError("workers", f"must be an integer >= 1, got {self.workers!r}")
        if not (math.isfinite(self.alpha) and self.alpha > 0):
            raise InputError("alpha", f"must be a finite number > 0, got {self.alpha}")


@dataclass(frozen=True)
class MethodSummary:
    """Per-method aggregate of a benchmark.

    Attributes:
        runs: runs of this method.
        n_feasible: runs whose plan was feasible; n_motion: whose motion was built;
            n_executed: that ran in simulation; n_errors: that failed with an error.
        grasp_success_rate, place_success_rate, success_rate: over all runs (a run that did not
            execute counts as a failure); ``success`` also needs no collision and undisturbed
            neighbours.
        mean_p_place: mean predicted placement probability ``H`` of the feasible plans (None
            without one).
        mean_p_place_success: mean over all runs of ``p_place`` for placed runs, 0 otherwise
            (the quantity of the paper's Fig. 7).
        median_plan_time_s: median planning time over the runs that planned (None without one).
        failures: runs per failure kind (:data:`app.bench.failures.FAILURE_KINDS`, every kind,
            zeros included; ``none`` counts the successes).
        grasp_success_ci95, place_success_ci95: Wilson 95 % intervals ``(lo, hi)`` of the rates.
        grasp_auc, grasp_ece: ROC-AUC and expected calibration error of the plan's predicted
            grasp probability ``p_grasp`` (F) against the executed grasp's success, over the
            executed runs (None when undefined); n_grasp_scored: those runs.
        hold_auc, hold_ece: the same against :func:`executed_hold` (held through the transfer
            within the trials' shift tolerance: the event F predicts); n_held: such runs.
        paired: for ``joint`` (when it ran), against each other method: place success on the
            same scenes (:class:`app.bench.stats.PairedComparison`); empty for the others.
        release_failures: the ``toppled`` runs that were upright and the ``placed_off_target``
            runs that were on target when the hand began to open
            (:func:`app.bench.failures.release_failure`).
        fingers_blocked: executed runs with a finger stopped while the hand opened at the
            placement; fingers_blocked_failed: of them, the runs that failed.
    """

    runs: int
    n_feasible: int
    n_motion: int
    n_executed: int
    n_errors: int
    grasp_success_rate: float
    place_success_rate: float
    success_rate: float
    mean_p_place: float | None
    mean_p_place_success: float
    median_plan_time_s: float | None
    failures: dict[str, int] = field(default_factory=dict)
    grasp_success_ci95: tuple[float, float] = (0.0, 1.0)
    place_success_ci95: tuple[float, float] = (0.0, 1.0)
    grasp_auc: float | None = None
    grasp_ece: float | None = None
    n_grasp_scored: int = 0
    hold_auc: float | None = None
    hold_ece: float | None = None
    n_held: int = 0
    paired: dict[str, PairedComparison] = field(default_factory=dict)
    release_failures: int = 0
    fingers_blocked: int = 0
    fingers_blocked_failed: int = 0


#: Below this ROC-AUC of predicted F against executed grasp success, the grasp trials must see
#: clutter (issue 10's domain check).
DOMAIN_AUC_MIN = 0.80


@dataclass(frozen=True)
class GraspCalibration:
    """Predicted F (the plan's ``p_grasp``) against executed grasp success, all methods' executed
    runs together.

    Attributes:
        n: executed runs with a prediction; n_success: of them, grasped.
        auc: ROC-AUC (None without both outcomes); ece: expected calibration error over
            ``bins`` (None without runs).
        bins: the reliability diagram's bins (10, equal width).
    """

    n: int
    n_success: int
    auc: float | None
    ece: float | None
    bins: list[CalibrationBin]

    @property
    def needs_clutter(self) -> bool | None:
        """The domain check: AUC below :data:`DOMAIN_AUC_MIN` (None when the AUC is unknown)."""
        return None if self.auc is None else self.auc < DOMAIN_AUC_MIN


#: The steps of a run's wall time (``timings`` of a run record) that :func:`run_time_summary`
#: reports; ``total`` is the whole run, from reading the scene file to the judged execution.
RUN_TIME_STEPS = ("render_perceive", "plan", "motion", "simulate", "total")


@dataclass(frozen=True)
class RunTimes:
    """Wall time of one step over the executed runs (seconds).

    Attributes:
        n: runs; median, p95 (nearest rank), max.
    """

    n: int
    median: float
    p95: float
    max: float


def run_time_summary(records: Sequence[dict[str, Any]]) -> dict[str, RunTimes]:
    """Per step of :data:`RUN_TIME_STEPS`, the wall time over the executed runs among
    ``records`` (the runs that went through every step; a run stopped early would shorten the
    distribution). Steps no executed run timed are left out."""
    rs = [r for r in records if r.get("status") == "executed"]
    out: dict[str, RunTimes] = {}
    for step in RUN_TIME_STEPS:
        values = sorted(float(r["timings"][step]) for r in rs if step in r.get("timings", {}))
        if not values:
            continue
        rank = max(1, math.ceil(0.95 * len(values)))  # nearest-rank 95th percentile
        out[step] = RunTimes(
            n=len(values),
            median=statistics.median(values),
            p95=values[rank - 1],
            max=values[-1],
        )
    return out


@dataclass(frozen=True)
class ConfidenceSplit:
    """Place success of the executed runs on either side of the planner's caution level
    (:attr:`app.planning.planner.PlannerConfig.caution_p_grasp`): the evidence behind the
    ``low_grasp_confidence`` caution an operator sees.

    Attributes:
        threshold: the caution level of F.
        below, above: executed runs with F below / at or above it; ``*_placed``: of them
            placed; ``*_ci95``: Wilson 95 % interval of the place rate.
    """

    threshold: float
    below: int
    below_placed: int
    below_ci95: tuple[float, float]
    above: int
    above_placed: int
    above_ci95: tuple[float, float]


def confidence_split(
    records: Sequence[dict[str, Any]], threshold: float | None = None
) -> ConfidenceSplit:
    """:class:`ConfidenceSplit` of the executed runs among ``records`` at ``threshold``
    (default: the planner's caution level)."""
    t = PlannerConfig().caution_p_grasp if threshold is None else float(threshold)
    rs = [r for r in records if r.get("status") == "executed" and r.get("p_grasp") is not None]
    low = [bool(r["place_success"]) for r in rs if r["p_grasp"] < t]
    high = [bool(r["place_success"]) for r in rs if r["p_grasp"] >= t]
    return ConfidenceSplit(
        threshold=t,
        below=len(low),
        below_placed=sum(low),
        below_ci95=wilson_interval(sum(low), len(low)),
        above=len(high),
        above_placed=sum(high),
        above_ci95=wilson_interval(sum(high), len(high)),
    )


def executed_hold(record: dict[str, Any]) -> bool:
    """The executed counterpart of the grasp trials' label, the event F predicts: lifted, held
    through the transfer, and moved in the hand from the grasp by at most the trials' shift
    tolerance (:class:`app.sim.grasp_trials.TrialConfig`). A record without the measured shift
    (not held through the transfer) is not a hold."""
    from app.sim.grasp_trials import TrialConfig

    o = record.get("outcome") or {}
    if not record["grasp_success"] or o.get("dropped_phase") == "transfer":
        return False
    shift_m, shift_deg = o.get("grasp_shift_m"), o.get("grasp_shift_deg")
    if shift_m is None or shift_deg is None:
        return False
    tc = TrialConfig()
    return shift_m <= tc.grasp_shift_tol_m and shift_deg <= tc.grasp_shift_tol_deg


def grasp_calibration(
    records: Sequence[dict[str, Any]], label: Callable[[dict[str, Any]], bool] | None = None
) -> GraspCalibration:
    """:class:`GraspCalibration` of the executed runs among ``records``, against
    ``label(record)`` (default: the executed grasp's success; :func:`executed_hold` for the
    trials' event)."""
    rs = [r for r in records if r["status"] == "executed" and r["p_grasp"] is not None]
    scores = [float(r["p_grasp"]) for r in rs]
    labels = [bool(r["grasp_success"]) if label is None else bool(label(r)) for r in rs]
    bins = calibration_bins(scores, labels)
    return GraspCalibration(
        n=len(rs),
        n_success=sum(labels),
        auc=roc_auc(scores, labels),
        ece=expected_calibration_error(bins),
        bins=bins,
    )


@dataclass
class BenchSummary:
    """The benchmark's result (``summary.json``); ``grasp_calibration`` pools every method's
    executed runs (with ``needs_clutter``, the domain check), ``hold_calibration`` the same
    against :func:`executed_hold`."""

    methods: dict[str, MethodSummary]
    n_scenes: int
    seed: int
    alpha: float
    out: Path
    runs_total: int
    runs_run: int
    runs_resumed: int
    wall_s: float
    mean_run_wall_s: float | None
    files: dict[str, str]
    grasp_calibration: GraspCalibration | None = None
    hold_calibration: GraspCalibration | None = None
    run_times: dict[str, RunTimes] = field(default_factory=dict)
    confidence: dict[str, ConfidenceSplit] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        cal = self.grasp_calibration
        hold = self.hold_calibration
        return {
            "methods": {m: asdict(s) for m, s in self.methods.items()},
            "grasp_calibration": None
            if cal is None
            else {**asdict(cal), "needs_clutter": cal.needs_clutter},
            "hold_calibration": None if hold is None else asdict(hold),
            "n_scenes": self.n_scenes,
            "seed": self.seed,
            "alpha": self.alpha,
            "out": str(self.out),
            "runs_total": self.runs_total,
            "runs_run": self.runs_run,
            "runs_resumed": self.runs_resumed,
            "wall_s": self.wall_s,
            "mean_run_wall_s": self.mean_run_wall_s,
            "run_times": {k: asdict(v) for k, v in self.run_times.items()},
            "confidence": {k: asdict(v) for k, v in self.confidence.items()},
            "files": self.files,
        }


# --------------------------------------------------------------------------------------------
# Scenes
# --------------------------------------------------------------------------------------------


def write_scenes(scenes: Sequence[SceneSpec], folder: Path) -> list[Path]:
    """Write ``scenes`` as scene files ``folder/<name>.yaml`` (loadable with ``load_scene``)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for s in scenes:
        p = folder / f"{s.name}.yaml"
        text = yaml.safe_dump(s.to_dict(), sort_keys=False, default_flow_style=None, width=100)
        p.write_text(text, encoding="utf-8")
        paths.append(p)
    return paths


def load_scene_dir(folder: Path) -> list[tuple[SceneSpec, Path]]:
    """The scene files ``folder/*.yaml`` (sorted by file name), validated.

    Raises:
        InputError: field ``scenes``: no such folder, no scene file in it, or two files with
            the same scene name; a scene file's own errors name the file.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError("scenes", f"{str(folder)!r} is not a folder")
    paths = sorted([*folder.glob("*.yaml"), *folder.glob("*.yml")])
    if not paths:
        raise InputError("scenes", f"no scene files (*.yaml) in {str(folder)!r}")
    out: list[tuple[SceneSpec, Path]] = []
    seen: dict[str, Path] = {}
    for p in paths:
        try:
            spec = load_scene(p)
        except InputError as e:
            raise InputError(f"scenes/{p.name}:{e.field}", e.message) from None
        if spec.name in seen:
            raise InputError(
                "scenes", f"{p.name} and {seen[spec.name].name} both name scene {spec.name!r}"
            )
        seen[spec.name] = p
        out.append((spec, p))
    return out


# --------------------------------------------------------------------------------------------
# One run
# --------------------------------------------------------------------------------------------

_WORKER: dict[str, Any] = {}


def _load_model(weights: Path | None):
    from app.pipeline import load_grasp_model

    return load_grasp_model(weights)


def _planner(config: BenchConfig):
    """This process's planner (the grasp model loaded once per process)."""
    from app.planning.planner import JointPlanner

    planner_config = replace(config.planner, seed=int(config.seed))
    key = (str(config.weights), planner_config)
    if _WORKER.get("key") != key:
        _WORKER["planner"] = JointPlanner(_load_model(config.weights), planner_config)
        _WORKER["key"] = key
    return _WORKER["planner"]


def run_file(out: Path, scene: str, method: str, seed: int) -> Path:
    """Where the run of ``method`` on ``scene`` with ``seed`` is stored."""
    return Path(out) / RUNS_DIR / f"{scene}__{method}__s{seed}.json"


def run_one(scene_path: Path, method: str, config: BenchConfig) -> dict[str, Any]:
    """Render, perceive, plan, build the motion and simulate one run; the run record.

    The record (``RUN_FORMAT``): scene, scene_file, method, seed, status (``executed``,
    ``infeasible``, ``no_motion``, ``perception_failed``, ``error``), grasp_success,
    place_success, success, p_place, p_grasp, plan_time_s, plan (the plan's summary, or None when
    no start could be made), reason (why it failed, or the executor's verdict),
    motion ({ok, reason, failed_phase, duration_s, timings, time_s, methods} or None: ``time_s``
    the seconds to build it, ``timings`` its steps, which add up to it), outcome (the execution's
    summary, :func:`app.bench.records.outcome_summary`, or None), failure (one of
    :data:`app.bench.failures.FAILURE_KINDS`, :func:`app.bench.failures.run_failure`), error,
    timings (render_perceive, perceive, plan, motion, simulate, total: seconds).
    """
    import torch

    from app.bench.records import outcome_summary
    from app.pipeline import load_planning_inputs
    from app.planning.motion import build_motion_or_next
    from app.planning.planner import PlanRequest
    from app.sim.executor import execute_motion

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    spec = load_scene(scene_path)
    planner = _planner(config)  # missing weights: PnpError, before anything is recorded
    rec: dict[str, Any] = {
        "format": RUN_FORMAT,
        "scene": spec.name,
        "scene_file": str(scene_path),
        "method": method,
        "seed": int(config.seed),
        "alpha": float(config.alpha),
        "target": [spec.target.x, spec.target.y, spec.target.yaw],
        "pick": spec.pick,
        "status": "error",
        "grasp_success": False,
        "place_success": False,
        "success": False,
        "p_place": None,
        "p_grasp": None,
        "plan_time_s": None,
        "plan": None,
        "motion": None,
        "outcome": None,
        "reason": "",
        "error": None,
        "timings": timings,
    }
    stage = "perceive"
    outcome = None
    try:
        t = time.perf_counter()
        try:
            inputs = load_planning_inputs(str(scene_path), seed=config.seed)
        except (CaptureError, PerceptionError, InputError) as e:
            rec["status"] = "perception_failed"
            rec["error"] = str(e)
            rec["reason"] = f"perception: {e}"
            return rec
        finally:
            timings["render_perceive"] = time.perf_counter() - t
        capture, planning_scene = inputs.capture, inputs.planning_scene
        timings["perceive"] = float(inputs.perception.timings.get("total", 0.0))
        stage = "plan"
        t = time.perf_counter()
        request = PlanRequest(target=spec.target, alpha=float(config.alpha), method=method)
        request.validate(spec.place_region)
        try:
            result = planner.plan(planning_scene, request)
        except NoFeasiblePlan as e:  # no start at all: an infeasible plan
            timings["plan"] = time.perf_counter() - t
            rec["status"] = "infeasible"
            rec["plan_time_s"] = timings["plan"]
            rec["reason"] = f"plan: {e}"
            return rec
        timings["plan"] = time.perf_counter() - t
        rec["plan"] = result.summary()
        rec["p_place"] = float(result.p_place)
        rec["p_grasp"] = float(result.p_grasp)
        rec["plan_time_s"] = float(result.timings.get("total", timings["plan"]))
        if not result.feasible:
            rec["status"] = "infeasible"
            rec["reason"] = f"plan: {result.reason}"
            return rec
        stage = "motion"
        t = time.perf_counter()
        choice = build_motion_or_next(result, planning_scene, config.motion)
        timings["motion"] = time.perf_counter() - t
        motion = choice.motion
        if choice.alternative:  # the plan had no motion, an alternative of it has
            result = choice.plan
            rec["plan"] = result.summary()
            rec["p_place"] = float(result.p_place)
            rec["p_grasp"] = float(result.p_grasp)
        rec["motion"] = {
            "ok": bool(motion.success),
            "reason": motion.reason,
            "failed_phase": motion.failed_phase,
            "duration_s": float(motion.motion.duration) if motion.motion is not None else None,
            "timings": {k: float(v) for k, v in motion.timings.items()},
            "time_s": float(motion.timings.get("total", timings["motion"])),
            "methods": dict(motion.path_methods),
            "careful": bool(motion.careful),
            "alternative": choice.alternative,
            "tried": list(choice.tried),
        }
        if not choice.success or motion.motion is None:
            rec["status"] = "no_motion"
            rec["reason"] = f"motion: {choice.reason}"
            return rec
        stage = "simulate"
        t = time.perf_counter()
        outcome = execute_motion(
            spec,
            motion.motion,
            spec.pick,
            result.T_move,
            truth=capture.truth,
            config=config.executor,
            seed=config.seed,
        )
        timings["simulate"] = time.perf_counter() - t
        rec["outcome"] = outcome_summary(outcome)
        rec["status"] = "executed"
        rec["grasp_success"] = bool(outcome.grasp_success)
        rec["place_success"] = bool(outcome.grasp_success and outcome.place_success)
        rec["success"] = bool(outcome.success)
        rec["reason"] = outcome.reason
        return rec
    except PnpError as e:
        rec["status"] = "error"
        rec["error"] = rec["reason"] = f"{stage}: {e}"
        return rec
    except Exception as e:
        rec["status"] = "error"
        rec["error"] = rec["reason"] = f"{stage}: {type(e).__name__}: {e}"
        rec["traceback"] = traceback.format_exc(limit=8)
        return rec
    finally:
        timings["total"] = time.perf_counter() - t0
        executed = outcome if rec["status"] == "executed" else None
        rec["failure"] = run_failure(rec["status"], executed, stage)


def _run_and_store(job: tuple[str, str, str, BenchConfig]) -> dict[str, Any]:
    from app.bench.records import write_json_atomic

    scene_path, method, out, config = job
    rec = run_one(Path(scene_path), method, config)
    write_json_atomic(run_file(Path(out), rec["scene"], method, config.seed), rec)
    return rec


def run_shipped(scene_file: str, scene_text: str, method: str, config: BenchConfig) -> dict:
    """:func:`run_one` on a node that may not see the driver's files (a Ray task): the scene
    file's text travels with the task; where ``scene_file`` is missing or differs on this node,
    the text is run from a copy in a temporary folder, removed after the run. The record names
    ``scene_file``."""
    import tempfile

    path = Path(scene_file)
    try:
        same = path.read_text(encoding="utf-8") == scene_text
    except OSError:
        same = False
    if same:
        return run_one(path, method, config)
    with tempfile.TemporaryDirectory(prefix="pnp-scene-") as folder:
        copy = Path(folder) / path.name
        copy.write_text(scene_text, encoding="utf-8")
        rec = run_one(copy, method, config)
    rec["scene_file"] = scene_file
    return rec


def _init_worker() -> None:
    import torch

    torch.set_num_threads(1)


# --------------------------------------------------------------------------------------------
# Aggregation and report
# --------------------------------------------------------------------------------------------


def summarize(
    records: Sequence[dict[str, Any]], methods: Sequence[str]
) -> dict[str, MethodSummary]:
    """Per-method aggregates of run records (see :class:`MethodSummary`)."""
    out: dict[str, MethodSummary] = {}
    placed = {
        m: {r["scene"]: bool(r["place_success"]) for r in records if r["method"] == m}
        for m in methods
    }
    for m in methods:
        rs = [r for r in records if r["method"] == m]
        n = len(rs)
        feasible = [r for r in rs if r["plan"] is not None and r["plan"]["feasible"]]
        times = [r["plan_time_s"] for r in rs if r["plan_time_s"] is not None]
        placed_p = [
            (r["p_place"] or 0.0) if r["place_success"] else 0.0 for r in rs
        ]  # Fig. 7: failures at 0
        failures = dict.fromkeys(FAILURE_KINDS, 0)
        for r in rs:
            failures[r["failure"]] += 1
        n_grasped = sum(bool(r["grasp_success"]) for r in rs)
        n_placed = sum(bool(r["place_success"]) for r in rs)
        outs = [(r, r.get("outcome") or {}) for r in rs]
        blocked = [r for r, o in outs if o.get("fingers_blocked")]
        cal = grasp_calibration(rs)
        hold = grasp_calibration(rs, executed_hold)
        paired = (
            {b: paired_comparison(placed[m], placed[b]) for b in methods if b != m}
            if m == "joint"
            else {}
        )
        out[m] = MethodSummary(
            runs=n,
            n_feasible=len(feasible),
            n_motion=sum(1 for r in rs if r["motion"] is not None and r["motion"]["ok"]),
            n_executed=sum(1 for r in rs if r["status"] == "executed"),
            n_errors=sum(1 for r in rs if r["status"] == "error"),
            grasp_success_rate=n_grasped / n if n else 0.0,
            place_success_rate=n_placed / n if n else 0.0,
            success_rate=sum(r["success"] for r in rs) / n if n else 0.0,
            mean_p_place=(statistics.fmean(r["p_place"] for r in feasible) if feasible else None),
            mean_p_place_success=statistics.fmean(placed_p) if placed_p else 0.0,
            median_plan_time_s=statistics.median(times) if times else None,
            failures=failures,
            grasp_success_ci95=wilson_interval(n_grasped, n),
            place_success_ci95=wilson_interval(n_placed, n),
            grasp_auc=cal.auc,
            grasp_ece=cal.ece,
            n_grasp_scored=cal.n,
            hold_auc=hold.auc,
            hold_ece=hold.ece,
            n_held=hold.n_success,
            paired=paired,
            release_failures=sum(
                release_failure(r["failure"], o.get("on_target_at_open"), o.get("upright_at_open"))
                for r, o in outs
            ),
            fingers_blocked=len(blocked),
            fingers_blocked_failed=sum(not r["success"] for r in blocked),
        )
    return out


def _fmt(v: float | None, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def _pct_ci(rate: float, ci: Sequence[float]) -> str:
    return f"{100 * rate:.0f} % [{100 * ci[0]:.0f}, {100 * ci[1]:.0f}]"


def results_markdown(summary: BenchSummary, records: Sequence[dict[str, Any]]) -> str:
    """The ``results.md`` text: the per-method table with Wilson intervals, the failure counts,
    joint's paired comparison with each baseline, the calibration of predicted F, how to read
    them."""
    lines = [
        "# Benchmark: joint vs sequential vs sampling",
        "",
        f"{summary.n_scenes} scenes, seed {summary.seed}, alpha {summary.alpha:g}, "
        f"{summary.runs_total} runs.",
        "",
        "| method | runs | grasp success [95 % CI] | place success [95 % CI] | full success "
        "| feasible plans | mean predicted p_place | median plan time (s) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for m, s in summary.methods.items():
        lines.append(
            f"| {m} | {s.runs} | {_pct_ci(s.grasp_success_rate, s.grasp_success_ci95)} | "
            f"{_pct_ci(s.place_success_rate, s.place_success_ci95)} | "
            f"{100 * s.success_rate:.0f} % | "
            f"{s.n_feasible} | {_fmt(s.mean_p_place, '.3f')} | "
            f"{_fmt(s.median_plan_time_s, '.2f')} |"
        )
    statuses: dict[str, dict[str, int]] = {}
    for r in records:
        statuses.setdefault(r["method"], {}).setdefault(r["status"], 0)
        statuses[r["method"]][r["status"]] += 1
    lines += [
        "",
        "Rates are over all runs; the brackets are Wilson 95 % score intervals. A run whose plan "
        "is infeasible, whose motion could not be built, or whose scene could not be perceived "
        "counts as a failure of both the grasp and the place. Place success needs the grasp and "
        "the final pose within the executor's tolerances (position, yaw, tilt); full success also "
        "needs no collision and no other object moved. Mean predicted p_place is over the "
        "feasible plans; the plot `p_place.png` shows it per run for placed runs, with failures "
        "at 0 (paper Fig. 7); `success_rates.png` is the paper's Fig. 6.",
        "",
        "Run outcomes per method: "
        + "; ".join(
            f"{m}: " + ", ".join(f"{k} {v}" for k, v in sorted(st.items()))
            for m, st in statuses.items()
        ),
        "",
        "## Failures",
        "",
        "| method | " + " | ".join(FAILURE_KINDS) + " |",
        "|---|" + "---:|" * len(FAILURE_KINDS),
    ]
    for m, s in summary.methods.items():
        lines.append(
            f"| {m} | " + " | ".join(str(s.failures.get(k, 0)) for k in FAILURE_KINDS) + " |"
        )
    lines += [
        "",
        "One kind per run (`app/bench/failures.py`): `none` is a full success; `infeasible` "
        "and `no_motion` did not execute; an executed failure is the first thing that went "
        "wrong in time: the first collision (`arm_collision`: an arm or hand link; "
        "`held_object_collision`: the carried object) at the time it was seen; `not_lifted` "
        "(rose less than the lift threshold) or `dropped_in_lift` (rose, not held) at the end "
        "of the lift; `dropped_in_transfer` (out of the hand) at the end of the transfer or the "
        "descent; then, judged at the end, `toppled`, `placed_off_target`, `other_object_moved`.",
        "",
        "The release: "
        + "; ".join(
            f"{m}: {s.release_failures} of its "
            f"{s.failures.get('toppled', 0) + s.failures.get('placed_off_target', 0)} runs "
            f"toppled or placed off target were upright / on target when the hand began to "
            f"open; a finger stopped while opening in {s.fingers_blocked} runs "
            f"({s.fingers_blocked_failed} failed)"
            for m, s in summary.methods.items()
        )
        + ". Upright / on target at the opening means the carry put the object where planned and "
        "the opening fingers or the retreat toppled or moved it. A run with a stopped finger "
        "backs the palm off with the fingers held and opens the hand again "
        "(`HandDrives.release_backoff_m`); those that still fail were dragged off or lifted.",
        "",
    ]
    paired = {m: s.paired for m, s in summary.methods.items() if s.paired}
    if paired:
        lines += [
            "## Paired comparison (place success, same scenes)",
            "",
            "| | wins | losses | ties | sign test p |",
            "|---|---:|---:|---:|---:|",
        ]
        for m, comps in paired.items():
            for b, c in comps.items():
                lines.append(f"| {m} vs {b} | {c.wins} | {c.losses} | {c.ties} | {c.p_value:.3g} |")
        lines += [
            "",
            "A win is a scene the first method placed and the other did not. p is the exact "
            "two-sided sign test on the untied scenes (ties left out).",
            "",
        ]
    cal = summary.grasp_calibration
    if cal is not None:
        hold = summary.hold_calibration
        lines += [
            "## Predicted F against executed grasps",
            "",
            "| method | executed runs | grasped | ROC-AUC | ECE | held within tolerance | "
            "ROC-AUC | ECE |",
            "|---|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for m, s in summary.methods.items():
            grasped = round(s.grasp_success_rate * s.runs)
            lines.append(
                f"| {m} | {s.n_grasp_scored} | {grasped} | {_fmt(s.grasp_auc, '.3f')} | "
                f"{_fmt(s.grasp_ece, '.3f')} | {s.n_held} | {_fmt(s.hold_auc, '.3f')} | "
                f"{_fmt(s.hold_ece, '.3f')} |"
            )
        h = hold or grasp_calibration([])
        lines.append(
            f"| all | {cal.n} | {cal.n_success} | {_fmt(cal.auc, '.3f')} | "
            f"{_fmt(cal.ece, '.3f')} | {h.n_success} | {_fmt(h.auc, '.3f')} | "
            f"{_fmt(h.ece, '.3f')} |"
        )
        if cal.needs_clutter is None:
            check = "undefined (the executed grasps need both successes and failures)"
        elif cal.needs_clutter:
            check = (
                f"AUC {cal.auc:.3f} < {DOMAIN_AUC_MIN:.2f}: failed, F does not rank the executed "
                "grasps well enough"
            )
        else:
            check = f"AUC {cal.auc:.3f} >= {DOMAIN_AUC_MIN:.2f}: passed"
        lines += [
            "",
            "F is the plan's predicted grasp probability `p_grasp`; *grasped*: the executed "
            "grasp's success (lifted and held at the end of the lift); *held within "
            "tolerance*: also held through the transfer and moved in the hand from the grasp "
            "by at most the grasp trials' shift tolerance, the event F is trained to predict "
            "(`executed_hold`). ECE over 10 equal-width bins; `reliability.png` is the "
            "reliability diagram of both (counts per bin, grasped). "
            f"Domain check: {check}.",
            "",
        ]
    if summary.confidence:
        t = next(iter(summary.confidence.values())).threshold
        lines += [
            "## Place success by predicted F",
            "",
            f"| method | executed, F < {t:g} | placed [95 % CI] | executed, F >= {t:g} | "
            "placed [95 % CI] |",
            "|---|---:|---:|---:|---:|",
        ]
        for m, cs in summary.confidence.items():
            lo = cs.below_placed / cs.below if cs.below else 0.0
            hi = cs.above_placed / cs.above if cs.above else 0.0
            lines.append(
                f"| {m} | {cs.below} | {cs.below_placed} ({_pct_ci(lo, cs.below_ci95)}) | "
                f"{cs.above} | {cs.above_placed} ({_pct_ci(hi, cs.above_ci95)}) |"
            )
        lines += [
            "",
            f"F < {t:g} is the planner's caution level (`PlannerConfig.caution_p_grasp`): such a "
            "plan carries a `low_grasp_confidence` caution in `pnp plan`, the API and the page.",
            "",
        ]
    if summary.run_times:
        lines += [
            "## Time per run",
            "",
            "| step | runs | median (s) | p95 (s) | max (s) |",
            "|---|---:|---:|---:|---:|",
        ]
        for step, t in summary.run_times.items():
            lines.append(f"| {step} | {t.n} | {t.median:.2f} | {t.p95:.2f} | {t.max:.2f} |")
        lines += [
            "",
            "Wall time of the executed runs (all methods), each run in one process on one torch "
            "thread: `render_perceive` the simulated capture and its perception, `plan` the "
            "planner, `motion` the whole motion, `simulate` the SAPIEN execution and its "
            "judgement, `total` the run from reading its scene file. They depend on the "
            "machine and on what else runs on it.",
            "",
        ]
    return "\n".join(lines)


def write_plots(
    summary: BenchSummary, records: Sequence[dict[str, Any]], out: Path
) -> dict[str, str]:
    """``success_rates.png`` (Fig. 6), ``p_place.png`` (Fig. 7) and ``reliability.png``
    (predicted F against executed grasp success, binned, with counts) in ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    methods = list(summary.methods)
    files: dict[str, str] = {}

    fig, ax = plt.subplots(figsize=(6, 4))
    x = np.arange(len(methods))
    g = [summary.methods[m].grasp_success_rate for m in methods]
    p = [summary.methods[m].place_success_rate for m in methods]
    ax.bar(x - 0.18, g, 0.36, label="grasp success")
    ax.bar(x + 0.18, p, 0.36, label="place success")
    ax.set_xticks(x, methods)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate")
    ax.set_title(f"Grasp and place success ({summary.methods[methods[0]].runs} runs per method)")
    ax.legend(loc="upper right")
    fig.tight_layout()
    path = out / "success_rates.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    files["success_rates_png"] = str(path)

    scenes = sorted({r["scene"] for r in records})
    fig, ax = plt.subplots(figsize=(max(6, 0.25 * len(scenes) + 2), 4))
    for k, m in enumerate(methods):
        by_scene = {r["scene"]: r for r in records if r["method"] == m}
        ys = [
            (by_scene[s]["p_place"] or 0.0)
            if s in by_scene and by_scene[s]["place_success"]
            else 0.0
            for s in scenes
        ]
        ax.plot(np.arange(len(scenes)) + 1, ys, marker="os^"[k % 3], linestyle="-", label=m)
    ax.set_xlabel("execution (scene)")
    ax.set_ylabel("predicted placement probability")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title("Predicted p_place of successful placements (failures at 0)")
    ax.legend(loc="upper right")
    fig.tight_layout()
    path = out / "p_place.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    files["p_place_png"] = str(path)

    cal = summary.grasp_calibration or grasp_calibration(records)
    fig, (ax, axn) = plt.subplots(
        2, 1, figsize=(6, 6), sharex=True, gridspec_kw={"height_ratios": [3, 1]}
    )
    ax.plot([0, 1], [0, 1], color="0.6", linestyle="--", label="perfect calibration")
    for k, m in enumerate(methods):
        bins = calibration_bins(
            [float(r["p_grasp"]) for r in records if _scored(r, m)],
            [bool(r["grasp_success"]) for r in records if _scored(r, m)],
        )
        xs = [b.mean_predicted for b in bins if b.n]
        ys = [b.observed_rate for b in bins if b.n]
        ax.plot(xs, ys, marker="os^"[k % 3], linestyle=":", alpha=0.6, label=m)
    hold = summary.hold_calibration or grasp_calibration(records, executed_hold)
    for c, name, marker, color in (
        (cal, "all", "D", "k"),
        (hold, "all, held within tolerance", "v", "tab:red"),
    ):
        shown = [b for b in c.bins if b.n]
        ax.plot(
            [b.mean_predicted for b in shown],
            [b.observed_rate for b in shown],
            marker=marker,
            color=color,
            label=f"{name} (AUC {_fmt(c.auc, '.2f')}, ECE {_fmt(c.ece, '.2f')})",
        )
    full = [b for b in cal.bins if b.n]
    for b in full:
        ax.annotate(
            str(b.n),
            (b.mean_predicted, b.observed_rate),
            textcoords="offset points",
            xytext=(4, 4),
            fontsize=8,
        )
    ax.set_xlim(0, 1.04)
    ax.set_ylim(-0.02, 1.08)
    ax.set_ylabel("executed grasp success rate")
    ax.set_title(f"Predicted F vs executed grasp success ({cal.n} executed runs)")
    ax.legend(loc="upper left", fontsize=8)
    axn.bar(
        [0.5 * (b.lo + b.hi) for b in cal.bins],
        [b.n for b in cal.bins],
        width=0.9 / len(cal.bins),
        color="0.5",
    )
    axn.set_xlabel("predicted grasp probability F (p_grasp of the plan)")
    axn.set_ylabel("runs")
    fig.tight_layout()
    path = out / "reliability.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    files["reliability_png"] = str(path)
    return files


def _scored(r: dict[str, Any], method: str) -> bool:
    return r["method"] == method and r["status"] == "executed" and r["p_grasp"] is not None


# --------------------------------------------------------------------------------------------
# The benchmark
# --------------------------------------------------------------------------------------------


def _read_record(path: Path) -> dict[str, Any] | None:
    try:
        rec = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(rec, dict) or rec.get("format") != RUN_FORMAT:
        return None
    return rec


def run_benchmark(
    scene_paths: Sequence[Path],
    out: Path,
    config: BenchConfig | None = None,
    on_run: Callable[[dict[str, Any]], None] | None = None,
) -> BenchSummary:
    """Run every method on every scene file, resuming from the run files already in ``out``.

    Args:
        scene_paths: scene files (``.yaml``).
        out: the output folder (``runs/``, ``summary.json``, ``results.md``, plots).
        config: the benchmark's settings.
        on_run: called with each new run record as it finishes.

    Raises:
        InputError: bad settings, no scenes, duplicate scene names.
        PnpError: the grasp model weights are missing (the message says how to make them).
    """
    from app.bench.records import write_json_atomic

    c = config or BenchConfig()
    c.validate()
    if not scene_paths:
        raise InputError("scenes", "no scenes to run")
    if c.ray is not None:
        c.ray.check()  # a wrong --ray address fails before the output folder is touched
    t_start = time.perf_counter()
    out = Path(out)
    (out / RUNS_DIR).mkdir(parents=True, exist_ok=True)
    specs = [(load_scene(p), Path(p)) for p in scene_paths]
    names = [s.name for s, _ in specs]
    if len(set(names)) != len(names):
        raise InputError("scenes", "two scene files have the same scene name")
    _load_model(c.weights)  # fail early, before any worker starts, when the weights are missing

    records: dict[tuple[str, str], dict[str, Any]] = {}
    jobs: list[tuple[str, str, str, BenchConfig]] = []
    for spec, path in specs:
        for m in c.methods:
            rec = _read_record(run_file(out, spec.name, m, c.seed))
            if rec is not None:
                records[(spec.name, m)] = rec
            else:
                jobs.append((str(path), m, str(out), c))
    resumed = len(records)

    from tqdm import tqdm

    bar = tqdm(
        total=len(jobs),
        desc="bench",
        unit="run",
        file=sys.stderr,
        disable=not c.progress,
        dynamic_ncols=True,
    )
    run_walls: list[float] = []

    def done(rec: dict[str, Any]) -> None:
        records[(rec["scene"], rec["method"])] = rec
        run_walls.append(float(rec["timings"].get("total", 0.0)))
        bar.set_postfix_str(f"{rec['scene']} {rec['method']}: {rec['status']}")
        bar.update(1)
        if on_run is not None:
            on_run(rec)

    try:
        if c.ray is not None:
            from contextlib import closing

            from app.distributed import ray_map

            ray = c.ray
            if ray.address is None and ray.num_cpus is None:
                ray = replace(ray, num_cpus=c.workers)
            # the task returns the record; this process writes it as the task finishes
            texts = {str(p): Path(p).read_text(encoding="utf-8") for _, p in specs}
            tasks = [(p, texts[p], m, cfg) for p, m, _, cfg in jobs]
            with closing(ray_map(run_shipped, tasks, ray)) as results:
                for _, rec in results:
                    write_json_atomic(run_file(out, rec["scene"], rec["method"], c.seed), rec)
                    done(rec)
        elif c.workers == 1 or len(jobs) <= 1:
            for job in jobs:
                done(_run_and_store(job))
        else:
            ctx = mp.get_context("spawn")
            with ctx.Pool(min(c.workers, len(jobs)), initializer=_init_worker) as pool:
                for rec in pool.imap_unordered(_run_and_store, jobs):
                    done(rec)
    finally:
        bar.close()

    ordered = [records[(n, m)] for n in names for m in c.methods if (n, m) in records]
    level = c.planner.caution_p_grasp  # the caution (and careful carry) level of these runs
    summary = BenchSummary(
        methods=summarize(ordered, c.methods),
        n_scenes=len(names),
        seed=c.seed,
        alpha=c.alpha,
        out=out,
        runs_total=len(ordered),
        runs_run=len(jobs),
        runs_resumed=resumed,
        wall_s=time.perf_counter() - t_start,
        mean_run_wall_s=statistics.fmean(run_walls) if run_walls else None,
        files={},
        grasp_calibration=grasp_calibration(ordered),
        hold_calibration=grasp_calibration(ordered, executed_hold),
        run_times=run_time_summary(ordered),
        confidence={
            **{
                m: confidence_split([r for r in ordered if r["method"] == m], level)
                for m in c.methods
            },
            "all": confidence_split(ordered, level),
        },
    )
    files = write_plots(summary, ordered, out)
    md = out / "results.md"
    md.write_text(results_markdown(summary, ordered), encoding="utf-8")
    files["results_md"] = str(md)
    files["summary_json"] = str(out / "summary.json")
    files["runs"] = str(out / RUNS_DIR)
    summary.files = files
    write_json_atomic(out / "summary.json", summary.to_dict())
    return summary
