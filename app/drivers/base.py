"""The robot driver interface: what the workstation needs from a robot to run a plan.

A driver moves the 7 arm joints along a :class:`app.types.JointTrajectory` and commands the
Reflex hand (preshape, close, open). Every trajectory passes a :class:`app.drivers.guard.LimitGuard`
before a driver runs it. Implementations: :class:`app.drivers.sim_robot.SimulatedRobotDriver`
(SAPIEN) and :class:`app.drivers.trajectory_file.TrajectoryFileDriver` (ROS 2-shaped JSON files
for an external executor).

Joint order of every arm vector is ``app.robot.model.ARM_JOINT_NAMES``; radians, seconds.
"""

from __future__ import annotations

import enum
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from app.drivers.guard import LimitGuard
from app.errors import InputError, PnpError, check_range
from app.robot.model import (
    ARM_HOME_Q,
    ARM_JOINT_NAMES,
    ARM_Q_MAX,
    ARM_Q_MIN,
    HAND,
    HAND_DRIVES,
    check_open_flex,
)
from app.types import MOTION_PHASES, JointTrajectory, PickPlaceMotion

__all__ = [
    "GRIPPER_COMMANDS",
    "HOME_Q",
    "DriverError",
    "DriverResult",
    "ExecutionHandle",
    "ExecutionStatus",
    "MotionProgress",
    "RobotDriver",
    "RobotState",
    "check_arm_q",
    "check_preshape",
    "execute_motion",
    "execute_sequence",
]

#: The start configuration of the drivers: the robot model's ready pose, where motions start.
HOME_Q: tuple[float, ...] = ARM_HOME_Q

#: The gripper commands a :class:`app.types.MotionSegment` may carry.
GRIPPER_COMMANDS: tuple[str, ...] = ("open", "close", "hold")


class DriverError(PnpError):
    """The driver cannot do what was asked now (not connected, busy executing, closed)."""


class ExecutionStatus(enum.Enum):
    """How an execution ended."""

    COMPLETED = "completed"
    STOPPED = "stopped"
    FAILED = "failed"


@dataclass(frozen=True)
class RobotState:
    """A snapshot of the robot.

    Attributes:
        q: ``(7,)`` arm joint positions (rad), ``ARM_JOINT_NAMES`` order.
        qd: ``(7,)`` arm joint velocities (rad/s).
        preshape: finger spread of the hand (rad, in [0, pi/2]).
        gripper_closed: the last hand command was a close.
        open_flex: the proximal flex the hand opens to (rad: ``HAND_DRIVES.proximal_open``
            straight, down to ``HAND_DRIVES.proximal_spread`` spread), the last one commanded.
        connected: :meth:`RobotDriver.connect` succeeded and :meth:`RobotDriver.close` was not
            called since.
        busy: a trajectory is being executed.
        time: seconds on the driver's clock (simulated time for the simulator, the planned
            timeline of everything written for the file driver).
        finger_flex: ``(3,)`` the fingers' measured proximal flex (rad, fingers 1-3), or None
            where the driver cannot measure it (the file driver): a finger the object stopped
            while the hand opened (:meth:`app.robot.model.HandDrives.blocked`) makes the retreat
            back off before the hand opens again (:func:`execute_motion`).
    """

    q: np.ndarray
    qd: np.ndarray
    preshape: float
    gripper_closed: bool
    open_flex: float
    connected: bool
    busy: bool
    time: float
    finger_flex: np.ndarray | None = None


@dataclass(frozen=True)
class DriverResult:
    """The outcome of an execution (one trajectory, or a whole motion).

    Attributes:
        status: completed, stopped (by :meth:`RobotDriver.stop` / :meth:`ExecutionHandle.cancel`)
            or failed.
        reason: what happened, for a person ("stopped at t=0.42 s of 1.50 s", the failure).
        final_state: the robot state when the execution ended.
        tracking_error: largest ``|q_measured - q_commanded|`` over joints and samples (rad), or
            None when the driver has no joint feedback.
        final_error: largest ``|q_final - q_last_point|`` over joints (rad) at the end of a
            completed execution, or None (no feedback, or not completed).
        executed_s: seconds of the trajectory (or motion) that were executed.
        phase: for a motion, the phase the execution ended in; "" for a single trajectory.
    """

    status: ExecutionStatus
    reason: str
    final_state: RobotState
    tracking_error: float | None = None
    final_error: float | None = None
    executed_s: float = 0.0
    phase: str = ""

    @property
    def ok(self) -> bool:
        return self.status is ExecutionStatus.COMPLETED


class ExecutionHandle:
    """A running (or finished) execution, shared by the driver (which reports into it) and the
    caller (who watches or cancels it). Thread-safe.

    Drivers create one with a ``cancel`` callback, update it with :meth:`report_progress` and
    finish it exactly once with :meth:`finish`.
    """

    def __init__(self, duration: float, cancel: Callable[[], None] | None = None) -> None:
        self.duration = float(duration)
        self._cancel_cb = cancel
        self._lock = threading.Lock()
        self._progress = 0.0
        self._done = threading.Event()
        self._result: DriverResult | None = None

    # ------------------------------------------------------------ caller side

    def progress(self) -> float:
        """Fraction of the trajectory's duration executed, in [0, 1]."""
        with self._lock:
            return self._progress

    @property
    def done(self) -> bool:
        return self._done.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the execution ends or ``timeout`` seconds pass; True when it ended."""
        return self._done.wait(timeout)

    def result(self, timeout: float | None = None) -> DriverResult:
        """The outcome; waits up to ``timeout`` s (forever by default) for the end."""
        if not self._done.wait(timeout):
            raise DriverError(f"the execution did not finish within {timeout} s")
        assert self._result is not None
        return self._result

    def cancel(self) -> None:
        """Ask the driver to stop this execution (no-op once it is done)."""
        if not self.done and self._cancel_cb is not None:
            self._cancel_cb()

    # ------------------------------------------------------------ driver side

    def report_progress(self, fraction: float) -> None:
        with self._lock:
            self._progress = float(min(1.0, max(self._progress, fraction, 0.0)))

    def finish(self, result: DriverResult) -> None:
        with self._lock:
            if self._result is not None:
                raise RuntimeError("an execution handle can be finished only once")
            if result.status is ExecutionStatus.COMPLETED:
                self._progress = 1.0
            self._result = result
        self._done.set()


@runtime_checkable
class RobotDriver(Protocol):
    """What a robot must offer to run a plan. Arm vectors are ``(7,)`` in ``ARM_JOINT_NAMES``
    order. Gripper commands block until the hand has moved; :meth:`execute` returns at once."""

    def connect(self) -> None:
        """Open the connection (build the simulation, create the output folder, ...)."""

    def state(self) -> RobotState:
        """The current state."""

    def execute(self, trajectory: JointTrajectory) -> ExecutionHandle:
        """Guard ``trajectory`` (limits, start state) and start running it.

        Raises:
            LimitViolation: the trajectory breaks a limit or starts away from the robot.
            DriverError: not connected, or already executing.
        """

    def stop(self) -> None:
        """Halt the arm promptly (it holds its position); the running execution ends stopped."""

    def gripper_preshape(self, s: float) -> None:
        """Set the finger spread ``s`` (rad, in [0, pi/2])."""

    def gripper_close(self) -> None:
        """Close the fingers."""

    def gripper_open(self, open_flex: float | None = None) -> None:
        """Open the fingers to the proximal flex ``open_flex`` (rad, checked by
        :func:`app.robot.model.check_open_flex`; ``None``: the last one commanded), keeping the
        preshape."""

    def gripper_hold(self) -> None:
        """Hold every finger where it is now, without squeezing (the release's back-off)."""

    def close(self) -> None:
        """Stop and release everything; the driver is disconnected afterwards."""


def check_preshape(s: float, field: str = "preshape") -> float:
    """``s`` as a float within the hand's preshape range, or an InputError."""
    return check_range(s, *HAND.preshape_range, field, "preshape")


def check_arm_q(q, field: str = "q") -> np.ndarray:
    """``q`` as a ``(7,)`` float array of finite joints within the iiwa limits, or an
    InputError naming the joint."""
    q0 = np.asarray(q, dtype=np.float64)
    if q0.shape != (7,) or not np.all(np.isfinite(q0)):
        raise InputError(field, f"expected 7 finite joint values, got {q0.shape}")
    if np.any(q0 < ARM_Q_MIN) or np.any(q0 > ARM_Q_MAX):
        j = int(np.argmax((q0 < ARM_Q_MIN) | (q0 > ARM_Q_MAX)))
        raise InputError(
            field,
            f"joint {ARM_JOINT_NAMES[j]} at {q0[j]:.3f} rad is outside "
            f"[{ARM_Q_MIN[j]:.3f}, {ARM_Q_MAX[j]:.3f}] rad",
        )
    return q0


# --------------------------------------------------------------------------------------------
# Running a whole pick-and-place motion
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MotionProgress:
    """Where :func:`execute_motion` is.

    Attributes:
        phase: the phase being executed.
        segment: its index in the motion.
        segment_progress: fraction of this segment's trajectory done, [0, 1].
        overall: fraction of the whole motion's duration done, [0, 1].
    """

    phase: str
    segment: int
    segment_progress: float
    overall: float


def _validate_motion(motion: PickPlaceMotion, start_q: np.ndarray, guard: LimitGuard) -> None:
    if not motion.segments:
        raise InputError("motion.segments", "the motion has no segments")
    q_prev = start_q
    for i, seg in enumerate(motion.segments):
        f = f"motion.segments[{i}]"
        if seg.phase not in MOTION_PHASES:
            raise InputError(f"{f}.phase", f"unknown phase {seg.phase!r}; known: {MOTION_PHASES}")
        if seg.gripper not in GRIPPER_COMMANDS:
            raise InputError(
                f"{f}.gripper",
                f"unknown gripper command {seg.gripper!r}; known: {GRIPPER_COMMANDS}",
            )
        check_preshape(seg.preshape, f"{f}.preshape")
        check_open_flex(seg.open_flex, f"{f}.open_flex")
        guard.check(seg.trajectory, q_prev, field=f"{f}.trajectory ({seg.phase})")
        q_prev = np.asarray(seg.trajectory.q, dtype=np.float64)[-1]


def execute_motion(
    driver: RobotDriver,
    motion: PickPlaceMotion,
    on_progress: Callable[[MotionProgress], None] | None = None,
    *,
    guard: LimitGuard | None = None,
    poll_s: float = 0.02,
) -> DriverResult:
    """Run the segments of ``motion`` in order on a connected ``driver``.

    Every segment's trajectory is guarded first (limits, and each segment starting where the
    previous one ends, the first where the robot is), so a bad segment is refused before the arm
    moves at all. Then, per segment, the gripper command is issued before its trajectory runs:
    ``"open"`` opens a closed hand (or one open to another flex) to the segment's ``open_flex``
    and sets the segment's preshape (so the preshape is in place
    before the approach), ``"close"`` closes the hand, ``"hold"`` keeps it closed. After the
    ``"open"`` phase, a finger the object stopped (``RobotState.finger_flex``, where the driver
    measures it) makes the retreat hold the fingers where they are (:meth:`RobotDriver.
    gripper_hold`) for its first ``backoff_t`` seconds, open the hand again there and go on, as
    the executor and the grasp trials release.

    Args:
        on_progress: called from this thread with a :class:`MotionProgress` about every
            ``poll_s`` seconds while a segment runs, and once at its end.
        guard: the :class:`app.drivers.guard.LimitGuard` to check with (default settings).
    Returns:
        The :class:`DriverResult` of the whole motion: completed when every segment completed,
        otherwise the stopped or failed segment's result with ``phase`` naming it. Its
        ``tracking_error`` is the largest over the segments run.
    Raises:
        LimitViolation / InputError: a segment is invalid (nothing has moved).
    """
    guard = guard or LimitGuard()
    start = driver.state()
    if not start.connected:
        raise DriverError("the driver is not connected: call connect() first")
    _validate_motion(motion, np.asarray(start.q, dtype=np.float64), guard)

    total = max(motion.duration, 1e-9)
    done_s = 0.0
    worst: float | None = None
    last: DriverResult | None = None
    preshape = start.preshape  # the commanded spread (a measured one may lag slightly)
    blocked: tuple[int, ...] = ()
    for i, seg in enumerate(motion.segments):
        state = driver.state()
        if seg.gripper == "open":
            if state.gripper_closed or abs(state.open_flex - seg.open_flex) > 1e-6:
                driver.gripper_open(seg.open_flex)
            if abs(preshape - seg.preshape) > 1e-3:
                driver.gripper_preshape(seg.preshape)
                preshape = seg.preshape
        elif not state.gripper_closed:  # "close", or "hold" of a hand that is not closed yet
            driver.gripper_close()

        # A finger the object stopped while the hand opened: hold the fingers, back off, open.
        parts = [seg.trajectory]
        if blocked and seg.gripper == "open" and seg.backoff_t is not None:
            driver.gripper_hold()
            parts = list(seg.trajectory.split(seg.backoff_t))
        dur = seg.trajectory.duration
        executed = 0.0
        for k, part in enumerate(parts):
            if k:
                driver.gripper_open(seg.open_flex)
            handle = driver.execute(part)
            offset = sum(p.duration for p in parts[:k])

            def report(
                frac: float,
                i: int = i,
                seg=seg,
                dur: float = dur,
                before: float = done_s,
                offset: float = offset,
                part_s: float = part.duration,
            ) -> None:
                if on_progress is not None:
                    seg_frac = min(1.0, (offset + frac * part_s) / max(dur, 1e-9))
                    overall = min(1.0, (before + seg_frac * dur) / total)
                    on_progress(MotionProgress(seg.phase, i, seg_frac, overall))

            while not handle.wait(poll_s):
                report(handle.progress())
            last = handle.result()
            report(handle.progress())
            if last.tracking_error is not None:
                worst = last.tracking_error if worst is None else max(worst, last.tracking_error)
            executed += last.executed_s
            if not last.ok:
                break
        done_s += executed
        if seg.phase == "open":
            flex = driver.state().finger_flex
            blocked = () if flex is None else HAND_DRIVES.blocked(flex, seg.open_flex)
        if not last.ok:
            return DriverResult(
                status=last.status,
                reason=f"phase {seg.phase} (segment {i}): {last.reason}",
                final_state=last.final_state,
                tracking_error=worst,
                final_error=None,
                executed_s=done_s,
                phase=seg.phase,
            )
    assert last is not None
    return DriverResult(
        status=ExecutionStatus.COMPLETED,
        reason=f"{len(motion.segments)} segments completed in {done_s:.2f} s",
        final_state=driver.state(),
        tracking_error=worst,
        final_error=last.final_error,
        executed_s=done_s,
        phase=motion.segments[-1].phase,
    )


def execute_sequence(
    driver: RobotDriver,
    motions: list[PickPlaceMotion],
    on_progress: Callable[[int, MotionProgress], None] | None = None,
    *,
    guard: LimitGuard | None = None,
    poll_s: float = 0.02,
) -> list[DriverResult]:
    """Run the motions of a sequence (one per task) in order on a connected ``driver``, each with
    :func:`execute_motion` and the limit guard.

    Every motion is guarded before the arm moves at all: the first from where the robot is, each
    next one from where the previous one ends (the sequence must chain). The run stops after the
    first motion that does not complete.

    Args:
        on_progress: called with ``(task step, MotionProgress)``.

    Returns:
        The :class:`DriverResult` of every motion run (fewer than ``motions`` after a stop).

    Raises:
        LimitViolation / InputError: a motion is invalid, named ``motions[k]...`` (nothing has
            moved).
    """
    guard = guard or LimitGuard()
    if not motions:
        raise InputError("motions", "no motions to run")
    start = driver.state()
    if not start.connected:
        raise DriverError("the driver is not connected: call connect() first")
    q = np.asarray(start.q, dtype=np.float64)
    for k, m in enumerate(motions):
        try:
            _validate_motion(m, q, guard)
        except InputError as exc:
            # The same error (a LimitViolation keeps its kind), its field naming the task.
            exc.field = f"motions[{k}].{exc.field}"
            exc.args = (f"{exc.field}: {exc.message}",)
            raise
        q = np.asarray(m.segments[-1].trajectory.q, dtype=np.float64)[-1]
    results: list[DriverResult] = []
    for k, m in enumerate(motions):

        def report(p: MotionProgress, k: int = k) -> None:
            if on_progress is not None:
                on_progress(k, p)

        r = execute_motion(driver, m, report, guard=guard, poll_s=poll_s)
        results.append(r)
        if not r.ok:
            break
    return results


def wall_stamp() -> tuple[int, int]:
    """The wall-clock time now as ROS ``(sec, nanosec)``."""
    ns = time.time_ns()
    return ns // 1_000_000_000, ns % 1_000_000_000
