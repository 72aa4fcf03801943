"""Test trajectories for the driver tests: synchronised trapezoidal velocity profiles."""

from __future__ import annotations

import numpy as np

from app.robot.model import ARM_ACC_LIMITS, ARM_HOME_Q, ARM_VEL_LIMITS
from app.types import JointTrajectory

HOME = np.array(ARM_HOME_Q)


def trapezoid(
    q0,
    q1,
    *,
    vel_scale: float = 0.8,
    acc_scale: float = 0.8,
    vel_limits: np.ndarray = ARM_VEL_LIMITS,
    acc_limits: np.ndarray = ARM_ACC_LIMITS,
    dt: float = 0.02,
) -> JointTrajectory:
    """A straight joint-space move ``q0 -> q1`` timed by one trapezoidal profile of the path
    parameter, as fast as ``vel_scale * vel_limits`` and ``acc_scale * acc_limits`` allow;
    exact positions, velocities and accelerations sampled every ``dt`` (last sample at the end)."""
    q0 = np.asarray(q0, dtype=np.float64)
    dq = np.asarray(q1, dtype=np.float64) - q0
    moving = np.abs(dq) > 1e-12
    vs = np.min(vel_scale * vel_limits[moving] / np.abs(dq[moving]))  # path-parameter speed
    as_ = np.min(acc_scale * acc_limits[moving] / np.abs(dq[moving]))
    if vs * vs / as_ >= 1.0:  # triangular: never reaches vs
        ta = np.sqrt(1.0 / as_)
        vs, tc = as_ * ta, 0.0
    else:
        ta = vs / as_
        tc = (1.0 - vs * ta) / vs
    T = 2 * ta + tc
    t = np.r_[np.arange(0.0, T, dt), T]
    if t[-1] - t[-2] < 1e-6:
        t = t[:-1]
        t[-1] = T
    s = np.empty_like(t)
    sd = np.empty_like(t)
    sdd = np.empty_like(t)
    acc = t < ta
    cruise = (t >= ta) & (t < ta + tc)
    dec = t >= ta + tc
    s[acc], sd[acc], sdd[acc] = 0.5 * as_ * t[acc] ** 2, as_ * t[acc], as_
    tt = t[cruise] - ta
    s[cruise], sd[cruise], sdd[cruise] = 0.5 * as_ * ta**2 + vs * tt, vs, 0.0
    tr = T - t[dec]
    s[dec], sd[dec], sdd[dec] = 1.0 - 0.5 * as_ * tr**2, as_ * tr, -as_
    return JointTrajectory(t=t, q=q0 + s[:, None] * dq, qd=sd[:, None] * dq, qdd=sdd[:, None] * dq)
