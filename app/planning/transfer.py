"""Free-space joint paths (paper Eq. 4g): cheap paths first, OMPL RRTConnect when they fail.

This is the only module of the project that imports OMPL. OMPL objects live inside functions only
(module-level ones make nanobind report leaks at exit), and OMPL's console log is silenced.

* :func:`plan_joint_path`: a path from ``q_start`` to ``q_goal`` in the joint box, checked by a
  caller-supplied *batched* validity function ``check (N, n) -> (N,) bool`` (one call checks every
  interpolated state of a motion). In order, the first that is valid:

  1. ``direct``: the straight joint-space segment;
  2. ``via``: the caller's via paths (start -> via waypoints -> goal, e.g. over the table at a
     safe height), all candidates checked together, the first valid one in the caller's order;
  3. ``rrtconnect``: OMPL RRTConnect, whose motion validator checks all the interpolated states of
     an edge together (``check_resolution`` apart), then a batched greedy shortcut (from each
     waypoint, the farthest later waypoint it reaches directly, every candidate together).

  Every check of motions is coarse to fine: every ``coarse``-th state of every candidate in one
  call, then the remaining states of the first candidates that passed (one call each), so a
  blocked motion usually costs one small call. The returned path is re-checked densely
  (``recheck_resolution`` rad apart, max-norm), independent of how it was found; the direct and
  via candidates are checked at that resolution in the first place.
* :func:`time_parameterize`: a piecewise-linear joint path is densified and time-parameterised
  with TOPP-RA within the velocity and acceleration limits, sampled at ``dt``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from app.types import JointTrajectory

__all__ = [
    "JointPathResult",
    "PathMethod",
    "TransferConfig",
    "densify",
    "plan_joint_path",
    "time_parameterize",
]

#: How a joint path was found: the straight segment, a via path, or OMPL RRTConnect.
PathMethod = Literal["direct", "via", "rrtconnect"]

#: ``check (N, n) -> (N,) bool``: True where a configuration is valid (limits, collisions).
BatchCheck = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class TransferConfig:
    """Settings of the joint-path planner.

    Attributes:
        planning_time: seconds RRTConnect may search (per attempt).
        range: RRTConnect's maximum extension (rad); 0 lets OMPL choose.
        check_resolution: rad (max-norm) between the checked states of an RRTConnect edge.
        recheck_resolution: rad (max-norm) between the checked states of the returned path (and
            of the direct and via candidates and the shortcuts).
        coarse: every check of a motion looks at every ``coarse``-th state first (all the
            candidates together), then at the rest: a blocked motion usually fails early.
        attempts: RRTConnect attempts (fresh seeds) when a path fails the dense re-check.
        direct: try the straight segment first.
        vias: try the caller's via paths before sampling.
        dt: sample period of the time-parameterised trajectory (s).
        seed: OMPL's RNG seed (plans are reproducible for a seed).
    """

    planning_time: float = 2.0
    range: float = 0.0
    check_resolution: float = 0.02
    recheck_resolution: float = 0.01
    coarse: int = 8
    attempts: int = 3
    direct: bool = True
    vias: bool = True
    dt: float = 0.02
    seed: int = 0


@dataclass
class JointPathResult:
    """Result of :func:`plan_joint_path`.

    Attributes:
        success: a path was found and passed the dense re-check.
        path: ``(K, n)`` waypoints from start to goal (empty when unsuccessful).
        reason: why planning failed, for people; empty on success.
        method: how the path was found (None when unsuccessful).
        planning_time_s: wall time.
        validity_checks: configurations checked, all calls together.
        check_calls: calls of the batched check.
        timings: seconds per step (``direct``, ``via``, ``sampling``, ``shortcut``,
            ``recheck``; the steps that ran).
    """

    success: bool
    path: np.ndarray
    reason: str
    planning_time_s: float
    validity_checks: int
    method: PathMethod | None = None
    check_calls: int = 0
    timings: dict[str, float] = field(default_factory=dict)


def densify(path: np.ndarray, resolution: float) -> np.ndarray:
    """Linearly interpolate ``path (K, n)`` so consecutive points are at most ``resolution``
    apart (max-norm). Returns ``(K', n)``, containing the original waypoints."""
    path = np.asarray(path, dtype=np.float64)
    if len(path) < 2:
        return path.copy()
    a, b = path[:-1], path[1:]
    steps = np.maximum(1, np.ceil(np.max(np.abs(b - a), axis=1) / resolution).astype(np.int64))
    seg = np.repeat(np.arange(len(a)), steps)
    # k / n for k = 1..n of every segment.
    first = np.cumsum(steps) - steps
    frac = (np.arange(int(steps.sum())) - np.repeat(first, steps) + 1) / np.repeat(steps, steps)
    pts = a[seg] + (b - a)[seg] * frac[:, None]
    return np.vstack([path[:1], pts])


class _Counter:
    """A batched check that counts its calls and configurations."""

    def __init__(self, check: BatchCheck, n: int) -> None:
        self.check, self.n = check, n
        self.calls = 0
        self.states = 0

    def __call__(self, q: np.ndarray) -> np.ndarray:
        q = np.ascontiguousarray(q, dtype=np.float64).reshape(-1, self.n)
        self.calls += 1
        self.states += len(q)
        ok = np.asarray(self.check(q), dtype=bool).reshape(-1)
        if ok.shape != (len(q),):
            raise ValueError(f"the check returned {ok.shape} for {len(q)} configurations")
        return ok


def _first_valid(
    paths: Sequence[np.ndarray], check: _Counter, resolution: float, coarse: int
) -> int | None:
    """The index of the first path (in order) whose every densified state (``resolution``
    apart) is valid, or None. Coarse to fine: every ``coarse``-th state of every path (and its
    last) in one call, then the remaining states of the candidates that passed, one call each
    until one passes: a blocked path usually fails in the first call."""
    dense = [densify(p, resolution) for p in paths]
    picks = []
    for d in dense:
        first = np.zeros(len(d), dtype=bool)
        first[:: max(1, coarse)] = True
        first[-1] = True
        picks.append(first)
    ok = check(np.concatenate([d[f] for d, f in zip(dense, picks, strict=True)], 0))
    ends = np.cumsum([int(f.sum()) for f in picks])
    for i, (d, f, e) in enumerate(zip(dense, picks, ends, strict=True)):
        if not ok[e - int(f.sum()) : e].all():
            continue
        if f.all() or check(d[~f]).all():
            return i
    return None


def _shortcut(path: np.ndarray, check: _Counter, resolution: float, coarse: int) -> np.ndarray:
    """Greedy batched shortcut: from each kept waypoint, jump to the farthest later waypoint
    whose straight segment is valid (every candidate segment of a waypoint checked together)."""
    out = [path[0]]
    i, K = 0, len(path)
    while i < K - 1:
        cands = list(range(K - 1, i + 1, -1))  # farthest first; i + 1 is a checked edge
        nxt = i + 1
        if cands:
            hit = _first_valid(
                [np.stack([path[i], path[j]]) for j in cands], check, resolution, coarse
            )
            if hit is not None:
                nxt = cands[hit]
        out.append(path[nxt])
        i = nxt
    return np.asarray(out)


def plan_joint_path(
    q_start: np.ndarray,
    q_goal: np.ndarray,
    check: BatchCheck,
    q_min: np.ndarray,
    q_max: np.ndarray,
    config: TransferConfig = TransferConfig(),
    vias: Sequence[np.ndarray] | Callable[[], Sequence[np.ndarray]] = (),
) -> JointPathResult:
    """A valid joint path from ``q_start`` to ``q_goal``: direct, via, or RRTConnect.

    Args:
        q_start, q_goal: ``(n,)`` joint vectors inside ``[q_min, q_max]``.
        check: ``q (N, n) -> (N,) bool``, True where the robot (and what it holds) is valid; it is
            called with many configurations at once.
        q_min, q_max: ``(n,)`` joint bounds of the search.
        config: settings.
        vias: candidate via paths, each ``(M, n)`` waypoints between start and goal (in order of
            preference), or a function that makes them (called only when the direct segment
            is blocked); those outside the bounds are skipped.
    """
    t0 = time.perf_counter()
    q_start = np.asarray(q_start, dtype=np.float64)
    q_goal = np.asarray(q_goal, dtype=np.float64)
    q_min = np.asarray(q_min, dtype=np.float64)
    q_max = np.asarray(q_max, dtype=np.float64)
    n = q_start.shape[0]
    counter = _Counter(check, n)
    timings: dict[str, float] = {}

    def result(path: np.ndarray | None, method: PathMethod | None, reason: str = ""):
        ok = path is not None
        return JointPathResult(
            ok,
            path if ok else np.zeros((0, n)),
            reason,
            time.perf_counter() - t0,
            counter.states,
            method if ok else None,
            counter.calls,
            timings,
        )

    for label, q in (("start", q_start), ("goal", q_goal)):
        if np.any(q < q_min - 1e-9) or np.any(q > q_max + 1e-9):
            return result(None, None, f"transfer {label} configuration is outside the joint limits")
    ends_ok = counter(np.stack([q_start, q_goal]))
    for label, ok in zip(("start", "goal"), ends_ok, strict=True):
        if not ok:
            return result(None, None, f"transfer {label} configuration is in collision")

    res = config.recheck_resolution
    if config.direct:
        ts = time.perf_counter()
        ok = _first_valid([np.stack([q_start, q_goal])], counter, res, config.coarse) == 0
        timings["direct"] = time.perf_counter() - ts
        if ok:
            return result(np.stack([q_start, q_goal]), "direct")
    if config.vias:
        cands = []
        ts = time.perf_counter()
        for v in vias() if callable(vias) else vias:
            v = np.asarray(v, dtype=np.float64).reshape(-1, n)
            if len(v) and np.all(v >= q_min - 1e-9) and np.all(v <= q_max + 1e-9):
                cands.append(np.vstack([q_start, v, q_goal]))
        hit = _first_valid(cands, counter, res, config.coarse) if cands else None
        timings["via"] = time.perf_counter() - ts
        if hit is not None:
            return result(cands[hit], "via")

    path, reason = _rrtconnect(q_start, q_goal, counter, q_min, q_max, config, timings)
    if path is None:
        return result(None, None, reason)
    return result(path, "rrtconnect")


def _rrtconnect(
    q_start: np.ndarray,
    q_goal: np.ndarray,
    check: _Counter,
    q_min: np.ndarray,
    q_max: np.ndarray,
    config: TransferConfig,
    timings: dict[str, float],
) -> tuple[np.ndarray | None, str]:
    """OMPL RRTConnect with a batched motion validator, the batched shortcut and the dense
    re-check: ``(path (K, n), "")`` or ``(None, reason)``."""
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    n = q_start.shape[0]
    ou.setLogLevel(ou.LogLevel.LOG_NONE)
    ou.RNG.setSeed(int(config.seed) + 1)  # OMPL refuses seed 0
    space = ob.RealVectorStateSpace(n)
    bounds = ob.RealVectorBounds(n)
    for i in range(n):
        bounds.setLow(i, float(q_min[i]))
        bounds.setHigh(i, float(q_max[i]))
    space.setBounds(bounds)
    setup = og.SimpleSetup(space)
    si = setup.getSpaceInformation()

    def as_array(state) -> np.ndarray:
        return np.fromiter((state[i] for i in range(n)), np.float64, n)

    def validity(state) -> bool:
        return bool(check(as_array(state)[None])[0])

    coarse = config.coarse

    class BatchMotionValidator(ob.MotionValidator):
        """Every interpolated state of an edge (``check_resolution`` apart), coarse to fine,
        each pass in one call."""

        def checkMotion(self, s1, s2) -> bool:
            a, b = as_array(s1), as_array(s2)
            return _first_valid([np.stack([a, b])], check, config.check_resolution, coarse) == 0

    setup.setStateValidityChecker(validity)
    validator = BatchMotionValidator(si)
    si.setMotionValidator(validator)
    start, goal = space.allocState(), space.allocState()
    for i in range(n):
        start[i] = float(q_start[i])
        goal[i] = float(q_goal[i])
    setup.setStartAndGoalStates(start, goal)
    planner = og.RRTConnect(si)
    if config.range > 0:
        planner.setRange(config.range)
    setup.setPlanner(planner)
    for k in ("sampling", "shortcut", "recheck"):
        timings.setdefault(k, 0.0)
    for _ in range(max(1, config.attempts)):
        ts = time.perf_counter()
        setup.clear()
        setup.solve(config.planning_time)
        found = setup.haveExactSolutionPath()
        states = setup.getSolutionPath().getStates() if found else []
        path = np.array([as_array(s) for s in states], dtype=np.float64).reshape(-1, n)
        timings["sampling"] += time.perf_counter() - ts
        if not found:
            return None, f"no collision-free transfer path found in {config.planning_time:.1f} s"
        ts = time.perf_counter()
        # Shortcuts become edges of the returned path: checked at its re-check resolution.
        path = _shortcut(path, check, config.recheck_resolution, config.coarse)
        timings["shortcut"] += time.perf_counter() - ts
        # Our own dense re-check, finer than the edges' checks.
        ts = time.perf_counter()
        ok = _first_valid([path], check, config.recheck_resolution, config.coarse) == 0
        timings["recheck"] += time.perf_counter() - ts
        if ok:
            path[0], path[-1] = q_start, q_goal
            return path, ""
    return None, "every transfer path found fails the dense collision re-check"


def time_parameterize(
    path: np.ndarray,
    vel_limits: np.ndarray,
    acc_limits: np.ndarray,
    *,
    dt: float = 0.02,
    resolution: float = 0.05,
) -> JointTrajectory:
    """Time-parameterise a piecewise-linear joint path within velocity and acceleration limits.

    The path is densified (``resolution`` rad) so the interpolating spline stays close to the
    straight segments that were collision-checked, then TOPP-RA finds the fastest timing that keeps
    ``|qd| <= vel_limits`` and ``|qdd| <= acc_limits``; the result is sampled every ``dt``.

    Args:
        path: ``(K, n)`` waypoints, ``K >= 2``.
        vel_limits, acc_limits: ``(n,)`` positive limits.
    Returns:
        A :class:`JointTrajectory` that starts and ends at rest.
    """
    import toppra
    import toppra.algorithm as algo
    import toppra.constraint as constraint

    path = np.asarray(path, dtype=np.float64)
    # Drop repeated waypoints (zero-length segments break the path parameter).
    keep = np.r_[True, np.any(np.abs(np.diff(path, axis=0)) > 1e-9, axis=1)]
    path = path[keep]
    if len(path) < 2:
        return JointTrajectory.hold(path[0], dt, dt)
    dense = densify(path, resolution)
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))]
    s = s / s[-1]
    spline = toppra.SplineInterpolator(s, dense, bc_type="clamped")
    # TOPP-RA enforces the limits at its grid points only: a dense grid and a safety factor keep
    # the sampled values inside the limits (the driver's limit guard checks every sample).
    instance = algo.TOPPRA(
        [
            constraint.JointVelocityConstraint(0.95 * np.asarray(vel_limits)),
            constraint.JointAccelerationConstraint(0.9 * np.asarray(acc_limits)),
        ],
        spline,
        gridpoints=np.linspace(0.0, 1.0, 4 * len(dense)),
        parametrizer="ParametrizeConstAccel",
    )
    traj = instance.compute_trajectory(0.0, 0.0)
    if traj is None:
        raise RuntimeError("TOPP-RA found no feasible time parameterisation")
    timing = _ConstAccel(spline, instance.problem_data.gridpoints, instance.problem_data.sd_vec)
    # Where the spline still overshoots a limit between grid points, slow the whole motion
    # down uniformly (time scaled by k: velocities / k, accelerations / k^2).
    probe = np.linspace(0.0, timing.duration, max(50, int(np.ceil(timing.duration / 0.002))))
    _, qd_p, qdd_p = timing(probe)
    ratio_v = np.max(np.abs(qd_p) / np.asarray(vel_limits))
    ratio_a = np.max(np.abs(qdd_p) / np.asarray(acc_limits))
    k = max(1.0, ratio_v, math.sqrt(ratio_a)) * (1.0 + 1e-3)
    duration = timing.duration * k
    n = max(2, int(np.ceil(duration / dt)) + 1)
    t = np.linspace(0.0, duration, n)
    q, qd, qdd = timing(t / k)
    q[0], q[-1] = path[0], path[-1]
    return JointTrajectory(t=t, q=q, qd=qd / k, qdd=qdd / k**2)


class _ConstAccel:
    """TOPP-RA's constant-acceleration timing of a path (``ParametrizeConstAccel``: the path
    parameter accelerates uniformly between grid points), evaluated for many times at once.

    Args:
        path: the geometric path ``s -> q`` (``toppra.SplineInterpolator``).
        gridpoints: ``(N,)`` path parameters of the grid.
        sd: ``(N,)`` path velocity at the grid points (TOPP-RA's ``sd_vec``).
    """

    def __init__(self, path, gridpoints: np.ndarray, sd: np.ndarray) -> None:
        self.path = path
        self.ss = np.asarray(gridpoints, dtype=np.float64)
        self.v = np.asarray(sd, dtype=np.float64)
        ds = np.diff(self.ss)
        self.u = 0.5 * np.diff(self.v**2) / ds
        self.ts = np.r_[0.0, np.cumsum(2.0 * ds / (self.v[:-1] + self.v[1:]))]
        self.duration = float(self.ts[-1])

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``t (T,)`` -> ``(q, qd, qdd)``, each ``(T, n)``."""
        i = np.clip(np.searchsorted(self.ts, t, side="right") - 1, 0, len(self.u) - 1)
        dt = t - self.ts[i]
        u = self.u[i]
        sd = self.v[i] + dt * u
        s = self.ss[i] + dt * self.v[i] + 0.5 * dt**2 * u
        d1 = self.path(s, 1)
        return self.path(s), d1 * sd[:, None], self.path(s, 2) * sd[:, None] ** 2 + d1 * u[:, None]
