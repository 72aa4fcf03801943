"""The task file, the sequence plan's content hash and the commit gate of a sequence."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from app.drivers.base import HOME_Q
from app.drivers.guard import LimitViolation
from app.drivers.trajectory_file import TrajectoryFileConfig, TrajectoryFileDriver
from app.errors import InputError
from app.plan_file import _motion_doc, content_hash
from app.sequence_file import (
    SEQUENCE_FORMAT,
    SequenceCommitRefused,
    SequenceSimulation,
    check_commit,
    commit_sequence,
    read_sequence,
    read_task_file,
    sequence_motions,
    write_sequence,
)
from app.types import MOTION_PHASES, JointTrajectory, MotionSegment, PickPlaceMotion

# --------------------------------------------------------------------------------------------
# Task file
# --------------------------------------------------------------------------------------------

YAML = """\
order: given
tasks:
  - {pick: {index: 2}, target: [0.55, -0.20, 0.0], alpha: 10}
  - pick: {point: [0.60, 0.10, 0.05]}
    target: [0.50, 0.15, 1.57]
    alpha: 5
"""


def test_task_files_in_yaml_and_json(tmp_path) -> None:
    y = tmp_path / "tasks.yaml"
    y.write_text(YAML)
    seq = read_task_file(y)
    assert seq.order == "given" and len(seq.tasks) == 2 and seq.tasks[1].alpha == 5.0
    j = tmp_path / "tasks.json"
    j.write_text(json.dumps(seq.to_dict()))
    assert read_task_file(j) == seq


@pytest.mark.parametrize(
    ("name", "text", "field", "words"),
    [
        ("t.yaml", "tasks: [\n", "tasks", "not valid YAML"),
        ("t.json", "{", "tasks", "not valid JSON"),
        ("t.txt", "{}", "tasks", ".yaml, .yml or .json"),
        ("t.yaml", YAML.replace("alpha: 5", "alpha: -5"), "tasks[1].alpha", "> 0"),
        ("t.yaml", YAML.replace("[0.55, -0.20, 0.0]", "[0.55]"), "tasks[0].target", "[x, y"),
    ],
)
def test_bad_task_files_say_what_and_where(tmp_path, name, text, field, words) -> None:
    p = tmp_path / name
    p.write_text(text)
    with pytest.raises(InputError) as exc:
        read_task_file(p)
    assert exc.value.field == field and words in str(exc.value)
    assert "\n" not in str(exc.value)
    with pytest.raises(InputError):
        read_task_file(tmp_path / "missing.yaml")


# --------------------------------------------------------------------------------------------
# Gate
# --------------------------------------------------------------------------------------------


def _motion(q: np.ndarray) -> PickPlaceMotion:
    """A motion that holds the arm at ``q`` in every phase (what the guard accepts)."""
    return PickPlaceMotion(
        [
            MotionSegment(
                p,
                JointTrajectory.hold(q, 0.2),
                "close" if p == "close" else "open" if p in ("open", "pre_grasp") else "hold",
                0.3,
            )
            for p in MOTION_PHASES
        ]
    )


def _doc(motions: list[PickPlaceMotion], targets: list[list[float]]) -> dict:
    doc = {
        "format": SEQUENCE_FORMAT,
        "scene": "clutter-5-a",
        "scene_kind": "simulated",
        "capture_digest": "0" * 64,
        "seed": 0,
        "request": {"tasks": [], "order": "auto"},
        "order": list(range(len(motions))),
        "needed_order": None,
        "dependencies": [],
        "conflicts": [],
        "steps": [
            {
                "step": k,
                "task": k,
                "pick": k,
                "pick_id": f"obj{k}",
                "request": {"method": "joint", "target": t, "alpha": 10.0},
                "result": {"feasible": True},
                "T_move": np.eye(4).tolist(),
                "motion": _motion_doc(m),
                "motion_reason": "",
            }
            for k, (m, t) in enumerate(zip(motions, targets, strict=True))
        ],
        "feasible": True,
        "created": "2026-12-15T00:00:00+00:00",
    }
    doc["content_hash"] = content_hash(doc)
    return doc


HOME = np.asarray(HOME_Q, dtype=np.float64)


@pytest.fixture()
def doc() -> dict:
    return _doc([_motion(HOME), _motion(HOME)], [[0.5, 0.1, 0.0], [0.6, 0.2, 0.0]])


def test_a_sequence_is_refused_unless_that_exact_sequence_passed_simulation(doc) -> None:
    h = doc["content_hash"]
    with pytest.raises(SequenceCommitRefused, match="has not passed a simulation"):
        check_commit(doc, [])
    with pytest.raises(SequenceCommitRefused, match="did not succeed"):
        check_commit(doc, [SequenceSimulation(h, False)])
    assert check_commit(doc, [SequenceSimulation(h, False), SequenceSimulation(h, True)]) == h
    # Another sequence (one target changed, hashed again): another hash, refused with the
    # first one's passed simulation.
    other = _doc([_motion(HOME), _motion(HOME)], [[0.5, 0.1, 0.0], [0.6, 0.25, 0.0]])
    assert other["content_hash"] != h
    with pytest.raises(SequenceCommitRefused, match="has not passed a simulation"):
        check_commit(other, [SequenceSimulation(h, True)])
    # The same sequence edited after planning (not hashed again): modified, refused.
    edited = copy.deepcopy(doc)
    edited["order"] = [1, 0]
    with pytest.raises(SequenceCommitRefused, match="modified"):
        check_commit(edited, [SequenceSimulation(h, True)])
    infeasible = copy.deepcopy(doc)
    infeasible["feasible"] = False
    infeasible["content_hash"] = content_hash(infeasible)
    with pytest.raises(SequenceCommitRefused, match="not feasible"):
        check_commit(infeasible, [SequenceSimulation(infeasible["content_hash"], True)])


def test_the_sequence_plan_file_round_trips_and_refuses_edits(tmp_path, doc) -> None:
    p = write_sequence(tmp_path / "sequence.json", doc)
    assert read_sequence(p) == doc
    motions = sequence_motions(doc)
    assert len(motions) == 2 and [s.phase for s in motions[0].segments] == list(MOTION_PHASES)
    bad = json.loads(p.read_text())
    bad["steps"][0]["pick_id"] = "other"
    p.write_text(json.dumps(bad))
    with pytest.raises(InputError) as exc:
        read_sequence(p)
    assert exc.value.field == "content_hash"


def test_the_driver_runs_a_passed_sequence_task_by_task(tmp_path, doc) -> None:
    driver = TrajectoryFileDriver(tmp_path / "out", TrajectoryFileConfig(initial_q=HOME_Q))
    driver.connect()
    with pytest.raises(SequenceCommitRefused):
        commit_sequence(driver, doc, [])
    assert not list((tmp_path / "out").glob("*.json"))  # nothing went to the robot
    seen = []
    results = commit_sequence(
        driver,
        doc,
        [SequenceSimulation(doc["content_hash"], True)],
        lambda k, p: seen.append((k, p.phase)),
    )
    assert len(results) == 2 and all(r.ok for r in results)
    assert {k for k, _ in seen} == {0, 1}
    n_traj = len(list((tmp_path / "out").glob("*-trajectory.json")))
    assert n_traj == 2 * len(MOTION_PHASES)


def test_the_guard_refuses_a_sequence_that_does_not_chain_before_anything_moves(tmp_path) -> None:
    q2 = HOME.copy()
    q2[0] += 0.3  # the second motion starts away from where the first ends
    doc = _doc([_motion(HOME), _motion(q2)], [[0.5, 0.1, 0.0], [0.6, 0.2, 0.0]])
    driver = TrajectoryFileDriver(tmp_path / "out", TrajectoryFileConfig(initial_q=HOME_Q))
    driver.connect()
    with pytest.raises(LimitViolation) as exc:
        commit_sequence(driver, doc, [SequenceSimulation(doc["content_hash"], True)])
    assert exc.value.field.startswith("motions[1].motion.segments[0]")
    assert not list((tmp_path / "out").glob("*.json"))
