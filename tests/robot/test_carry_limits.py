"""Tests of app.robot.model.CarryLimits: the palm's carrying limits and their careful scale."""

from __future__ import annotations

import pytest

from app.errors import InputError
from app.robot.model import CAREFUL_CARRY_LIMITS, CARRY_LIMITS


def test_carry_limits_scale_speeds_by_k_and_accelerations_by_k_squared():
    s = CARRY_LIMITS.scaled(0.5)
    assert s.line_speed == 0.5 * CARRY_LIMITS.line_speed
    assert s.speed == 0.5 * CARRY_LIMITS.speed
    assert s.angular_speed == 0.5 * CARRY_LIMITS.angular_speed
    assert s.line_accel == 0.25 * CARRY_LIMITS.line_accel
    assert s.accel == 0.25 * CARRY_LIMITS.accel
    assert s.angular_accel == 0.25 * CARRY_LIMITS.angular_accel
    assert CARRY_LIMITS.scaled(1.0) == CARRY_LIMITS
    assert CAREFUL_CARRY_LIMITS == s


@pytest.mark.parametrize("k", [0.0, -0.5, 1.5, float("nan"), float("inf")])
def test_a_scale_outside_zero_to_one_is_refused_with_its_value(k):
    with pytest.raises(InputError, match="scale must be in"):
        CARRY_LIMITS.scaled(k)
