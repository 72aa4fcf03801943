"""A robot driver that writes what it is told to do into files, for an external executor.

Every command becomes one JSON file in ``out_dir``, numbered by a sequence shared by all kinds so
an executor replays them in order:

* ``000001-trajectory.json``: a ROS 2 ``trajectory_msgs/msg/JointTrajectory`` as JSON::

      {"header": {"stamp": {"sec", "nanosec"}, "frame_id"},
       "joint_names": ["lbr_iiwa_joint_1", ...],
       "points": [{"positions": [7], "velocities": [7], "accelerations": [7], "effort": [],
                   "time_from_start": {"sec", "nanosec"}}, ...]}

* ``000002-gripper.json``: ``{"sequence", "stamp": {"sec", "nanosec"}, "command": "preshape" |
  "close" | "open" | "hold", "preshape": rad, "joint_names": ["reflex_preshape_1",
  "reflex_preshape_2"]}`` ("hold": every finger held where it is, the release's back-off; this
  driver measures no finger flex, so :func:`app.drivers.base.execute_motion` never asks it to)
* ``000003-stop.json``: ``{"sequence", "stamp", "command": "stop"}``.

Files are written atomically: a hidden ``.<name>.tmp`` in the same folder, flushed and fsynced,
then renamed, so an executor watching ``*.json`` never reads a partial file. Numbering continues
after the highest number already in the folder. There is no feedback from the executor: the
driver's state follows the last point written, and its clock is the planned timeline (the sum of
the durations written).
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from app.drivers.base import (
    HOME_Q,
    DriverError,
    DriverResult,
    ExecutionHandle,
    ExecutionStatus,
    RobotState,
    check_arm_q,
    check_preshape,
    wall_stamp,
)
from app.drivers.guard import GuardConfig, LimitGuard
from app.errors import InputError
from app.robot.model import ARM_JOINT_NAMES, HAND_DRIVES, check_open_flex
from app.types import JointTrajectory

__all__ = ["TrajectoryFileConfig", "TrajectoryFileDriver", "ros_duration", "trajectory_message"]

_NAME = re.compile(r"^(\d{6,})-(trajectory|gripper|stop)\.json$")
_PRESHAPE_JOINTS = ["reflex_preshape_1", "reflex_preshape_2"]


@dataclass(frozen=True)
class TrajectoryFileConfig:
    """Settings of the trajectory-file driver.

    Attributes:
        initial_q: ``(7,)`` arm joints the external robot is assumed to be at on connect.
        initial_preshape: the hand's finger spread assumed on connect (rad).
        resume: on connect, when the folder already holds trajectory files, take the arm joints
            from the last point of the newest one instead of ``initial_q``.
        frame_id: ``header.frame_id`` of the messages.
        guard: the limit guard every trajectory passes.
    """

    initial_q: tuple[float, ...] = HOME_Q
    initial_preshape: float = 0.0
    resume: bool = True
    frame_id: str = "world"
    guard: GuardConfig = field(default_factory=GuardConfig)


def ros_duration(seconds: float) -> dict[str, int]:
    """Seconds (>= 0) as a ROS ``builtin_interfaces/Duration`` dict ``{"sec", "nanosec"}``."""
    ns = round(float(seconds) * 1e9)
    return {"sec": int(ns // 1_000_000_000), "nanosec": int(ns % 1_000_000_000)}


def trajectory_message(trajectory: JointTrajectory, frame_id: str = "world") -> dict:
    """A ROS 2 ``trajectory_msgs/JointTrajectory``-shaped dict of an arm trajectory."""
    sec, nanosec = wall_stamp()
    t = np.asarray(trajectory.t, dtype=np.float64)
    q = np.asarray(trajectory.q, dtype=np.float64)
    qd = np.asarray(trajectory.qd, dtype=np.float64)
    qdd = np.asarray(trajectory.qdd, dtype=np.float64)
    return {
        "header": {"stamp": {"sec": sec, "nanosec": nanosec}, "frame_id": frame_id},
        "joint_names": list(ARM_JOINT_NAMES),
        "points": [
            {
                "positions": q[k].tolist(),
                "velocities": qd[k].tolist(),
                "accelerations": qdd[k].tolist(),
                "effort": [],
                "time_from_start": ros_duration(t[k]),
            }
            for k in range(len(t))
        ],
    }


def _write_atomic(path: Path, payload: dict) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(payload, f, indent=1)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


class TrajectoryFileDriver:
    """:class:`app.drivers.base.RobotDriver` that writes commands as JSON files (see the module
    docstring). :meth:`execute` guards the trajectory, writes it, and returns a handle that is
    already completed.
    """

    def __init__(self, out_dir: str | Path, config: TrajectoryFileConfig | None = None) -> None:
        self.out_dir = Path(out_dir)
        self.config = config or TrajectoryFileConfig()
        self.guard = LimitGuard(self.config.guard)
        self._connected = False
        self._seq = 0
        self._q = np.asarray(self.config.initial_q, dtype=np.float64)
        self._preshape = float(self.config.initial_preshape)
        self._open_flex = HAND_DRIVES.proximal_open
        self._closed = False
        self._time = 0.0
        self.written: list[Path] = []

    # ------------------------------------------------------------------ lifecycle

    def connect(self) -> None:
        """Create ``out_dir`` and find where the numbering (and, with ``resume``, the arm) is."""
        c = self.config
        q0 = check_arm_q(c.initial_q, "initial_q")
        self._preshape = check_preshape(c.initial_preshape, "initial_preshape")
        try:
            self.out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise InputError("out_dir", f"cannot create {self.out_dir}: {e}") from e
        if not os.access(self.out_dir, os.W_OK):
            raise InputError("out_dir", f"{self.out_dir} is not writable")
        existing = sorted(
            (int(m.group(1)), m.group(2), p)
            for p in self.out_dir.iterdir()
            if (m := _NAME.match(p.name))
        )
        self._seq = existing[-1][0] if existing else 0
        self._q = q0
        if c.resume:
            trajectories = [p for _, kind, p in existing if kind == "trajectory"]
            if trajectories:
                self._q = self._last_point(trajectories[-1])
        self._connected = True

    @staticmethod
    def _last_point(path: Path) -> np.ndarray:
        try:
            msg = json.loads(path.read_text(encoding="utf-8"))
            q = np.asarray(msg["points"][-1]["positions"], dtype=np.float64)
        except (OSError, ValueError, KeyError, IndexError, TypeError) as e:
            raise InputError("out_dir", f"cannot resume from {path}: {e}") from e
        if q.shape != (7,):
            raise InputError("out_dir", f"cannot resume from {path}: expected 7 positions")
        return q

    def close(self) -> None:
        self._connected = False

    # ------------------------------------------------------------------ state

    def state(self) -> RobotState:
        return RobotState(
            q=self._q.copy(),
            qd=np.zeros(7),
            preshape=self._preshape,
            gripper_closed=self._closed,
            open_flex=self._open_flex,
            connected=self._connected,
            busy=False,
            time=self._time,
        )

    def _require(self, what: str) -> None:
        if not self._connected:
            raise DriverError(f"cannot {what}: the trajectory-file driver is not connected")

    def _next_path(self, kind: str) -> tuple[int, Path]:
        self._seq += 1
        return self._seq, self.out_dir / f"{self._seq:06d}-{kind}.json"

    # ------------------------------------------------------------------ commands

    def execute(self, trajectory: JointTrajectory) -> ExecutionHandle:
        self._require("execute a trajectory")
        self.guard.check(trajectory, self._q)
        _, path = self._next_path("trajectory")
        _write_atomic(path, trajectory_message(trajectory, self.config.frame_id))
        self.written.append(path)
        self._q = np.asarray(trajectory.q[-1], dtype=np.float64).copy()
        self._time += trajectory.duration
        handle = ExecutionHandle(trajectory.duration)
        handle.finish(
            DriverResult(
                status=ExecutionStatus.COMPLETED,
                reason=f"written to {path}",
                final_state=self.state(),
                executed_s=trajectory.duration,
            )
        )
        return handle

    def _command(self, kind: str, command: str, **extra) -> Path:
        seq, path = self._next_path(kind)
        sec, nanosec = wall_stamp()
        payload = {"sequence": seq, "stamp": {"sec": sec, "nanosec": nanosec}, "command": command}
        payload.update(extra)
        _write_atomic(path, payload)
        self.written.append(path)
        return path

    def _gripper(self, command: str) -> None:
        self._command(
            "gripper",
            command,
            preshape=self._preshape,
            joint_names=list(_PRESHAPE_JOINTS),
            open_flex=self._open_flex,
        )

    def gripper_preshape(self, s: float) -> None:
        self._require("move the gripper")
        self._preshape = check_preshape(s)
        self._gripper("preshape")

    def gripper_close(self) -> None:
        self._require("close the gripper")
        self._closed = True
        self._gripper("close")

    def gripper_hold(self) -> None:
        """Write a hold of the fingers where they are (the file's executor measures them)."""
        self._require("hold the gripper")
        self._gripper("hold")

    def gripper_open(self, open_flex: float | None = None) -> None:
        self._require("open the gripper")
        if open_flex is not None:
            self._open_flex = check_open_flex(open_flex)
        self._closed = False
        self._gripper("open")

    def stop(self) -> None:
        """Write a stop record for the executor (every trajectory was already handed over)."""
        if self._connected:
            self._command("stop", "stop")
