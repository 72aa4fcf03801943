"""The trajectory-file driver: ROS 2-shaped JSON trajectories, gripper records, the guard."""

from __future__ import annotations

import json

import numpy as np
import pytest
from drivers_traj import HOME, trapezoid

from app.drivers.base import DriverError, ExecutionStatus, RobotDriver, execute_motion
from app.drivers.guard import LimitViolation
from app.drivers.trajectory_file import (
    TrajectoryFileConfig,
    TrajectoryFileDriver,
    ros_duration,
)
from app.errors import InputError
from app.robot.model import ARM_JOINT_NAMES
from app.types import JointTrajectory, MotionSegment, PickPlaceMotion

DQ = np.array([0.4, -0.25, 0.35, 0.45, -0.3, 0.3, 0.5])


def _stamp_ok(d: dict) -> bool:
    return (
        set(d) == {"sec", "nanosec"}
        and isinstance(d["sec"], int)
        and isinstance(d["nanosec"], int)
        and 0 <= d["nanosec"] < 1_000_000_000
    )


def test_ros_duration():
    assert ros_duration(0.0) == {"sec": 0, "nanosec": 0}
    assert ros_duration(1.25) == {"sec": 1, "nanosec": 250_000_000}
    assert ros_duration(1.9999999999) == {"sec": 2, "nanosec": 0}


def test_writes_ros2_joint_trajectory(tmp_path):
    d = TrajectoryFileDriver(tmp_path / "out", TrajectoryFileConfig(frame_id="iiwa_base"))
    assert isinstance(d, RobotDriver)
    with pytest.raises(DriverError):
        d.execute(trapezoid(HOME, HOME + DQ))  # not connected
    d.connect()
    tr = trapezoid(HOME, HOME + DQ)
    handle = d.execute(tr)
    assert handle.done and handle.progress() == 1.0
    res = handle.result()
    assert res.status is ExecutionStatus.COMPLETED and res.tracking_error is None
    files = sorted((tmp_path / "out").iterdir())
    assert [f.name for f in files] == ["000001-trajectory.json"]
    msg = json.loads(files[0].read_text())
    assert set(msg) == {"header", "joint_names", "points"}
    assert set(msg["header"]) == {"stamp", "frame_id"} and msg["header"]["frame_id"] == "iiwa_base"
    assert _stamp_ok(msg["header"]["stamp"]) and msg["header"]["stamp"]["sec"] > 1_600_000_000
    assert msg["joint_names"] == list(ARM_JOINT_NAMES)
    assert len(msg["points"]) == len(tr.t)
    times = []
    for k, p in enumerate(msg["points"]):
        keys = {"positions", "velocities", "accelerations", "effort", "time_from_start"}
        assert set(p) == keys
        assert len(p["positions"]) == len(p["velocities"]) == len(p["accelerations"]) == 7
        assert _stamp_ok(p["time_from_start"])
        times.append(p["time_from_start"]["sec"] + 1e-9 * p["time_from_start"]["nanosec"])
        assert np.allclose(p["positions"], tr.q[k]) and np.allclose(p["velocities"], tr.qd[k])
    assert times[0] == 0.0 and np.all(np.diff(times) > 0.0)
    assert times[-1] == pytest.approx(tr.duration, abs=1e-9)
    st = d.state()  # follows the last point written
    assert np.allclose(st.q, tr.q[-1]) and st.time == pytest.approx(tr.duration)
    assert not list((tmp_path / "out").glob(".*.tmp"))  # written atomically, nothing left over


def test_refuses_trajectory_away_from_state(tmp_path):
    d = TrajectoryFileDriver(tmp_path)
    d.connect()
    d.execute(trapezoid(HOME, HOME + DQ))
    # the robot is now at HOME + DQ: a trajectory from HOME starts 0.5 rad away
    with pytest.raises(LimitViolation) as info:
        d.execute(trapezoid(HOME, HOME - DQ))
    assert info.value.kind == "start" and "lbr_iiwa_joint_7" in str(info.value)
    fast = trapezoid(HOME + DQ, HOME, vel_scale=1.6, acc_scale=4.0)
    with pytest.raises(LimitViolation):
        d.execute(fast)
    assert len(list(tmp_path.glob("*.json"))) == 1  # nothing written for refused ones
    d.execute(trapezoid(HOME + DQ, HOME))
    assert sorted(p.name for p in tmp_path.glob("*.json"))[-1] == "000002-trajectory.json"


def test_gripper_records_and_numbering(tmp_path):
    d = TrajectoryFileDriver(tmp_path)
    d.connect()
    d.gripper_preshape(0.7)
    d.execute(trapezoid(HOME, HOME + DQ))
    d.gripper_close()
    d.gripper_open()
    d.stop()
    with pytest.raises(InputError) as info:
        d.gripper_preshape(2.0)
    assert "preshape" in str(info.value)
    names = sorted(p.name for p in tmp_path.glob("*.json"))
    assert names == [
        "000001-gripper.json",
        "000002-trajectory.json",
        "000003-gripper.json",
        "000004-gripper.json",
        "000005-stop.json",
    ]
    recs = [json.loads((tmp_path / n).read_text()) for n in names if "trajectory" not in n]
    assert [r["command"] for r in recs] == ["preshape", "close", "open", "stop"]
    assert [r["sequence"] for r in recs] == [1, 3, 4, 5]
    assert all(_stamp_ok(r["stamp"]) for r in recs)
    assert recs[0]["preshape"] == pytest.approx(0.7)
    assert recs[0]["joint_names"] == ["reflex_preshape_1", "reflex_preshape_2"]
    assert not d.state().gripper_closed and d.state().preshape == pytest.approx(0.7)

    # a new session in the same folder continues the numbering and the arm from the last file
    d.close()
    d2 = TrajectoryFileDriver(tmp_path)
    d2.connect()
    assert np.allclose(d2.state().q, HOME + DQ)
    d2.gripper_close()
    assert (tmp_path / "000006-gripper.json").is_file()


def test_execute_motion_writes_commands_in_order(tmp_path):
    d = TrajectoryFileDriver(tmp_path)
    d.connect()
    q1, q2 = HOME + 0.5 * DQ, HOME + DQ
    segs = [
        MotionSegment("pre_grasp", trapezoid(HOME, q1), "open", 0.6),
        MotionSegment("approach", trapezoid(q1, q2), "open", 0.6),
        MotionSegment("close", JointTrajectory.hold(q2, 0.2), "close", 0.6),
        MotionSegment("lift", trapezoid(q2, q1), "hold", 0.6),
        MotionSegment("open", JointTrajectory.hold(q1, 0.2), "open", 0.6),
        MotionSegment("retreat", trapezoid(q1, HOME), "open", 0.6),
    ]
    res = execute_motion(d, PickPlaceMotion(segs))
    assert res.ok and res.phase == "retreat"
    kinds = []
    for p in sorted(tmp_path.glob("*.json")):
        rec = json.loads(p.read_text())
        kinds.append(rec.get("command", "trajectory"))
    assert kinds == [
        "preshape",  # before pre_grasp (and so before the approach)
        "trajectory",
        "trajectory",
        "close",
        "trajectory",
        "trajectory",
        "open",
        "trajectory",
        "trajectory",
    ]
    # an unknown gripper command is refused before anything is written
    n = len(kinds)
    bad = [MotionSegment("pre_grasp", trapezoid(HOME, q1), "squeeze", 0.6)]
    with pytest.raises(InputError) as info:
        execute_motion(d, PickPlaceMotion(bad))
    assert "segments[0].gripper" in str(info.value)
    assert len(list(tmp_path.glob("*.json"))) == n


def test_a_spread_open_hand_is_commanded_before_the_approach_and_at_the_release(tmp_path):
    from dataclasses import replace

    from app.robot.model import HAND_DRIVES

    d = TrajectoryFileDriver(tmp_path)
    d.connect()
    q1, q2 = HOME + 0.5 * DQ, HOME + DQ
    f = HAND_DRIVES.proximal_spread
    segs = [
        MotionSegment("pre_grasp", trapezoid(HOME, q1), "open", 0.6, f),
        MotionSegment("approach", trapezoid(q1, q2), "open", 0.6, f),
        MotionSegment("close", JointTrajectory.hold(q2, 0.2), "close", 0.6, f),
        MotionSegment("open", JointTrajectory.hold(q2, 0.2), "open", 0.6, f),
        MotionSegment("retreat", trapezoid(q2, HOME), "open", 0.6, f),
    ]
    assert execute_motion(d, PickPlaceMotion(segs)).ok
    grips = [json.loads(p.read_text()) for p in sorted(tmp_path.glob("*-gripper.json"))]
    assert [g["command"] for g in grips] == ["open", "preshape", "close", "open"]
    assert all(g["open_flex"] == pytest.approx(f) for g in grips)
    assert d.state().open_flex == pytest.approx(f)
    # Out of the hand's open range: refused before anything is written, naming the segment.
    n = len(list(tmp_path.glob("*.json")))
    bad = [replace(segs[0], open_flex=0.3)]
    with pytest.raises(InputError) as info:
        execute_motion(d, PickPlaceMotion(bad))
    assert info.value.field == "motion.segments[0].open_flex"
    assert len(list(tmp_path.glob("*.json"))) == n


def test_bad_config(tmp_path):
    with pytest.raises(InputError) as info:
        TrajectoryFileDriver(tmp_path, TrajectoryFileConfig(initial_q=(0.0,) * 6)).connect()
    assert "initial_q" in str(info.value)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(InputError) as info:
        TrajectoryFileDriver(blocker / "sub").connect()
    assert "out_dir" in str(info.value)
