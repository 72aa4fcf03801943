"""A robot driver that runs trajectories on a simulated iiwa + Reflex in its own SAPIEN world.

The world holds the ground and the robot only (through :mod:`app.sim.physx`, the one module that
imports SAPIEN). Arm joints follow PD drives with the trajectory's velocities as feedforward and
gravity compensated every step; the drive target at each physics step is the cubic Hermite
interpolation of the trajectory's samples (positions and velocities). A trajectory runs in a
background thread, paced to ``real_time_factor`` simulated seconds per wall-clock second (or as
fast as the CPU allows); :meth:`SimulatedRobotDriver.stop` halts it within one batch of steps
and the arm holds the position it had reached. The simulation advances only while the driver
executes a trajectory or moves the hand.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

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
)
from app.drivers.guard import GuardConfig, LimitGuard
from app.errors import InputError
from app.robot.model import (
    ARM_DRIVE_DAMPING,
    ARM_DRIVE_STIFFNESS,
    ARM_EFFORT_LIMITS,
    ARM_JOINT_NAMES,
    HAND_DRIVES,
    HAND_JOINT_NAMES,
    HandDrives,
    check_open_flex,
    hand_q,
)
from app.sim.grasp_hand import (
    DISTAL_JOINTS,
    PRESHAPE_JOINTS,
    PROXIMAL_JOINTS,
    finger_targets,
    make_room_to_open,
    release_start,
    set_hand_drives,
    set_open_stop,
)
from app.sim.physx import PhysxConfig, PhysxWorld
from app.types import JointTrajectory

__all__ = ["SimRobotConfig", "SimulatedRobotDriver", "sample_trajectory"]

_PRESHAPE_JOINTS = PRESHAPE_JOINTS
_PROXIMAL_JOINTS = PROXIMAL_JOINTS
_DISTAL_JOINTS = DISTAL_JOINTS


@dataclass(frozen=True)
class SimRobotConfig:
    """Settings of the simulated robot.

    Attributes:
        initial_q: ``(7,)`` arm joints at :meth:`SimulatedRobotDriver.connect`.
        initial_preshape: the hand's finger spread at connect (rad).
        real_time_factor: simulated seconds per wall-clock second (1 = real time, 5 = five times
            faster); None runs as fast as the CPU allows.
        physx: the physics world's settings.
        arm_stiffness, arm_damping: PD gains of the arm drives (N m / rad, N m s / rad; the
            robot model's, as in the executor).
        arm_force_scale: drive torque limits as a multiple of ``ARM_EFFORT_LIMITS`` (gravity is
            compensated separately, so the drives only track).
        hand: the hand's drives and gripper ramps (the robot's, as in the grasp trials and the
            executor): a close ramps over ``hand.close_s``, an open or a preshape change over
            ``hand.open_s`` (then the hand settles for ``settle_s``).
        settle_s: simulated seconds of holding after a trajectory's last point (or a gripper
            ramp) before the final error is measured.
        stop_settle_s: simulated seconds of braking after a stop before it is reported.
        batch_steps: physics steps between checks for a stop and for pacing.
        guard: the limit guard every trajectory passes.
    """

    initial_q: tuple[float, ...] = HOME_Q
    initial_preshape: float = 0.0
    real_time_factor: float | None = 1.0
    physx: PhysxConfig = field(default_factory=PhysxConfig)
    arm_stiffness: tuple[float, ...] = ARM_DRIVE_STIFFNESS
    arm_damping: tuple[float, ...] = ARM_DRIVE_DAMPING
    arm_force_scale: float = 1.0
    hand: HandDrives = HAND_DRIVES
    settle_s: float = 0.1
    stop_settle_s: float = 0.05
    batch_steps: int = 4
    guard: GuardConfig = field(default_factory=GuardConfig)


def sample_trajectory(trajectory: JointTrajectory, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Position and velocity ``((7,), (7,))`` at time ``t`` (s): cubic Hermite interpolation of
    the samples' positions and velocities, held at the ends outside ``[0, duration]``."""
    ts = np.asarray(trajectory.t, dtype=np.float64)
    q = np.asarray(trajectory.q, dtype=np.float64)
    qd = np.asarray(trajectory.qd, dtype=np.float64)
    if t <= ts[0]:
        return q[0].copy(), qd[0].copy()
    if t >= ts[-1]:
        return q[-1].copy(), qd[-1].copy()
    i = int(np.clip(np.searchsorted(ts, t, side="right") - 1, 0, len(ts) - 2))
    h = ts[i + 1] - ts[i]
    u = (t - ts[i]) / h
    u2, u3 = u * u, u * u * u
    h00, h10, h01, h11 = 2 * u3 - 3 * u2 + 1, u3 - 2 * u2 + u, -2 * u3 + 3 * u2, u3 - u2
    pos = h00 * q[i] + h10 * h * qd[i] + h01 * q[i + 1] + h11 * h * qd[i + 1]
    d00, d10, d01, d11 = 6 * u2 - 6 * u, 3 * u2 - 4 * u + 1, -6 * u2 + 6 * u, 3 * u2 - 2 * u
    vel = (d00 * q[i] + d01 * q[i + 1]) / h + d10 * qd[i] + d11 * qd[i + 1]
    return pos, vel


class SimulatedRobotDriver:
    """:class:`app.drivers.base.RobotDriver` on a SAPIEN simulation of the iiwa + Reflex.

    Example::

        driver = SimulatedRobotDriver(SimRobotConfig(real_time_factor=None))
        driver.connect()
        handle = driver.execute(trajectory)   # guarded; runs in a background thread
        result = handle.result()              # DriverResult: completed, tracking error
        driver.close()
    """

    def __init__(self, config: SimRobotConfig | None = None) -> None:
        self.config = config or SimRobotConfig()
        c = self.config
        if c.real_time_factor is not None and not c.real_time_factor > 0.0:
            raise InputError(
                "real_time_factor", f"must be positive (or None), got {c.real_time_factor}"
            )
        if c.batch_steps < 1:
            raise InputError("batch_steps", f"must be >= 1, got {c.batch_steps}")
        self.guard = LimitGuard(c.guard)
        self._lock = threading.RLock()  # guards the world and the snapshot
        self._world: PhysxWorld | None = None
        self._robot = None
        self._arm_idx: list[int] = []
        self._pre_idx: list[int] = []
        self._q = np.asarray(c.initial_q, dtype=np.float64)
        self._qd = np.zeros(len(ARM_JOINT_NAMES))
        self._q_hold = self._q.copy()
        self._preshape = float(c.initial_preshape)
        self._preshape_target = float(c.initial_preshape)
        self._open_flex = c.hand.proximal_open
        self._closed = False
        self._thread: threading.Thread | None = None
        self._handle: ExecutionHandle | None = None
        self._stop = threading.Event()
        self._hand_moving = False

    # ------------------------------------------------------------------ lifecycle

    def connect(self) -> None:
        """Build the world (ground + robot) with the arm at ``initial_q`` and let it settle."""
        from app.robot.urdf import default_urdf_path

        c = self.config
        with self._lock:
            if self._world is not None:
                return
            q0 = check_arm_q(c.initial_q, "initial_q")
            s0 = check_preshape(c.initial_preshape, "initial_preshape")
            world = PhysxWorld(c.physx)
            world.add_ground()
            robot = world.load_robot(default_urdf_path(visuals=False))
            names = robot.joint_names
            self._arm_idx = [names.index(n) for n in ARM_JOINT_NAMES]
            self._pre_idx = [names.index(n) for n in _PRESHAPE_JOINTS]
            q_hand0 = hand_q(s0, self._open_flex)
            robot.set_qpos(np.r_[q0, q_hand0], list(ARM_JOINT_NAMES + HAND_JOINT_NAMES))
            robot.set_drive(
                c.arm_stiffness,
                c.arm_damping,
                ARM_EFFORT_LIMITS * c.arm_force_scale,
                ARM_JOINT_NAMES,
            )
            set_hand_drives(robot, c.hand, self._open_flex)
            robot.set_targets(q0, np.zeros(7), ARM_JOINT_NAMES)
            robot.set_targets([s0, s0], np.zeros(2), _PRESHAPE_JOINTS)
            robot.set_targets(
                np.r_[np.full(3, self._open_flex), np.zeros(3)],
                np.zeros(6),
                _PROXIMAL_JOINTS + _DISTAL_JOINTS,
            )
            self._world, self._robot = world, robot
            self._q_hold = q0.copy()
            self._preshape_target = s0
            self._closed = False
            self._snapshot(None)
            self._steps(round(c.settle_s / c.physx.timestep))

    def close(self) -> None:
        """Stop any execution and drop the world."""
        self.stop()
        with self._lock:
            self._world = None
            self._robot = None
            self._qd = np.zeros(7)

    # ------------------------------------------------------------------ state

    def state(self) -> RobotState:
        with self._lock:
            return self._state_unlocked(busy=self._busy())

    def _busy(self) -> bool:
        """A hand command or a trajectory is running (done once its handle is finished)."""
        return self._hand_moving or (self._handle is not None and not self._handle.done)

    def _require_idle(self, what: str) -> None:
        if self._world is None:
            raise DriverError(f"cannot {what}: the simulated robot is not connected")
        if self._busy():
            raise DriverError(f"cannot {what}: the robot is executing a trajectory; stop it first")

    # ------------------------------------------------------------------ stepping

    def _snapshot(self, dt: float | None) -> None:
        qpos = self._robot.qpos()
        q = qpos[self._arm_idx]
        self._qd = np.zeros(7) if dt is None else (q - self._q) / dt
        self._q = q
        self._preshape = float(np.mean(qpos[self._pre_idx]))

    def _step(self, q_target: np.ndarray, qd_target: np.ndarray) -> None:
        """One physics step toward arm targets (caller holds the lock)."""
        self._robot.set_targets(q_target, qd_target, ARM_JOINT_NAMES)
        self._robot.compensate_gravity()
        self._world.step(1)
        self._snapshot(self.config.physx.timestep)

    def _steps(self, n: int) -> None:
        """``n`` steps holding the arm at ``_q_hold`` (caller holds the lock)."""
        zero = np.zeros(7)
        for _ in range(n):
            self._step(self._q_hold, zero)

    def _pace(self, wall0: float, sim_elapsed: float) -> None:
        rtf = self.config.real_time_factor
        if rtf is None:
            return
        delay = wall0 + sim_elapsed / rtf - time.perf_counter()
        if delay > 0.0:
            self._stop.wait(delay)

    # ------------------------------------------------------------------ arm

    def execute(self, trajectory: JointTrajectory) -> ExecutionHandle:
        with self._lock:
            self._require_idle("execute a trajectory")
            self.guard.check(trajectory, self._q)
            self._stop.clear()
            handle = ExecutionHandle(trajectory.duration, cancel=self.stop)
            self._handle = handle
            self._thread = threading.Thread(
                target=self._run, args=(trajectory, handle), name="sim-robot", daemon=True
            )
            self._thread.start()
            return handle

    def _run(self, trajectory: JointTrajectory, handle: ExecutionHandle) -> None:
        c = self.config
        dt = c.physx.timestep
        duration = trajectory.duration
        n_steps = max(1, math.ceil(duration / dt - 1e-9))
        k = 0
        err_max = 0.0
        stopped = False
        wall0 = time.perf_counter()
        try:
            while k < n_steps:
                if self._stop.is_set():
                    stopped = True
                    break
                with self._lock:
                    for _ in range(min(c.batch_steps, n_steps - k)):
                        k += 1
                        q_t, qd_t = sample_trajectory(trajectory, min(k * dt, duration))
                        self._step(q_t, qd_t)
                        err_max = max(err_max, float(np.max(np.abs(self._q - q_t))))
                handle.report_progress(min(k * dt, duration) / max(duration, 1e-12))
                self._pace(wall0, k * dt)
            with self._lock:
                if stopped:
                    self._q_hold = self._q.copy()
                    self._steps(max(1, round(c.stop_settle_s / dt)))
                    result = DriverResult(
                        status=ExecutionStatus.STOPPED,
                        reason=f"stopped at t={k * dt:.3f} s of {duration:.3f} s",
                        final_state=self._state_unlocked(busy=False),
                        tracking_error=err_max,
                        executed_s=min(k * dt, duration),
                    )
                else:
                    self._q_hold = np.asarray(trajectory.q[-1], dtype=np.float64).copy()
                    self._steps(round(c.settle_s / dt))
                    final = float(np.max(np.abs(self._q - self._q_hold)))
                    result = DriverResult(
                        status=ExecutionStatus.COMPLETED,
                        reason=f"completed {duration:.3f} s; final error {final:.4f} rad",
                        final_state=self._state_unlocked(busy=False),
                        tracking_error=err_max,
                        final_error=final,
                        executed_s=duration,
                    )
        except Exception as e:  # a physics failure must end the handle, not hang it
            with self._lock:
                self._q_hold = self._q.copy()
                result = DriverResult(
                    status=ExecutionStatus.FAILED,
                    reason=f"the simulation failed at t={k * dt:.3f} s: {e}",
                    final_state=self._state_unlocked(busy=False),
                    tracking_error=err_max,
                    executed_s=min(k * dt, duration),
                )
        handle.finish(result)

    def _state_unlocked(self, busy: bool) -> RobotState:
        return RobotState(
            q=self._q.copy(),
            qd=self._qd.copy(),
            preshape=self._preshape,
            gripper_closed=self._closed,
            open_flex=self._open_flex,
            connected=self._world is not None,
            busy=busy,
            time=self._world.time if self._world is not None else 0.0,
            finger_flex=None if self._robot is None else self._measured_flex()[0],
        )

    def _measured_flex(self) -> tuple[np.ndarray, np.ndarray]:
        """The fingers' measured proximal and distal flex, ``((3,), (3,))``."""
        qpos, names = self._robot.qpos(), self._robot.joint_names
        return (
            np.array([qpos[names.index(n)] for n in _PROXIMAL_JOINTS]),
            np.array([qpos[names.index(n)] for n in _DISTAL_JOINTS]),
        )

    def stop(self) -> None:
        """Halt a running trajectory; returns when the arm has braked and holds its position."""
        thread = self._thread
        if thread is None or not thread.is_alive():
            return
        self._stop.set()
        thread.join()

    # ------------------------------------------------------------------ hand

    def _move_hand(self, preshape: float, flex: tuple[float, float]) -> None:
        """Ramp the hand targets to ``preshape`` and ``(proximal, distal)`` flexion, then settle;
        paced like a trajectory. Blocks. The caller has set ``_hand_moving``."""
        try:
            self._ramp_hand(preshape, flex)
        finally:
            with self._lock:
                self._hand_moving = False

    def _ramp_hand(self, preshape: float, flex: tuple[float, float]) -> None:
        c = self.config
        dt = c.physx.timestep
        robot = self._robot
        with self._lock:
            s0 = float(np.mean(robot.qpos()[self._pre_idx]))
            # From each finger's measured flex (the executor's `release_start`): after a hold
            # with a finger the object stopped, the others must not close to the mean first.
            p0, d0 = self._measured_flex()
        closing = flex[0] > float(np.mean(p0))
        ramp_s = c.hand.close_s if closing else c.hand.open_s
        n_total = round(ramp_s / dt) + round(c.settle_s / dt)
        zero7 = np.zeros(7)
        wall0 = time.perf_counter()
        k = 0
        while k < n_total:
            with self._lock:
                for _ in range(min(c.batch_steps, n_total - k)):
                    k += 1
                    # the hand's ramp (the executor's and the grasp trials'), the preshape alike
                    prox, dist, prox_d, dist_d = finger_targets(k * dt, (p0, d0), flex, ramp_s)
                    s, _, s_d, _ = finger_targets(k * dt, (s0, 0.0), (preshape, 0.0), ramp_s)
                    robot.set_targets([s, s], [s_d, s_d], _PRESHAPE_JOINTS)
                    robot.set_targets(
                        np.broadcast_to(prox, 3), np.broadcast_to(prox_d, 3), _PROXIMAL_JOINTS
                    )
                    robot.set_targets(
                        np.broadcast_to(dist, 3), np.broadcast_to(dist_d, 3), _DISTAL_JOINTS
                    )
                    self._step(self._q_hold, zero7)
            self._pace(wall0, k * dt)

    def _flex(self) -> tuple[float, float]:
        c = self.config
        if self._closed:
            return (c.hand.proximal_close, c.hand.distal_close)
        return (self._open_flex, 0.0)

    def gripper_preshape(self, s: float) -> None:
        s = check_preshape(s)
        with self._lock:
            self._require_idle("move the gripper")
            self._preshape_target = s
            self._hand_moving = True
        self._move_hand(s, self._flex())

    def gripper_close(self) -> None:
        with self._lock:
            self._require_idle("close the gripper")
            self._closed = True
            self._hand_moving = True
        self._move_hand(self._preshape_target, self._flex())

    def gripper_hold(self) -> None:
        """Hold every finger where it is (its drive targets at its measured flex)."""
        with self._lock:
            self._require_idle("hold the gripper")
            prox, dist = release_start(*self._measured_flex())
            self._robot.set_targets(prox, np.zeros(3), _PROXIMAL_JOINTS)
            self._robot.set_targets(dist, np.zeros(3), _DISTAL_JOINTS)

    def gripper_open(self, open_flex: float | None = None) -> None:
        flex = self._open_flex if open_flex is None else check_open_flex(open_flex)
        with self._lock:
            self._require_idle("open the gripper")
            self._closed = False
            self._open_flex = flex
            self._hand_moving = True
            make_room_to_open(self._robot, flex)
        self._move_hand(self._preshape_target, self._flex())
        with self._lock:
            set_open_stop(self._robot, flex)
