"""Transfer motion (paper Eq. 4g): a collision-free joint-space path, then time parameterisation.

This is the only module of the project that imports OMPL. OMPL objects live inside functions only
(module-level ones make nanobind report leaks at exit), and OMPL's console log is silenced.

* :func:`plan_joint_path`: RRTConnect from ``q_start`` to ``q_goal`` in the 7-D joint box, with a
  caller-supplied state validity function, then OMPL's path simplification. The returned path is
  re-checked densely by our own code (``check_resolution`` rad between checks), independent of
  OMPL's motion validator.
* :func:`time_parameterize`: a piecewise-linear joint path is densified and time-parameterised
  with TOPP-RA within the velocity and acceleration limits, sampled at ``dt``.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from app.types import JointTrajectory

__all__ = [
    "JointPathResult",
    "TransferConfig",
    "densify",
    "plan_joint_path",
    "time_parameterize",
]


@dataclass(frozen=True)
class TransferConfig:
    """Settings of the transfer motion planner.

    Attributes:
        planning_time: seconds RRTConnect may search.
        range: RRTConnect's maximum extension (rad); 0 lets OMPL choose.
        check_resolution: rad between validity checks along motions, used both for OMPL's motion
            validator and for our own dense re-check of the final path.
        attempts: planning attempts (fresh seeds) when a path fails the re-check.
        simplify_time: seconds for OMPL's shortcutting.
        dt: sample period of the time-parameterised trajectory (s).
        seed: OMPL's RNG seed (plans are reproducible for a seed).
    """

    planning_time: float = 2.0
    range: float = 0.0
    check_resolution: float = 0.02
    attempts: int = 3
    simplify_time: float = 0.3
    dt: float = 0.02
    seed: int = 0


@dataclass
class JointPathResult:
    """Result of :func:`plan_joint_path`.

    Attributes:
        success: a path was found and passed the dense re-check.
        path: ``(K, 7)`` waypoints from start to goal (empty when unsuccessful).
        reason: why planning failed, for people; empty on success.
        planning_time_s: wall time.
        validity_checks: number of validity function calls.
    """

    success: bool
    path: np.ndarray
    reason: str
    planning_time_s: float
    validity_checks: int


def densify(path: np.ndarray, resolution: float) -> np.ndarray:
    """Linearly interpolate ``path (K, n)`` so consecutive points are at most ``resolution``
    apart (max-norm). Returns ``(K', n)``, containing the original waypoints."""
    path = np.asarray(path, dtype=np.float64)
    out = [path[0]]
    for a, b in itertools.pairwise(path):
        n = max(1, int(np.ceil(np.max(np.abs(b - a)) / resolution)))
        for k in range(1, n + 1):
            out.append(a + (b - a) * (k / n))
    return np.asarray(out)


def plan_joint_path(
    q_start: np.ndarray,
    q_goal: np.ndarray,
    is_valid: Callable[[np.ndarray], bool],
    q_min: np.ndarray,
    q_max: np.ndarray,
    config: TransferConfig = TransferConfig(),
) -> JointPathResult:
    """Plan a collision-free joint path with OMPL RRTConnect.

    Args:
        q_start, q_goal: ``(n,)`` joint vectors inside ``[q_min, q_max]``.
        is_valid: ``q (n,) -> bool``, True where the robot (and what it holds) is collision-free.
        q_min, q_max: ``(n,)`` joint bounds of the search.
    """
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    t0 = time.perf_counter()
    q_start = np.asarray(q_start, dtype=np.float64)
    q_goal = np.asarray(q_goal, dtype=np.float64)
    n = q_start.shape[0]
    calls = [0]

    def fail(reason: str) -> JointPathResult:
        return JointPathResult(False, np.zeros((0, n)), reason, time.perf_counter() - t0, calls[0])

    for label, q in (("start", q_start), ("goal", q_goal)):
        if np.any(q < q_min - 1e-9) or np.any(q > q_max + 1e-9):
            return fail(f"transfer {label} configuration is outside the joint limits")
        calls[0] += 1
        if not is_valid(q):
            return fail(f"transfer {label} configuration is in collision")

    ou.setLogLevel(ou.LogLevel.LOG_NONE)
    ou.RNG.setSeed(int(config.seed) + 1)  # OMPL refuses seed 0
    space = ob.RealVectorStateSpace(n)
    bounds = ob.RealVectorBounds(n)
    for i in range(n):
        bounds.setLow(i, float(q_min[i]))
        bounds.setHigh(i, float(q_max[i]))
    space.setBounds(bounds)
    setup = og.SimpleSetup(space)

    def validity(state) -> bool:
        calls[0] += 1
        return bool(is_valid(np.fromiter((state[i] for i in range(n)), np.float64, n)))

    setup.setStateValidityChecker(validity)
    si = setup.getSpaceInformation()
    si.setStateValidityCheckingResolution(
        min(1.0, 0.5 * config.check_resolution / space.getMaximumExtent())
    )
    start, goal = space.allocState(), space.allocState()
    for i in range(n):
        start[i] = float(q_start[i])
        goal[i] = float(q_goal[i])
    setup.setStartAndGoalStates(start, goal)
    planner = og.RRTConnect(si)
    if config.range > 0:
        planner.setRange(config.range)
    setup.setPlanner(planner)
    for _ in range(max(1, config.attempts)):
        setup.clear()
        setup.solve(config.planning_time)
        if not setup.haveExactSolutionPath():
            return fail(f"no collision-free transfer path found in {config.planning_time:.1f} s")
        setup.simplifySolution(config.simplify_time)
        states = setup.getSolutionPath().getStates()
        path = np.array([[s[i] for i in range(n)] for s in states], dtype=np.float64)
        # Our own dense re-check, independent of OMPL's discrete motion validation.
        dense = densify(path, 0.5 * config.check_resolution)
        calls[0] += len(dense)
        if all(is_valid(q) for q in dense):
            return JointPathResult(True, path, "", time.perf_counter() - t0, calls[0])
    return fail("every transfer path found fails the dense collision re-check")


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
    # Where the spline still overshoots a limit between grid points, slow the whole motion
    # down uniformly (time scaled by k: velocities / k, accelerations / k^2).
    probe = np.linspace(0.0, traj.duration, max(50, int(np.ceil(traj.duration / 0.002))))
    ratio_v = np.max(np.abs(traj(probe, 1)) / np.asarray(vel_limits))
    ratio_a = np.max(np.abs(traj(probe, 2)) / np.asarray(acc_limits))
    k = max(1.0, ratio_v, math.sqrt(ratio_a)) * (1.0 + 1e-3)
    duration = traj.duration * k
    n = max(2, int(np.ceil(duration / dt)) + 1)
    t = np.linspace(0.0, duration, n)
    q = traj(t / k)
    q[0], q[-1] = path[0], path[-1]
    return JointTrajectory(t=t, q=q, qd=traj(t / k, 1) / k, qdd=traj(t / k, 2) / k**2)
