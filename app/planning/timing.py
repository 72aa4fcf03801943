"""Palm-speed timing: straight palm lines on a trapezoidal speed profile, and joint trajectories
slowed down to the palm limits of a carried object (:data:`app.robot.model.CARRY_LIMITS`).

The grasp trials (:mod:`app.sim.grasp_trials`) move the floating hand with the same profiles, so
the lift and the carry a grasp label has seen are those the arm executes.

Pure numpy / torch: no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from app.types import JointTrajectory

__all__ = [
    "PalmRates",
    "line_trajectory",
    "palm_rates",
    "slowed_down",
    "trapezoid_profile",
]


def trapezoid_profile(
    length: float, speed: float, accel: float, dt: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A rest-to-rest move over ``length`` (m, or rad) at most ``speed`` and ``accel``:
    accelerate, cruise, decelerate (a triangle when the length is too short to reach
    ``speed``).

    Returns:
        ``(t, s, sd, sdd)``, each ``(T,)``, ``T >= 2``, sampled every ``dt`` (the last interval
        may be shorter): time from 0, distance travelled from 0 to ``length``, its first and
        second time derivatives.
    """
    if not (length >= 0.0 and speed > 0.0 and accel > 0.0 and dt > 0.0):
        raise ValueError(
            f"need length >= 0 and positive speed, accel and dt, got {length}, {speed}, "
            f"{accel}, {dt}"
        )
    if length == 0.0:
        t = np.array([0.0, dt])
        z = np.zeros(2)
        return t, z, z.copy(), z.copy()
    v = min(speed, math.sqrt(length * accel))
    t_acc = v / accel
    t_flat = max(0.0, (length - v * t_acc) / v)
    total = 2.0 * t_acc + t_flat
    n = max(2, math.ceil(total / dt - 1e-9) + 1)
    t = np.minimum(np.arange(n) * dt, total)
    t[-1] = total
    s = np.empty(n)
    sd = np.empty(n)
    sdd = np.empty(n)
    a1 = t <= t_acc
    a3 = t >= t_acc + t_flat
    a2 = ~(a1 | a3)
    s[a1] = 0.5 * accel * t[a1] ** 2
    sd[a1] = accel * t[a1]
    sdd[a1] = accel
    s[a2] = 0.5 * accel * t_acc**2 + v * (t[a2] - t_acc)
    sd[a2] = v
    sdd[a2] = 0.0
    r = total - t[a3]
    s[a3] = length - 0.5 * accel * r**2
    sd[a3] = accel * r
    sdd[a3] = -accel
    s[-1], sd[-1], sdd[-1] = length, 0.0, 0.0
    sd[0] = 0.0
    return t, s, sd, sdd


def line_trajectory(
    path: np.ndarray,
    length: float,
    speed: float,
    accel: float,
    vel_limits: np.ndarray,
    acc_limits: np.ndarray,
    *,
    dt: float = 0.02,
) -> JointTrajectory:
    """Time a straight palm line so that the palm follows :func:`trapezoid_profile`.

    Args:
        path: ``(K, n)`` joint waypoints equally spaced along a palm line of ``length`` m (the
            IK waypoints of :func:`app.planning.motion.build_motion`'s straight phases).
        speed, accel: the palm's speed profile (m/s, m/s^2).
        vel_limits, acc_limits: ``(n,)`` joint limits; where the profile would exceed them the
            whole line is slowed down uniformly (time scaled by ``k``: speed / k, acceleration
            / k^2).

    Returns:
        A :class:`JointTrajectory` from ``path[0]`` to ``path[-1]``, at rest at both ends.
    """
    from scipy.interpolate import CubicSpline

    path = np.asarray(path, dtype=np.float64)
    if len(path) < 2 or length <= 0.0:
        return JointTrajectory.hold(path[0], dt, dt)
    u = np.linspace(0.0, 1.0, len(path))
    spline = CubicSpline(u, path, axis=0) if len(path) > 2 else None
    vel_limits = np.asarray(vel_limits, dtype=np.float64)
    acc_limits = np.asarray(acc_limits, dtype=np.float64)
    k = 1.0
    for _ in range(4):
        t, s, sd, sdd = trapezoid_profile(length, speed / k, accel / k**2, dt)
        w, wd, wdd = s / length, sd / length, sdd / length
        if spline is None:
            dq = path[1] - path[0]
            q = path[0] + w[:, None] * dq
            qd = wd[:, None] * dq
            qdd = wdd[:, None] * dq
        else:
            d1, d2 = spline(w, 1), spline(w, 2)
            q = spline(w)
            qd = d1 * wd[:, None]
            qdd = d2 * wd[:, None] ** 2 + d1 * wdd[:, None]
        ratio = max(
            float(np.max(np.abs(qd) / vel_limits)),
            math.sqrt(float(np.max(np.abs(qdd) / acc_limits))),
        )
        if ratio <= 1.0 + 1e-9:
            break
        k *= ratio * (1.0 + 1e-3)
    q[0], q[-1] = path[0], path[-1]
    qd[0] = qd[-1] = 0.0
    return JointTrajectory(t=t, q=q, qd=qd, qdd=qdd)


@dataclass(frozen=True)
class PalmRates:
    """The largest palm rates along a trajectory (finite differences of the sampled poses).

    Attributes:
        speed, accel: linear (m/s, m/s^2); angular_speed, angular_accel: (rad/s, rad/s^2).
    """

    speed: float
    accel: float
    angular_speed: float
    angular_accel: float

    def slowdown(self, limits) -> float:
        """The time scale ``k >= 1`` that brings these rates within ``limits`` (a
        :class:`app.robot.model.CarryLimits`): speeds scale with 1/k, accelerations 1/k^2."""
        return max(
            1.0,
            self.speed / limits.speed,
            self.angular_speed / limits.angular_speed,
            math.sqrt(self.accel / limits.accel),
            math.sqrt(self.angular_accel / limits.angular_accel),
        )


def palm_rates(T_world_palm: np.ndarray, t: np.ndarray) -> PalmRates:
    """Largest linear and angular palm speed and acceleration of poses ``(T, 4, 4)`` sampled at
    times ``t (T,)`` (finite differences)."""
    T_world_palm = np.asarray(T_world_palm, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    if len(t) < 3:
        return PalmRates(0.0, 0.0, 0.0, 0.0)
    dt = np.diff(t)
    v = np.diff(T_world_palm[:, :3, 3], axis=0) / dt[:, None]
    R = T_world_palm[:, :3, :3]
    rel = np.einsum("kji,kjl->kil", R[:-1], R[1:])  # R_k^T R_{k+1}
    cos = np.clip((np.trace(rel, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    # angular velocity vector in the world frame: the axis of the step rotation
    axis = np.stack(
        [rel[:, 2, 1] - rel[:, 1, 2], rel[:, 0, 2] - rel[:, 2, 0], rel[:, 1, 0] - rel[:, 0, 1]],
        axis=1,
    )
    n = np.linalg.norm(axis, axis=1, keepdims=True)
    angle = np.arccos(cos)[:, None]
    axis_unit = np.divide(axis, n, out=np.zeros_like(axis), where=n > 1e-12)
    w_local = axis_unit * angle / dt[:, None]
    w = np.einsum("kij,kj->ki", R[:-1], w_local)
    tm = 0.5 * (t[1:] + t[:-1])
    dtm = np.diff(tm)
    a = np.diff(v, axis=0) / dtm[:, None]
    al = np.diff(w, axis=0) / dtm[:, None]
    return PalmRates(
        speed=float(np.linalg.norm(v, axis=1).max()),
        accel=float(np.linalg.norm(a, axis=1).max()),
        angular_speed=float(np.linalg.norm(w, axis=1).max()),
        angular_accel=float(np.linalg.norm(al, axis=1).max()),
    )


def slowed_down(trajectory: JointTrajectory, k: float, dt: float = 0.02) -> JointTrajectory:
    """``trajectory`` run ``k >= 1`` times slower: ``q'(t) = q(t / k)``, velocities / k,
    accelerations / k^2 (what a time-optimal timing gives under limits scaled by 1/k and 1/k^2),
    resampled every ``dt`` by cubic Hermite interpolation of the samples' positions and
    velocities."""
    from scipy.interpolate import CubicHermiteSpline

    if k < 1.0:
        raise ValueError(f"the slow-down factor must be >= 1, got {k}")
    t = np.asarray(trajectory.t, dtype=np.float64)
    q = np.asarray(trajectory.q, dtype=np.float64)
    if k == 1.0 or len(t) < 2:
        return trajectory
    spline = CubicHermiteSpline(t, q, np.asarray(trajectory.qd, dtype=np.float64), axis=0)
    duration = float(t[-1]) * k
    n = max(2, math.ceil(duration / dt - 1e-9) + 1)
    tn = np.linspace(0.0, duration, n)
    tau = np.minimum(tn / k, t[-1])
    qn = spline(tau)
    qn[0], qn[-1] = q[0], q[-1]
    qdd = np.asarray(trajectory.qdd, dtype=np.float64)
    qdd_n = np.stack([np.interp(tau, t, qdd[:, j]) for j in range(q.shape[1])], axis=1)
    qd_n = spline(tau, 1) / k
    qd_n[0] = qd_n[-1] = 0.0
    return JointTrajectory(t=tn, q=qn, qd=qd_n, qdd=qdd_n / k**2)
