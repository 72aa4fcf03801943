"""The rearrangement benchmark's tasks (app.bench.rearrange): chained, listed in reverse."""

from __future__ import annotations

import math

import pytest

from app.bench.rearrange import (
    PICK_DISTANCE,
    REACH_REGION,
    in_pick_zone,
    results_markdown,
    sequence_scene,
    sequence_tasks,
    summarize,
)
from app.bench.scenes import PICK_TYPES, generate_scene
from app.planning.rearrange import parse_sequence


def _eligible_scene(k: int = 3):
    for i in range(20):
        spec = sequence_scene(generate_scene(0, i))
        if sequence_tasks(spec, k) is not None:
            return spec
    raise AssertionError("no eligible scene among the first 20")


def test_chained_tasks_each_target_where_the_previous_object_stands() -> None:
    spec = _eligible_scene()
    assert spec.place_region == REACH_REGION
    doc = sequence_tasks(spec, 3)
    assert doc is not None
    assert doc["roles"] == ["third", "refill", "gap"] and doc["order"] == "auto"
    picks = doc.pop("picks")
    doc.pop("roles")
    seq = parse_sequence(doc)
    assert len(seq.tasks) == 3
    gap = seq.tasks[2]
    assert (gap.target.x, gap.target.y) == (spec.target.x, spec.target.y)  # the scene's task
    chain = picks[::-1]  # gap, refill, third
    assert chain[0] == spec.pick
    for later, earlier in ((seq.tasks[1], chain[0]), (seq.tasks[0], chain[1])):
        pose = spec.object(earlier).pose
        assert (later.target.x, later.target.y) == pytest.approx((pose.x, pose.y))
    for oid in chain[1:]:
        assert spec.object(oid).spec.name in PICK_TYPES
    assert not set(chain) & set(spec.object_ids[:2])  # the gap's flankers stay
    for t in seq.tasks:
        assert REACH_REGION.contains(t.target.x, t.target.y)
    for oid in chain[1:]:
        pose = spec.object(oid).pose
        assert PICK_DISTANCE[0] <= math.hypot(pose.x, pose.y) <= PICK_DISTANCE[1]


def test_the_objects_moved_are_ones_the_camera_sees_within_the_arms_reach() -> None:
    # Scene 0 has a gelatin box 0.92 m from the base's axis (beyond the arm's grasps) and one
    # 0.51 m away: only the second may be moved, so three tasks are not possible, two are.
    spec = sequence_scene(generate_scene(0, 0))
    far = [o for o in spec.objects if not in_pick_zone(o.pose.x, o.pose.y)]
    assert any(o.spec.name in PICK_TYPES and o.id != spec.pick for o in far)
    assert sequence_tasks(spec, 3) is None
    doc = sequence_tasks(spec, 2)
    assert doc is not None
    moved = doc["picks"][0]
    assert in_pick_zone(spec.object(moved).pose.x, spec.object(moved).pose.y)
    # An object the camera does not see is never asked for: without it, no second task.
    seen = set(spec.object_ids) - {moved}
    assert sequence_tasks(spec, 2, seen=seen) is None
    assert sequence_tasks(spec, 2, seen=set(spec.object_ids)) == doc


def test_a_scene_without_enough_movable_objects_is_not_eligible() -> None:
    spec = _eligible_scene()
    assert sequence_tasks(spec, len(spec.object_ids) + 1) is None


def test_the_summary_counts_unplanned_tasks_as_failures() -> None:
    def task(role, placed, failure):
        return {
            "role": role,
            "place_success": placed,
            "grasp_success": placed,
            "feasible": placed,
            "motion_ok": placed,
            "executed": failure not in ("not_planned", "no_motion", "not_executed"),
            "failure": failure,
        }

    records = [
        {
            "status": "executed",
            "success": True,
            "order": [2, 1, 0],
            "seed": 0,
            "scene": "a",
            "tasks": [
                task("third", True, "none"),
                task("refill", True, "none"),
                task("gap", True, "none"),
            ],
        },
        {
            "status": "not_executed",
            "success": False,
            "order": [2, 1, 0],
            "seed": 0,
            "scene": "b",
            "tasks": [
                task("third", False, "not_planned"),
                task("refill", False, "no_motion"),
                task("gap", True, "not_executed"),
            ],
        },
        {
            "status": "not_eligible",
            "success": False,
            "order": None,
            "seed": 0,
            "scene": "c",
            "tasks": [],
        },
    ]
    s = summarize(records, 3)
    assert s["eligible"] == 2 and s["not_eligible"] == 1 and s["reordered"] == 2
    assert s["sequence_success"]["successes"] == 1 and s["sequence_success"]["n"] == 2
    lo, hi = s["sequence_success"]["ci95"]
    assert lo < 0.5 < hi
    assert s["task_place_success"]["successes"] == 4 and s["task_place_success"]["n"] == 6
    # of the tasks executed: scene a's three
    executed = s["task_place_success_executed"]
    assert executed["successes"] == 3 and executed["n"] == 3
    assert "of the tasks executed" in results_markdown(s)
    assert s["by_role"]["third"]["failures"] == {"none": 1, "not_planned": 1}


def test_the_summary_counts_release_failures_per_task() -> None:
    def task(role, failure, at_open, blocked, upright=True):
        ok = failure == "none"
        return {
            "role": role,
            "place_success": ok,
            "grasp_success": True,
            "feasible": True,
            "motion_ok": True,
            "executed": True,
            "failure": failure,
            "on_target_at_open": at_open,
            "upright_at_open": upright,
            "fingers_blocked": blocked,
        }

    records = [
        {
            "status": "executed",
            "success": False,
            "order": [1, 0],
            "seed": 0,
            "scene": "a",
            "tasks": [
                task("refill", "placed_off_target", True, [1]),  # put down right, dragged off
                task("gap", "none", True, []),
            ],
        },
        {
            "status": "executed",
            "success": False,
            "order": [1, 0],
            "seed": 0,
            "scene": "b",
            "tasks": [
                task("refill", "toppled", True, [], upright=False),  # tilted at the opening
                task("gap", "none", True, [2]),
            ],
        },
    ]
    s = summarize(records, 2)
    assert s["by_role"]["refill"]["release_failures"] == 1
    assert s["by_role"]["refill"]["fingers_blocked"] == 1
    assert s["by_role"]["gap"]["release_failures"] == 0
    assert s["by_role"]["gap"]["fingers_blocked"] == 1
    assert "gap 0, 1; refill 1, 1." in results_markdown(s)  # in ROLES order
