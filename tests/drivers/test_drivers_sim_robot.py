"""The simulated robot: executes in SAPIEN faster than real time, reports progress, stops."""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np
import pytest
from drivers_traj import HOME, trapezoid

from app.drivers.base import (
    DriverError,
    ExecutionStatus,
    MotionProgress,
    RobotDriver,
    execute_motion,
)
from app.drivers.guard import LimitViolation
from app.drivers.sim_robot import SimRobotConfig, SimulatedRobotDriver, sample_trajectory
from app.robot.model import HAND_JOINT_NAMES
from app.types import JointTrajectory, MotionSegment, PickPlaceMotion

DQ = np.array([0.4, -0.25, 0.35, 0.45, -0.3, 0.3, 0.5])


@pytest.fixture
def driver():
    d = SimulatedRobotDriver(SimRobotConfig(real_time_factor=4.0))
    d.connect()
    yield d
    d.close()


def test_sample_trajectory_interpolates():
    tr = trapezoid(HOME, HOME + DQ)
    q, qd = sample_trajectory(tr, float(tr.t[5]))
    assert np.allclose(q, tr.q[5]) and np.allclose(qd, tr.qd[5])
    tm = 0.5 * (tr.t[5] + tr.t[6])
    q, qd = sample_trajectory(tr, float(tm))
    lo, hi = np.minimum(tr.q[5], tr.q[6]), np.maximum(tr.q[5], tr.q[6])
    assert np.all(q >= lo - 1e-9) and np.all(q <= hi + 1e-9)
    q, _ = sample_trajectory(tr, tr.duration + 1.0)
    assert np.allclose(q, tr.q[-1])


def test_executes_and_ends_at_last_point(driver):
    assert isinstance(driver, RobotDriver)
    s0 = driver.state()
    assert s0.connected and not s0.busy
    assert np.abs(s0.q - HOME).max() < 0.01  # settled at the start configuration
    tr = trapezoid(HOME, HOME + DQ)  # ~0.8 s
    wall0 = time.perf_counter()
    handle = driver.execute(tr)
    progress = [handle.progress()]
    mid_q = None
    while not handle.wait(0.01):
        progress.append(handle.progress())
        if mid_q is None and 0.3 < progress[-1] < 0.7:
            st = driver.state()
            assert st.busy
            mid_q = st.q
    wall = time.perf_counter() - wall0
    res = handle.result()
    progress.append(handle.progress())
    assert res.status is ExecutionStatus.COMPLETED and res.ok
    assert progress[0] < 0.2 and progress[-1] == 1.0
    assert np.all(np.diff(progress) >= 0.0)
    assert len(set(progress)) >= 4  # it was really reported along the way
    # paced at 4x real time: not instant, not real time
    assert 0.7 * tr.duration / 4 < wall < tr.duration
    # the simulated joints moved: state mid-run between the ends, at the end on the last point
    assert mid_q is not None and np.abs(mid_q - HOME).max() > 0.05
    st = driver.state()
    assert not st.busy and st.time >= s0.time + tr.duration
    assert np.abs(st.q - tr.q[-1]).max() < 0.01
    assert res.final_error is not None and res.final_error < 0.01
    assert res.tracking_error is not None and 0.0 < res.tracking_error < 0.05
    assert np.allclose(res.final_state.q, st.q, atol=1e-3)


def test_stop_mid_run_holds_position():
    d = SimulatedRobotDriver(SimRobotConfig(real_time_factor=2.0))
    d.connect()
    try:
        tr = trapezoid(HOME, HOME + 2 * DQ, vel_scale=0.5)  # ~2.2 s simulated, ~1.1 s wall
        handle = d.execute(tr)
        with pytest.raises(DriverError):
            d.execute(tr)  # busy
        with pytest.raises(DriverError):
            d.gripper_close()
        while handle.progress() < 0.25:
            time.sleep(0.01)
        t_stop = time.perf_counter()
        handle.cancel()
        stop_wall = time.perf_counter() - t_stop
        assert handle.done and stop_wall < 0.3  # halted promptly
        res = handle.result()
        assert res.status is ExecutionStatus.STOPPED and not res.ok
        assert "stopped at t=" in res.reason
        assert 0.2 * tr.duration < res.executed_s < 0.8 * tr.duration
        assert handle.progress() < 0.9
        q_stop = d.state().q
        assert np.abs(q_stop - tr.q[-1]).max() > 0.1  # it did not finish the move
        assert np.abs(q_stop - HOME).max() > 0.02  # but it had moved
        # it holds: the hand moves (simulation steps) while the arm stays put
        d.gripper_close()
        st = d.state()
        assert st.gripper_closed and np.abs(st.q - q_stop).max() < 0.005
        # the next trajectory must start where it stopped
        with pytest.raises(LimitViolation):
            d.execute(tr)
        back = d.execute(trapezoid(q_stop, HOME)).result()
        assert back.ok and np.abs(d.state().q - HOME).max() < 0.01
    finally:
        d.close()
    assert not d.state().connected


def test_stop_from_another_thread_and_gripper():
    d = SimulatedRobotDriver(SimRobotConfig(real_time_factor=3.0))
    d.connect()
    try:
        d.gripper_preshape(1.0)
        st = d.state()
        assert abs(st.preshape - 1.0) < 0.05 and not st.gripper_closed
        tr = trapezoid(HOME, HOME + DQ, vel_scale=0.4)
        handle = d.execute(tr)
        threading.Timer(0.1, d.stop).start()
        assert handle.wait(2.0)
        assert handle.result().status is ExecutionStatus.STOPPED
        assert not d.state().busy
    finally:
        d.close()


def test_refuses_bad_trajectories(driver):
    t0 = driver.state().time
    with pytest.raises(LimitViolation) as info:
        driver.execute(trapezoid(HOME + 0.1, HOME + DQ))
    assert info.value.kind == "start"
    fast = trapezoid(HOME, HOME + 3 * DQ, vel_scale=1.5, acc_scale=0.9)
    with pytest.raises(LimitViolation):
        driver.execute(fast)
    st = driver.state()
    assert not st.busy and st.time == t0
    with pytest.raises(DriverError):
        SimulatedRobotDriver().execute(trapezoid(HOME, HOME + DQ))  # not connected


def _motion(preshape: float, open_flex: float = 0.0) -> PickPlaceMotion:
    q_pre = HOME + np.array([0.3, 0.1, 0.0, 0.2, 0.0, -0.1, 0.2])
    q_grasp = q_pre + np.array([0.0, 0.1, 0.0, 0.1, 0.0, 0.0, 0.0])
    q_place = q_pre + np.array([-0.6, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    segs = [
        ("pre_grasp", trapezoid(HOME, q_pre), "open"),
        ("approach", trapezoid(q_pre, q_grasp), "open"),
        ("close", JointTrajectory.hold(q_grasp, 0.1), "close"),
        ("lift", trapezoid(q_grasp, q_pre), "hold"),
        ("transfer", trapezoid(q_pre, q_place), "hold"),
        ("open", JointTrajectory.hold(q_place, 0.1), "open"),
        ("retreat", trapezoid(q_place, HOME), "open"),
    ]
    return PickPlaceMotion([MotionSegment(p, tr, g, preshape, open_flex) for p, tr, g in segs])


def test_execute_motion_runs_segments_with_gripper():
    d = SimulatedRobotDriver(SimRobotConfig(real_time_factor=None))
    d.connect()
    try:
        motion = _motion(0.8)
        seen: list[MotionProgress] = []
        closed_in: dict[str, bool] = {}

        def on_progress(p: MotionProgress) -> None:
            seen.append(p)
            closed_in[p.phase] = d.state().gripper_closed

        res = execute_motion(d, motion, on_progress)
        assert res.ok, res.reason
        assert res.tracking_error is not None and res.tracking_error < 0.05
        assert abs(res.executed_s - motion.duration) < 1e-6
        st = d.state()
        assert np.abs(st.q - HOME).max() < 0.01
        assert not st.gripper_closed and abs(st.preshape - 0.8) < 0.05
        overall = [p.overall for p in seen]
        assert overall[-1] == pytest.approx(1.0)
        assert np.all(np.diff(overall) >= -1e-12)
        ends = [p.segment for p in seen if p.segment_progress == 1.0]
        assert list(dict.fromkeys(ends)) == list(range(len(motion.segments)))
        assert closed_in["approach"] is False and closed_in["lift"] is True
        assert closed_in["transfer"] is True and closed_in["retreat"] is False

        # a motion with a gap between segments is refused before anything moves
        bad = _motion(0.8)
        bad.segments[4] = MotionSegment(
            "transfer", trapezoid(HOME, HOME + DQ), "hold", 0.8
        )  # starts at HOME, not where lift ends
        t0 = d.state().time
        with pytest.raises(LimitViolation) as info:
            execute_motion(d, bad)
        assert "segments[4]" in info.value.field and info.value.kind == "start"
        assert d.state().time == t0
    finally:
        d.close()


def test_execute_motion_opens_the_hand_to_the_segments_flex():
    from app.robot.model import HAND_DRIVES

    d = SimulatedRobotDriver(SimRobotConfig(real_time_factor=None))
    d.connect()
    try:
        f = HAND_DRIVES.proximal_spread
        res = execute_motion(d, _motion(0.8, f))
        assert res.ok, res.reason
        st = d.state()
        assert not st.gripper_closed and st.open_flex == pytest.approx(f)
        robot = d._robot
        prox = [robot.joint_names.index(n) for n in HAND_JOINT_NAMES[2:5]]
        assert np.allclose(robot.qpos()[prox], f, atol=0.02)
        # and back to a straight open hand: the stop follows
        d.gripper_open(HAND_DRIVES.proximal_open)
        assert np.allclose(robot.qpos()[prox], HAND_DRIVES.proximal_open, atol=0.02)
        assert robot.joint_info(HAND_JOINT_NAMES[2]).lower == pytest.approx(0.0)
    finally:
        d.close()


class _StuckFingerDriver(SimulatedRobotDriver):
    """The simulated robot with a flex sensor that reports finger 1 stopped at 0.6 rad (an
    object would stop it; this world holds none), recording the hand commands and the
    trajectories (their durations) it is given."""

    def __init__(self, config: SimRobotConfig) -> None:
        super().__init__(config)
        self.calls: list = []

    def state(self):
        st = super().state()
        flex = None if st.finger_flex is None else np.array([0.6, *st.finger_flex[1:]])
        return dataclasses.replace(st, finger_flex=flex)

    def gripper_hold(self) -> None:
        self.calls.append("hold")
        super().gripper_hold()

    def gripper_open(self, open_flex=None) -> None:
        self.calls.append("open")
        super().gripper_open(open_flex)

    def execute(self, trajectory):
        self.calls.append(trajectory.duration)
        return super().execute(trajectory)


def test_a_finger_stopped_at_the_release_makes_the_retreat_back_off_and_open_again():
    from app.robot.model import HAND_DRIVES

    motion = _motion(0.8, HAND_DRIVES.proximal_release)
    retreat = motion.segments[-1]
    # The retreat as the motion builds it: the back-off and the rest, each from rest to rest.
    q_place = retreat.trajectory.q[0]
    q_back = q_place + 0.2 * (HOME - q_place)
    first = trapezoid(q_place, q_back)
    t_b = first.duration
    retreat = dataclasses.replace(
        retreat, trajectory=first.then(trapezoid(q_back, HOME)), backoff_t=t_b
    )
    motion.segments[-1] = retreat
    d = _StuckFingerDriver(SimRobotConfig(real_time_factor=None))
    d.connect()
    try:
        assert d.state().finger_flex.shape == (3,)
        res = execute_motion(d, motion)
        assert res.ok, res.reason
        assert res.executed_s == pytest.approx(motion.duration)
        # held, backed off for backoff_t, opened again, then the rest of the retreat
        i = d.calls.index("hold")
        assert d.calls[i + 1] == pytest.approx(t_b)
        assert d.calls[i + 2] == "open"
        assert d.calls[i + 3] == pytest.approx(retreat.trajectory.duration - t_b)
        assert d.calls.count("hold") == 1
        assert np.abs(d.state().q - HOME).max() < 0.01
        # A segment without a back-off time runs whole, stopped finger or not.
        d.calls.clear()
        back = _motion(0.8, HAND_DRIVES.proximal_release)
        back.segments[0] = MotionSegment(
            "pre_grasp", trapezoid(d.state().q, back.segments[0].trajectory.q[-1]), "open", 0.8
        )
        assert execute_motion(d, back).ok
        assert "hold" not in d.calls
    finally:
        d.close()


class _FlexRecordingDriver(SimulatedRobotDriver):
    """The simulated robot recording the proximal flex targets it sets while the hand moves."""

    def __init__(self, config: SimRobotConfig) -> None:
        super().__init__(config)
        self.flex: list[np.ndarray] = []

    def _step(self, q_target, qd_target) -> None:
        super()._step(q_target, qd_target)
        self.flex.append(self.state().finger_flex.copy())


def test_the_hand_opens_every_finger_from_where_it_is():
    from app.robot.model import HAND_DRIVES

    d = _FlexRecordingDriver(SimRobotConfig(real_time_factor=None))
    d.connect()
    try:
        prox = list(HAND_JOINT_NAMES[2:5])
        with d._lock:  # finger 2 held at 1.0 rad, as an object would stop it; 1 and 3 open
            d._robot.set_targets(np.array([0.0, 1.0, 0.0]), np.zeros(3), prox)
            d._steps(240)
        assert d.state().finger_flex[1] == pytest.approx(1.0, abs=0.05)
        d.flex.clear()
        d.gripper_hold()
        d.gripper_open(HAND_DRIVES.proximal_release)
        flex = np.array(d.flex)
        # Fingers 1 and 3 never close on the way (a ramp from the fingers' mean would have
        # closed them toward 0.33 rad first); finger 2 opens from where it was.
        assert flex[:, [0, 2]].max() < 0.05
        assert np.allclose(flex[-1], HAND_DRIVES.proximal_release, atol=0.03)
    finally:
        d.close()
