"""Tests of app/bench/replay.py's summary (the trials themselves run on a benchmark's output in
tests/bench/test_bench_runner.py)."""

from __future__ import annotations

import pytest

from app.bench.replay import ReplayResult, TrialSummary, replay_markdown, summarize_replay
from app.bench.stats import wilson_interval


def _r(
    method: str, a: bool, b: bool | None, c: bool, kind: str = "none", carried: bool | None = None
) -> ReplayResult:
    alone = TrialSummary(a, "success" if a else "not_lifted", 0.15 if a else 0.01, 0.0, 0.0)
    in_scene = None if b is None else TrialSummary(b, "success" if b else "hit_neighbour", 0.0)
    carried = c if carried is None else carried
    return ReplayResult(
        f"{method}-{id(alone)}", "s", method, alone, in_scene, c, carried, kind, 0.7
    )


def test_rates_cross_tabs_and_failure_breakdown() -> None:
    rs = [
        _r("joint", True, True, True, carried=False),
        _r("joint", True, True, False, "not_lifted"),
        _r("joint", True, False, False, "dropped_in_lift"),
        _r("joint", False, False, False, "not_lifted"),
        _r("sequential", False, True, True),
        _r("sequential", True, True, False, "arm_collision"),
    ]
    s = summarize_replay(rs)
    g = s["all"]
    assert g["runs"] == 6
    assert g["alone"] == {"n": 6, "successes": 4, "rate": 4 / 6, "ci95": wilson_interval(4, 6)}
    assert g["in_scene"]["successes"] == 4 and g["arm"]["successes"] == 2
    assert g["arm_carried"]["successes"] == 1  # one arm grasp dropped in the transfer
    assert g["alone_x_arm_carried"]["success"] == {"success": 0, "failure": 4}
    assert g["alone_x_arm"] == {
        "success": {"success": 1, "failure": 3},
        "failure": {"success": 1, "failure": 1},
    }
    assert g["alone_x_in_scene"]["success"] == {"success": 3, "failure": 1}
    assert g["in_scene_x_arm"]["failure"] == {"success": 0, "failure": 2}
    assert g["arm_failure_x_alone_reason"] == {
        "not_lifted": {"success": 1, "not_lifted": 1},
        "dropped_in_lift": {"success": 1},
        "arm_collision": {"success": 1},
    }
    # every run, the grasps the arm held included (where a trial's release and the arm's
    # placement meet)
    assert g["failure_x_alone_reason"] == {
        "none": {"success": 1, "not_lifted": 1},
        "not_lifted": {"success": 1, "not_lifted": 1},
        "dropped_in_lift": {"success": 1},
        "arm_collision": {"success": 1},
    }
    assert set(s["methods"]) == {"joint", "sequential"}
    assert s["methods"]["joint"]["arm"]["successes"] == 1
    md = replay_markdown(s)
    assert "| all (6) | 4/6 = 67 % [" in md and "| (a) alone \\ (c) arm |" in md
    assert "| not_lifted | 1 | 1 |" in md
    assert "## Every executed run: its failure kind against the lone trial's reason" in md
    assert "| none | 1 | 1 |" in md


def test_without_in_scene_trials_b_is_not_run() -> None:
    s = summarize_replay([_r("joint", True, None, False, "not_lifted")])
    assert s["all"]["in_scene"] is None and "in_scene_x_arm" not in s["all"]
    assert "not run" in replay_markdown(s)
    back = ReplayResult.from_dict(_r("joint", True, None, True).to_dict())
    assert back.in_scene is None and back.alone.success


@pytest.mark.parametrize("b", [True, False])
def test_results_round_trip_through_json(b: bool) -> None:
    r = _r("sampling", False, b, True)
    assert ReplayResult.from_dict(r.to_dict()) == r
