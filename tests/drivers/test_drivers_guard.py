"""The limit guard: each kind of violation is refused with a message naming the joint and the
limit; valid trapezoidal and TOPP-RA trajectories pass."""

from __future__ import annotations

import numpy as np
import pytest
from drivers_traj import HOME, trapezoid

from app.drivers.guard import GuardConfig, LimitGuard, LimitViolation
from app.errors import InputError
from app.robot.model import ARM_ACC_LIMITS, ARM_JOINT_NAMES, ARM_Q_MAX, ARM_VEL_LIMITS
from app.types import JointTrajectory

DQ = np.array([0.5, -0.3, 0.4, 0.5, -0.2, 0.3, 0.6])


def _copy(tr: JointTrajectory) -> JointTrajectory:
    return JointTrajectory(tr.t.copy(), tr.q.copy(), tr.qd.copy(), tr.qdd.copy())


def _violation(tr: JointTrajectory, q_current=None, config: GuardConfig | None = None):
    with pytest.raises(LimitViolation) as info:
        LimitGuard(config).check(tr, q_current)
    assert isinstance(info.value, InputError)
    return info.value


def test_accepts_trapezoid_and_hold():
    guard = LimitGuard()
    tr = trapezoid(HOME, HOME + DQ)
    guard.check(tr, HOME)
    guard.check(tr, HOME + 0.015)  # within the start tolerance
    guard.check(JointTrajectory.hold(HOME, 0.5), HOME)
    # close to the limits but within them (95 % of speed and acceleration)
    guard.check(trapezoid(HOME, HOME + 3 * DQ, vel_scale=0.95, acc_scale=0.95), HOME)


def test_accepts_toppra_trajectory():
    """A TOPP-RA timing (dense grid, 10 % acceleration margin) of a multi-waypoint path."""
    import toppra
    import toppra.algorithm as algo
    import toppra.constraint as constraint

    start = HOME.copy()
    start[3] = -1.2  # away from joint 4's limit, so every waypoint is inside the limits
    path = np.stack([start, start + DQ, start + DQ * [1, -1, 1, -1, 1, -1, 1], start - 0.5 * DQ])
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))]
    spline = toppra.SplineInterpolator(s / s[-1], path, bc_type="clamped")
    inst = algo.TOPPRA(
        [
            constraint.JointVelocityConstraint(0.98 * ARM_VEL_LIMITS),
            constraint.JointAccelerationConstraint(0.9 * ARM_ACC_LIMITS),
        ],
        spline,
        gridpoints=np.linspace(0.0, 1.0, 400),
        parametrizer="ParametrizeConstAccel",
    )
    tt = inst.compute_trajectory(0.0, 0.0)
    t = np.linspace(0.0, tt.duration, int(np.ceil(tt.duration / 0.02)) + 1)
    tr = JointTrajectory(t=t, q=tt(t), qd=tt(t, 1), qdd=tt(t, 2))
    assert np.abs(tr.qd).max() > 0.5  # it really moves
    LimitGuard().check(tr, start)


def test_shape_and_finite():
    tr = trapezoid(HOME, HOME + DQ)
    bad = _copy(tr)
    bad.q = bad.q[:, :6]
    e = _violation(bad)
    assert e.kind == "shape" and "(T samples of the 7 arm joints)" in str(e)
    assert e.field == "trajectory.q"
    bad = _copy(tr)
    bad.qd[5, 2] = np.nan
    e = _violation(bad)
    assert e.kind == "finite" and ARM_JOINT_NAMES[2] in str(e) and e.index == 5
    e = _violation(JointTrajectory(tr.t[:1], tr.q[:1], tr.qd[:1], tr.qdd[:1]))
    assert e.kind == "shape" and "T >= 2" in str(e)


def test_time_must_start_at_zero_and_increase():
    tr = trapezoid(HOME, HOME + DQ)
    bad = _copy(tr)
    bad.t = bad.t + 0.1
    assert _violation(bad).kind == "time"
    bad = _copy(tr)
    bad.t[7] = bad.t[6]
    e = _violation(bad)
    assert e.kind == "time" and e.index == 7 and "increase" in str(e)
    sparse = JointTrajectory(
        np.array([0.0, 0.5, 1.0]), np.repeat(HOME[None], 3, 0), np.zeros((3, 7)), np.zeros((3, 7))
    )
    e = _violation(sparse)
    assert e.kind == "time" and "0.500 s apart" in str(e)
    LimitGuard(GuardConfig(max_sample_interval=None)).check(sparse, HOME)


def test_position_limit():
    q_end = HOME.copy()
    q_end[3] = ARM_Q_MAX[3] + 0.05  # joint 4 over its upper limit at the end
    tr = trapezoid(HOME, q_end)
    e = _violation(tr)
    assert e.kind == "position" and e.joint == "lbr_iiwa_joint_4"
    msg = str(e)
    assert "lbr_iiwa_joint_4" in msg and f"upper limit {ARM_Q_MAX[3]:.4f} rad" in msg
    assert f"t={e.t:.3f} s" in msg and e.value > ARM_Q_MAX[3]


def test_velocity_limit():
    # a trajectory timed for 1.5x the speed limits (accelerations within theirs)
    tr = trapezoid(HOME, HOME + 3 * DQ, vel_scale=1.5, acc_scale=0.9)
    e = _violation(tr)
    assert e.kind == "velocity"
    j = ARM_JOINT_NAMES.index(e.joint)
    msg = str(e)
    assert e.joint in msg and f"exceeds the limit {ARM_VEL_LIMITS[j]:.3f} rad/s" in msg
    assert abs(e.value) > ARM_VEL_LIMITS[j] and f"at t={e.t:.3f} s" in msg
    assert e.field == "trajectory.qd"
    # a little over, inside the tolerance: accepted; with a stricter tolerance: refused
    ok = trapezoid(HOME, HOME + 3 * DQ, vel_scale=1.01, acc_scale=0.9)
    LimitGuard().check(ok)
    assert _violation(ok, config=GuardConfig(velocity_tolerance=0.0)).kind == "velocity"


def test_acceleration_limit():
    tr = trapezoid(HOME, HOME + DQ, vel_scale=0.5, acc_scale=1.5)
    e = _violation(tr)
    assert e.kind == "acceleration"
    j = ARM_JOINT_NAMES.index(e.joint)
    assert f"exceeds the limit {ARM_ACC_LIMITS[j]:.3f} rad/s^2" in str(e)
    assert e.joint in str(e)


def test_positions_jump_while_velocities_claim_rest():
    # a 0.015 rad step on joint 2 within one sample: slow enough for the speed limit
    # (0.75 rad/s) but the velocities claim 0
    tr = JointTrajectory.hold(HOME, 0.6)
    tr.q[15:, 1] += 0.015
    e = _violation(tr)
    assert e.kind == "consistency" and e.joint == "lbr_iiwa_joint_2" and e.index == 14
    assert "disagree" in str(e) and "lbr_iiwa_joint_2" in str(e)
    # a large jump: the positions alone exceed the speed limit
    tr = JointTrajectory.hold(HOME, 0.6)
    tr.q[15:, 3] += 0.2
    e = _violation(tr)
    assert e.kind == "velocity" and e.joint == "lbr_iiwa_joint_4"
    assert f"exceeds the limit {ARM_VEL_LIMITS[3]:.3f} rad/s" in str(e) and "moves" in str(e)


def test_velocities_chatter_faster_than_acceleration_allows():
    # positions still, velocities alternating +-0.08 rad/s every 20 ms, accelerations claimed 0:
    # averages agree with the positions, but the velocity changes need 8 rad/s^2
    tr = JointTrajectory.hold(HOME, 0.6)
    tr.qd[5:20, 1] = 0.08 * (-1.0) ** np.arange(15)
    e = _violation(tr)
    assert e.kind == "acceleration" and e.joint == "lbr_iiwa_joint_2"
    assert "velocity changes" in str(e) and f"{ARM_ACC_LIMITS[1]:.3f} rad/s^2" in str(e)


def test_must_start_and_end_at_rest():
    full = trapezoid(HOME, HOME + DQ)
    k = len(full.t) // 2
    cut = JointTrajectory(full.t[:k], full.q[:k], full.qd[:k], full.qdd[:k])
    e = _violation(cut)
    assert e.kind == "rest" and "ends moving" in str(e) and e.joint in str(e)
    LimitGuard(GuardConfig(rest_tolerance=None)).check(cut)


def test_start_away_from_robot():
    tr = trapezoid(HOME, HOME + DQ)
    q_robot = HOME.copy()
    q_robot[2] += 0.05
    e = _violation(tr, q_robot)
    assert e.kind == "start" and e.joint == "lbr_iiwa_joint_3"
    assert "starts away from the robot" in str(e) and "0.0200 rad" in str(e)
    with pytest.raises(InputError):
        LimitGuard().check(tr, np.zeros(6))


def test_bad_config():
    with pytest.raises(InputError):
        LimitGuard(GuardConfig(vel_limits=(1.0,) * 6))
    with pytest.raises(InputError):
        LimitGuard(GuardConfig(acc_limits=(0.0,) * 7))
