"""The rearrangement benchmark's tasks (app.bench.rearrange): chained, listed in reverse."""

from __future__ import annotations

import pytest

from app.bench.rearrange import REACH_REGION, sequence_scene, sequence_tasks, summarize
from app.bench.scenes import PICK_TYPES, generate_scene
from app.planning.rearrange import parse_sequence


def test_chained_tasks_each_target_where_the_previous_object_stands() -> None:
    spec = sequence_scene(generate_scene(0, 0))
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


def test_a_scene_without_enough_movable_objects_is_not_eligible() -> None:
    spec = sequence_scene(generate_scene(0, 0))
    assert sequence_tasks(spec, len(spec.object_ids) + 1) is None


def test_the_summary_counts_unplanned_tasks_as_failures() -> None:
    def task(role, placed, failure):
        return {
            "role": role,
            "place_success": placed,
            "grasp_success": placed,
            "feasible": placed,
            "motion_ok": placed,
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
    assert s["by_role"]["third"]["failures"] == {"none": 1, "not_planned": 1}
