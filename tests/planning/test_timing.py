"""Tests of app.planning.timing: the palm's line profile and the palm rates of a trajectory."""

from __future__ import annotations

import numpy as np
import pytest

from app.planning.timing import line_trajectory, palm_rates, slowed_down, trapezoid_profile
from app.robot.model import CARRY_LIMITS, CarryLimits


@pytest.mark.parametrize(("length", "cruises"), [(0.15, True), (0.02, False)])
def test_trapezoid_reaches_the_length_at_rest_within_its_limits(length, cruises):
    t, s, sd, sdd = trapezoid_profile(length, 0.25, 1.0, 0.005)
    assert t[0] == 0.0 and np.all(np.diff(t) > 0)
    assert s[0] == 0.0 and s[-1] == pytest.approx(length)
    assert sd[0] == 0.0 and sd[-1] == 0.0
    assert np.all(np.diff(s) >= -1e-12)
    assert sd.max() <= 0.25 + 1e-12 and np.abs(sdd).max() <= 1.0 + 1e-12
    # s is the integral of sd (trapezoid rule, fine sampling)
    assert np.trapezoid(sd, t) == pytest.approx(length, rel=1e-3)
    assert (sd.max() == pytest.approx(0.25)) == cruises
    if cruises:  # accelerate 0.25 s over 3.125 cm, cruise, decelerate
        assert t[-1] == pytest.approx(0.25 + 0.15 / 0.25, abs=1e-9)


def test_trapezoid_refuses_bad_limits():
    with pytest.raises(ValueError, match="positive"):
        trapezoid_profile(0.1, 0.0, 1.0, 0.01)


def test_line_trajectory_follows_the_profile_and_slows_down_for_joint_limits():
    # A joint path that is linear in the line parameter: q = q0 + u * dq.
    q0, dq = np.zeros(7), np.array([0.3, 0.0, 0.0, -0.2, 0.0, 0.1, 0.0])
    path = q0 + np.linspace(0.0, 1.0, 16)[:, None] * dq
    free = line_trajectory(path, 0.15, 0.25, 1.0, np.full(7, 10.0), np.full(7, 100.0), dt=0.01)
    assert np.array_equal(free.q[0], path[0]) and np.array_equal(free.q[-1], path[-1])
    assert free.duration == pytest.approx(0.25 + 0.6, abs=0.011)
    # joint 1 moves 0.3 rad over 0.15 m: its speed is 2 rad per metre of palm travel
    assert np.abs(free.qd[:, 0]).max() == pytest.approx(0.5, rel=1e-3)
    tight = line_trajectory(path, 0.15, 0.25, 1.0, np.full(7, 0.25), np.full(7, 100.0), dt=0.01)
    assert np.abs(tight.qd).max() <= 0.25 + 1e-9
    assert tight.duration > 1.5 * free.duration


def _poses_along(t, x, yaw):
    T = np.repeat(np.eye(4)[None], len(t), axis=0)
    T[:, 0, 3] = x
    c, s = np.cos(yaw), np.sin(yaw)
    T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = c, -s, s, c
    return T


def test_palm_rates_of_a_known_motion():
    t = np.linspace(0.0, 1.0, 501)
    # x = 0.5 t^2 (accel 1), yaw = 0.3 t^2 (angular accel 0.6)
    r = palm_rates(_poses_along(t, 0.5 * t**2, 0.3 * t**2), t)
    assert r.speed == pytest.approx(1.0, abs=5e-3)
    assert r.accel == pytest.approx(1.0, abs=1e-2)
    assert r.angular_speed == pytest.approx(0.6, abs=5e-3)
    assert r.angular_accel == pytest.approx(0.6, abs=1e-2)
    # within CARRY_LIMITS-like limits of half the rates: twice as slow, or sqrt for accels
    lim = CarryLimits(speed=0.5, accel=10.0, angular_speed=10.0, angular_accel=10.0)
    assert r.slowdown(lim) == pytest.approx(2.0, rel=1e-2)
    assert r.slowdown(CARRY_LIMITS) >= 1.0


def test_a_slowed_down_trajectory_is_the_same_path_k_times_slower():
    from app.types import JointTrajectory

    t = np.linspace(0.0, 1.0, 51)
    q = np.stack([np.sin(t), t**2, *([np.zeros_like(t)] * 5)], axis=1)
    qd = np.stack([np.cos(t), 2 * t, *([np.zeros_like(t)] * 5)], axis=1)
    qdd = np.stack([-np.sin(t), np.full_like(t, 2.0), *([np.zeros_like(t)] * 5)], axis=1)
    slow = slowed_down(JointTrajectory(t=t, q=q, qd=qd, qdd=qdd), 2.0, dt=0.02)
    assert slow.duration == pytest.approx(2.0)
    assert np.array_equal(slow.q[0], q[0]) and np.array_equal(slow.q[-1], q[-1])
    mid = slice(1, -1)
    tau = slow.t[mid] / 2.0
    assert np.allclose(slow.q[mid, 0], np.sin(tau), atol=1e-6)
    assert np.allclose(slow.qd[mid, 1], 2 * tau / 2.0, atol=1e-4)
    assert np.allclose(slow.qdd[mid, 1], 2.0 / 4.0, atol=1e-6)
