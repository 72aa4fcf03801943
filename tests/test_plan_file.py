"""Tests of app.plan_file: round trip, hash, and clear errors for broken files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from app.errors import InputError
from app.plan_file import PLAN_FORMAT, content_hash, read_plan, write_plan
from app.planning.planner import GraspSolution, PlaceSolution, PlanResult
from app.types import MOTION_PHASES, SE2, JointTrajectory, MotionSegment, PickPlaceMotion


def _result(feasible: bool = True) -> PlanResult:
    T = np.eye(4)
    T[:3, 3] = [0.5, 0.1, 0.2]
    T_move = np.eye(4)
    T_move[:3, 3] = [0.0, 0.3, 0.005]
    return PlanResult(
        method="joint",
        feasible=feasible,
        reason="" if feasible else "no feasible plan: upright violated by 0.0100",
        grasp=GraspSolution(np.linspace(-0.5, 0.5, 7), 0.3, T),
        place=PlaceSolution(np.linspace(0.5, -0.5, 7), np.array([0.6, 0.3, 0.1]), T_move @ T),
        p_grasp=0.8,
        p_place=0.7,
        p_joint=0.56,
        violations={"upright": 0.0 if feasible else 0.01, "height": 0.0},
        constraint_ok={"upright": feasible, "height": True},
        iterations=12,
        timings={"total": 1.5},
        T_move=T_move,
        start_feasible=np.array([feasible, False]),
        n_starts=2,
        target=SE2(0.6, 0.3, 0.1),
        alpha=2.0,
    )


def _motion() -> PickPlaceMotion:
    grip = {"close": "close", "lift": "hold", "transfer": "hold", "descend": "hold"}
    segs = []
    q = np.zeros(7)
    for i, phase in enumerate(MOTION_PHASES):
        tr = JointTrajectory.hold(q + 0.01 * i, 0.1 + 0.05 * i)
        backoff = 0.05 if phase == "retreat" else None
        segs.append(MotionSegment(phase, tr, grip.get(phase, "open"), 0.3, -0.2, backoff))
    return PickPlaceMotion(segs)


def _write(tmp_path, **kw):
    args = dict(
        scene="clutter-5-a",
        scene_kind="simulated",
        capture_digest="ab" * 32,
        pick_id="can1",
        result=_result(),
        motion=_motion(),
    )
    args.update(kw)
    return write_plan(tmp_path / "plan.json", **args)


def test_round_trip_rebuilds_the_motion_and_the_request(tmp_path):
    written = _write(tmp_path)
    pf = read_plan(tmp_path / "plan.json")
    assert pf.scene == "clutter-5-a" and pf.scene_kind == "simulated" and pf.pick_id == "can1"
    assert pf.method == "joint" and pf.target == SE2(0.6, 0.3, 0.1) and pf.alpha == 2.0
    assert pf.feasible and pf.result["p_joint"] == pytest.approx(0.56)
    assert np.array_equal(pf.T_move, _result().T_move)
    assert pf.content_hash == written.content_hash
    motion = _motion()
    assert [s.phase for s in pf.motion.segments] == list(MOTION_PHASES)
    for a, b in zip(pf.motion.segments, motion.segments, strict=True):
        assert a.gripper == b.gripper and a.preshape == b.preshape
        assert a.open_flex == b.open_flex == -0.2
        assert a.backoff_t == b.backoff_t == (0.05 if a.phase == "retreat" else None)
        for k in ("t", "q", "qd", "qdd"):
            assert np.array_equal(getattr(a.trajectory, k), getattr(b.trajectory, k))
    doc = json.loads((tmp_path / "plan.json").read_text())
    assert doc["format"] == PLAN_FORMAT and content_hash(doc) == doc["content_hash"]


def test_infeasible_plan_is_written_with_null_motion_and_the_reason(tmp_path):
    _write(tmp_path, result=_result(False), motion=None, motion_reason="infeasible plan")
    pf = read_plan(tmp_path / "plan.json")
    assert pf.motion is None and pf.motion_reason == "infeasible plan" and not pf.feasible
    assert "upright" in pf.result["reason"]


def _edit(tmp_path, change, rehash: bool):
    p = tmp_path / "plan.json"
    doc = json.loads(p.read_text())
    change(doc)
    if rehash:
        doc["content_hash"] = content_hash(doc)
    p.write_text(json.dumps(doc))
    return p


def test_a_modified_file_is_refused(tmp_path):
    _write(tmp_path)

    def nudge(doc):
        doc["motion"]["segments"][4]["q"][0][2] += 0.1

    p = _edit(tmp_path, nudge, rehash=False)
    with pytest.raises(InputError, match="modified") as e:
        read_plan(p)
    assert e.value.field == "content_hash"


@pytest.mark.parametrize(
    ("change", "field", "words"),
    [
        (lambda d: d.update(format="pnp-plan/1"), "format", "pnp-plan/2"),
        (lambda d: d.pop("T_move"), "T_move", "no 'T_move'"),
        (lambda d: d.update(T_move=[[1, 0, 0], [0, 1, 0]]), "T_move", "4x4"),
        (
            lambda d: d["motion"]["segments"][2].update(q=[[0.0] * 6]),
            "motion.segments[2].q",
            "shape",
        ),
        (
            lambda d: d["motion"]["segments"][1].update(phase="wiggle"),
            "motion.segments[1].phase",
            "wiggle",
        ),
        (lambda d: d["request"].pop("alpha"), "request.alpha", "missing"),
        (
            lambda d: d["motion"]["segments"][0].pop("open_flex"),
            "motion.segments[0].open_flex",
            "missing",
        ),
        (
            lambda d: d["motion"]["segments"][3].update(open_flex=-0.6),
            "motion.segments[3].open_flex",
            "outside",
        ),
        (
            lambda d: d["motion"]["segments"][-1].update(backoff_t=5.0),
            "motion.segments[7].backoff_t",
            "within the segment",
        ),
    ],
)
def test_broken_files_name_the_field(tmp_path, change, field, words):
    _write(tmp_path)
    p = _edit(tmp_path, change, rehash=True)
    with pytest.raises(InputError, match=words) as e:
        read_plan(p)
    assert e.value.field == field


def test_missing_and_non_json_files(tmp_path):
    with pytest.raises(InputError, match="no plan file") as e:
        read_plan(tmp_path / "nope.json")
    assert e.value.field == "path"
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(InputError, match="not a JSON plan file"):
        read_plan(tmp_path / "bad.json")
