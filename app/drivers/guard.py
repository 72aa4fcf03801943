"""The limit guard: every trajectory passes it before a driver runs it.

Checks, in order: shapes ``(T, 7)`` and finite values; time starting at 0 and strictly increasing
(and samples no further apart than ``max_sample_interval``); the start within
``start_tolerance`` of the robot's current joints; positions within the iiwa joint limits;
velocities within ``ARM_VEL_LIMITS`` and accelerations within ``ARM_ACC_LIMITS``; velocities
consistent with the positions (finite differences), so a trajectory that claims low ``qd`` while
its positions jump is caught; velocity changes within the acceleration limits; at rest at both
ends.

The finite-difference bound: a joint whose acceleration stays within ``A`` and whose velocities at
the ends of a sample interval ``dt`` are ``v0``, ``v1`` moves on average within ``A dt / 4`` of
``(v0 + v1) / 2`` over that interval (the extreme is accelerating for half the interval, braking
for the other half). A larger gap means the positions and velocities disagree.

Every violation raises :class:`LimitViolation` (an :class:`app.errors.InputError`) whose message
names the joint, the sample (index and time), the value and the limit.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from app.errors import InputError
from app.robot.model import (
    ARM_ACC_LIMITS,
    ARM_JOINT_NAMES,
    ARM_Q_MAX,
    ARM_Q_MIN,
    ARM_VEL_LIMITS,
)
from app.types import JointTrajectory

__all__ = ["GuardConfig", "LimitGuard", "LimitViolation"]


class LimitViolation(InputError):
    """A trajectory breaks a limit.

    Attributes:
        kind: ``"shape"``, ``"finite"``, ``"time"``, ``"start"``, ``"position"``, ``"velocity"``,
            ``"acceleration"``, ``"consistency"`` or ``"rest"``.
        joint: the joint's name, or "" when the violation is not about one joint.
        index: the sample index, or -1.
        t: the sample time (s), or nan.
        value: the offending value, or nan.
        limit: the limit it breaks, or nan.
    """

    def __init__(
        self,
        field: str,
        message: str,
        *,
        kind: str,
        joint: str = "",
        index: int = -1,
        t: float = float("nan"),
        value: float = float("nan"),
        limit: float = float("nan"),
    ) -> None:
        super().__init__(field, message)
        self.kind = kind
        self.joint = joint
        self.index = index
        self.t = t
        self.value = value
        self.limit = limit


def _tup(a: np.ndarray) -> tuple[float, ...]:
    return tuple(float(x) for x in a)


@dataclass(frozen=True)
class GuardConfig:
    """Limits and tolerances of the guard (rad, rad/s, rad/s^2, s).

    Attributes:
        q_min, q_max, vel_limits, acc_limits: ``(7,)`` limits, the iiwa 14's by default.
        position_tolerance: how far (rad) a position may go past a limit.
        velocity_tolerance, acceleration_tolerance: relative slack on the velocity and
            acceleration limits (0.02 = 2 %): TOPP-RA enforces its limits at grid points only.
        consistency_tolerance: absolute slack (rad/s) of the finite-difference checks.
        start_tolerance: largest distance (rad, per joint) between the first point and the
            robot's current joints.
        rest_tolerance: largest ``|qd|`` (rad/s) at the first and last points; None allows a
            trajectory that starts or ends moving.
        max_sample_interval: largest gap (s) between samples; None for no limit.
    """

    q_min: tuple[float, ...] = field(default_factory=lambda: _tup(ARM_Q_MIN))
    q_max: tuple[float, ...] = field(default_factory=lambda: _tup(ARM_Q_MAX))
    vel_limits: tuple[float, ...] = field(default_factory=lambda: _tup(ARM_VEL_LIMITS))
    acc_limits: tuple[float, ...] = field(default_factory=lambda: _tup(ARM_ACC_LIMITS))
    position_tolerance: float = 1e-6
    velocity_tolerance: float = 0.02
    acceleration_tolerance: float = 0.05
    consistency_tolerance: float = 0.02
    start_tolerance: float = 0.02
    rest_tolerance: float | None = 0.05
    max_sample_interval: float | None = 0.25


class LimitGuard:
    """Checks trajectories against the arm's limits; see the module docstring.

    Example::

        LimitGuard().check(trajectory, q_current=driver.state().q)
    """

    def __init__(self, config: GuardConfig | None = None) -> None:
        self.config = config or GuardConfig()
        c = self.config
        self._q_min = np.asarray(c.q_min, dtype=np.float64)
        self._q_max = np.asarray(c.q_max, dtype=np.float64)
        self._v = np.asarray(c.vel_limits, dtype=np.float64)
        self._a = np.asarray(c.acc_limits, dtype=np.float64)
        n = len(ARM_JOINT_NAMES)
        for name, arr in (("q_min", self._q_min), ("q_max", self._q_max)):
            if arr.shape != (n,):
                raise InputError(f"guard.{name}", f"expected {n} values, got {arr.shape}")
        for name, arr in (("vel_limits", self._v), ("acc_limits", self._a)):
            if arr.shape != (n,) or not np.all(arr > 0.0):
                raise InputError(f"guard.{name}", f"expected {n} positive values")
        if np.any(self._q_min >= self._q_max):
            raise InputError("guard.q_min", "every lower limit must be below its upper limit")

    def check(
        self,
        trajectory: JointTrajectory,
        q_current: np.ndarray | None = None,
        *,
        field: str = "trajectory",
    ) -> None:
        """Raise :class:`LimitViolation` on the first problem found; return None when the
        trajectory is safe to run from ``q_current (7,)`` (skipped when None)."""
        c = self.config
        t, q, qd, qdd = self._structure(trajectory, field)
        names = ARM_JOINT_NAMES

        def first(mask: np.ndarray, values: np.ndarray, limits: np.ndarray):
            """(k, j, count of violating samples of joint j) of the earliest violation."""
            hits = np.argwhere(mask)
            if len(hits) == 0:
                return None
            k, j = (int(x) for x in hits[0])
            return k, j, int(mask[:, j].sum()), float(values[k, j]), float(limits[k, j])

        def more(n: int) -> str:
            return f" ({n} samples in all)" if n > 1 else ""

        # start state
        if q_current is not None:
            qc = np.asarray(q_current, dtype=np.float64).reshape(-1)
            if qc.shape != (len(names),) or not np.all(np.isfinite(qc)):
                raise InputError("q_current", f"expected {len(names)} finite joint values")
            gap = np.abs(q[0] - qc)
            j = int(np.argmax(gap))
            if gap[j] > c.start_tolerance:
                raise LimitViolation(
                    f"{field}.q[0]",
                    f"the trajectory starts away from the robot: joint {names[j]} starts at "
                    f"{q[0, j]:.4f} rad but the robot is at {qc[j]:.4f} rad ({gap[j]:.4f} rad "
                    f"apart, more than the tolerance {c.start_tolerance:.4f} rad); plan from the "
                    "robot's current state",
                    kind="start",
                    joint=names[j],
                    index=0,
                    t=0.0,
                    value=float(q[0, j]),
                    limit=float(qc[j]),
                )

        # positions
        lo = np.broadcast_to(self._q_min - c.position_tolerance, q.shape)
        hi = np.broadcast_to(self._q_max + c.position_tolerance, q.shape)
        for mask, bound, word in ((q > hi, self._q_max, "upper"), (q < lo, self._q_min, "lower")):
            hit = first(mask, q, np.broadcast_to(bound, q.shape))
            if hit:
                k, j, n, val, lim = hit
                raise LimitViolation(
                    f"{field}.q",
                    f"joint {names[j]} position {val:.4f} rad at t={t[k]:.3f} s (sample {k}) "
                    f"is beyond the {word} limit {lim:.4f} rad{more(n)}",
                    kind="position",
                    joint=names[j],
                    index=k,
                    t=float(t[k]),
                    value=val,
                    limit=lim,
                )

        # velocities and accelerations as given
        v_lim = np.broadcast_to(self._v, q.shape)
        a_lim = np.broadcast_to(self._a, q.shape)
        for arr, lim, word, unit, tol, attr in (
            (qd, v_lim, "velocity", "rad/s", c.velocity_tolerance, "qd"),
            (qdd, a_lim, "acceleration", "rad/s^2", c.acceleration_tolerance, "qdd"),
        ):
            hit = first(np.abs(arr) > lim * (1.0 + tol), arr, lim)
            if hit:
                k, j, n, val, lm = hit
                raise LimitViolation(
                    f"{field}.{attr}",
                    f"joint {names[j]} {word} {val:.3f} {unit} at t={t[k]:.3f} s (sample {k}) "
                    f"exceeds the limit {lm:.3f} {unit}{more(n)}",
                    kind=word,
                    joint=names[j],
                    index=k,
                    t=float(t[k]),
                    value=val,
                    limit=lm,
                )

        # finite differences
        if len(t) >= 2:
            dt = np.diff(t)[:, None]
            v_fd = np.diff(q, axis=0) / dt
            a_max = self._a * (1.0 + c.acceleration_tolerance)
            v_max = self._v * (1.0 + c.velocity_tolerance)
            hit = first(np.abs(v_fd) > v_max, v_fd, np.broadcast_to(self._v, v_fd.shape))
            if hit:
                k, j, n, val, lm = hit
                raise LimitViolation(
                    f"{field}.q",
                    f"joint {names[j]} moves {q[k + 1, j] - q[k, j]:+.4f} rad between "
                    f"t={t[k]:.3f} s and t={t[k + 1]:.3f} s (samples {k}-{k + 1}): a velocity of "
                    f"{val:.3f} rad/s, which exceeds the limit {lm:.3f} rad/s{more(n)}",
                    kind="velocity",
                    joint=names[j],
                    index=k,
                    t=float(t[k]),
                    value=val,
                    limit=lm,
                )
            v_avg = 0.5 * (qd[:-1] + qd[1:])
            bound = a_max[None, :] * dt / 4.0 + c.consistency_tolerance
            gap = np.abs(v_fd - v_avg)
            hit = first(gap > bound, v_fd, bound)
            if hit:
                k, j, n, val, lm = hit
                raise LimitViolation(
                    f"{field}.qd",
                    f"joint {names[j]} positions and velocities disagree between t={t[k]:.3f} s "
                    f"and t={t[k + 1]:.3f} s (samples {k}-{k + 1}): the positions move at "
                    f"{val:.3f} rad/s but the velocities average {v_avg[k, j]:.3f} rad/s, a gap "
                    f"of {gap[k, j]:.3f} rad/s beyond the limit {lm:.3f} rad/s{more(n)}",
                    kind="consistency",
                    joint=names[j],
                    index=k,
                    t=float(t[k]),
                    value=float(gap[k, j]),
                    limit=lm,
                )
            a_fd = np.diff(qd, axis=0) / dt
            a_bound = np.broadcast_to(a_max, a_fd.shape) + c.consistency_tolerance / dt
            hit = first(np.abs(a_fd) > a_bound, a_fd, np.broadcast_to(self._a, a_fd.shape))
            if hit:
                k, j, n, val, lm = hit
                raise LimitViolation(
                    f"{field}.qd",
                    f"joint {names[j]} velocity changes from {qd[k, j]:.3f} to "
                    f"{qd[k + 1, j]:.3f} rad/s between t={t[k]:.3f} s and t={t[k + 1]:.3f} s "
                    f"(samples {k}-{k + 1}): an acceleration of {val:.3f} rad/s^2, which exceeds "
                    f"the limit {lm:.3f} rad/s^2{more(n)}",
                    kind="acceleration",
                    joint=names[j],
                    index=k,
                    t=float(t[k]),
                    value=val,
                    limit=lm,
                )

        # at rest at both ends
        if c.rest_tolerance is not None:
            for k, word in ((0, "starts"), (len(t) - 1, "ends")):
                j = int(np.argmax(np.abs(qd[k])))
                if abs(qd[k, j]) > c.rest_tolerance:
                    raise LimitViolation(
                        f"{field}.qd",
                        f"the trajectory {word} moving: joint {names[j]} velocity "
                        f"{qd[k, j]:.3f} rad/s at t={t[k]:.3f} s (sample {k}) exceeds the limit "
                        f"{c.rest_tolerance:.3f} rad/s for a start or end at rest",
                        kind="rest",
                        joint=names[j],
                        index=k,
                        t=float(t[k]),
                        value=float(qd[k, j]),
                        limit=float(c.rest_tolerance),
                    )

    def _structure(self, tr: JointTrajectory, field: str):
        n = len(ARM_JOINT_NAMES)
        try:
            t = np.asarray(tr.t, dtype=np.float64)
            arrays = [np.asarray(getattr(tr, a), dtype=np.float64) for a in ("q", "qd", "qdd")]
        except (TypeError, ValueError, AttributeError) as e:
            raise LimitViolation(field, f"not a numeric joint trajectory: {e}", kind="shape") from e
        if t.ndim != 1 or len(t) < 2:
            raise LimitViolation(
                f"{field}.t",
                f"expected a (T,) time vector with T >= 2 samples, got shape {t.shape}",
                kind="shape",
            )
        for name, a in zip(("q", "qd", "qdd"), arrays, strict=True):
            if a.shape != (len(t), n):
                raise LimitViolation(
                    f"{field}.{name}",
                    f"expected shape ({len(t)}, {n}) (T samples of the {n} arm joints), "
                    f"got {a.shape}",
                    kind="shape",
                )
        for name, a in zip(("t", "q", "qd", "qdd"), [t, *arrays], strict=True):
            bad = ~np.isfinite(a)
            if np.any(bad):
                idx = np.argwhere(bad)[0]
                k = int(idx[0])
                joint = ARM_JOINT_NAMES[int(idx[1])] if a.ndim == 2 else ""
                where = f"joint {joint} " if joint else ""
                raise LimitViolation(
                    f"{field}.{name}",
                    f"{where}{name} is not finite ({a[tuple(idx)]}) at sample {k}",
                    kind="finite",
                    joint=joint,
                    index=k,
                )
        if abs(t[0]) > 1e-9:
            raise LimitViolation(
                f"{field}.t",
                f"time must start at 0 s, got t[0]={t[0]:.6f} s",
                kind="time",
                index=0,
                t=float(t[0]),
            )
        dt = np.diff(t)
        if np.any(dt <= 0.0):
            k = int(np.argmax(dt <= 0.0))
            raise LimitViolation(
                f"{field}.t",
                f"time must increase: t={t[k + 1]:.6f} s at sample {k + 1} follows "
                f"t={t[k]:.6f} s at sample {k}",
                kind="time",
                index=k + 1,
                t=float(t[k + 1]),
            )
        gap_max = self.config.max_sample_interval
        if gap_max is not None and np.any(dt > gap_max):
            k = int(np.argmax(dt > gap_max))
            raise LimitViolation(
                f"{field}.t",
                f"samples {k} and {k + 1} (t={t[k]:.3f} s and t={t[k + 1]:.3f} s) are "
                f"{dt[k]:.3f} s apart, more than the limit {gap_max:.3f} s; resample the "
                "trajectory more densely",
                kind="time",
                index=k,
                t=float(t[k]),
                value=float(dt[k]),
                limit=float(gap_max),
            )
        return (t, *arrays)
