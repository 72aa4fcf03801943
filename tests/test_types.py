"""app.types: the joint trajectory's join and split (the release's back-off)."""

from __future__ import annotations

import numpy as np
import pytest

from app.types import JointTrajectory


def _ramp(q0: float, q1: float, duration: float, n: int = 11) -> JointTrajectory:
    t = np.linspace(0.0, duration, n)
    q = q0 + (q1 - q0) * (t / duration)[:, None] * np.ones((1, 7))
    qd = np.full((n, 7), (q1 - q0) / duration)
    return JointTrajectory(t, q, qd, np.zeros((n, 7)))


def test_then_joins_two_trajectories_at_the_first_ones_end():
    a, b = _ramp(0.0, 1.0, 1.0), _ramp(1.0, 3.0, 0.5, n=6)
    ab = a.then(b)
    assert ab.duration == pytest.approx(1.5)
    assert len(ab.t) == len(a.t) + len(b.t) - 1 and np.all(np.diff(ab.t) > 0)
    assert np.allclose(ab.q[len(a.t) - 1], 1.0) and np.allclose(ab.q[-1], 3.0)


def test_split_cuts_at_a_time_and_the_parts_join_back():
    tr = _ramp(0.0, 1.0, 1.0)
    first, second = tr.split(0.33)
    assert first.duration == pytest.approx(0.33) and second.duration == pytest.approx(0.67)
    assert second.t[0] == 0.0
    assert np.allclose(first.q[-1], 0.33) and np.allclose(second.q[0], 0.33)
    back = first.then(second)
    assert back.duration == pytest.approx(tr.duration)
    assert np.allclose(np.interp(0.5, back.t, back.q[:, 0]), 0.5)
    # at a sample time no sample is repeated; outside the trajectory the cut is at its ends
    first, second = tr.split(0.5)
    assert len(first.t) + len(second.t) == len(tr.t) + 1
    assert tr.split(-1.0)[0].duration == 0.0 and tr.split(5.0)[1].duration == 0.0
