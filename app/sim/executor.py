"""Execute a pick-and-place motion in SAPIEN and measure what happened.

:func:`execute_motion` builds the scene's physics world (:mod:`app.sim.world`: table and objects,
at the ground-truth poses of a rendered capture when ``truth`` is given), loads the iiwa 14 +
Reflex articulation at the world origin (world = robot base) and follows the motion segment by
segment under joint drives:

* Arm: every physics step the drives get the position target *and* the velocity target
  (feedforward) of the segment's trajectory, linearly interpolated at the physics rate at the
  end of that step; passive forces (gravity, Coriolis) are compensated every step. Drive force
  limits are the iiwa's torque limits.
* Hand: the robot's hand drives (:data:`app.robot.model.HAND_DRIVES`, set by
  :func:`app.sim.grasp_hand.set_hand_drives`, as in the grasp trials). The preshape (both
  swivels) follows each segment's ``preshape``. The finger flex targets ramp
  (:func:`app.sim.grasp_hand.finger_targets`: smoothstep, velocity feedforward) to closed in a
  ``"close"`` segment, then squeeze, step for step as the grasp trials close; stay where they are
  in ``"hold"``; ramp back to open (the segment's ``open_flex``: straight or spread, the
  fingers' open stop moved with it, :func:`app.sim.grasp_hand.set_open_stop`) in an ``"open"``
  segment. A finger the object stopped while the hand opened (:meth:`app.robot.model.HandDrives.
  blocked`): the retreat holds every finger where it is for its first ``backoff_t`` seconds (the
  back-off line, ``HandDrives.release_backoff_m``), opens the hand again there, then goes on,
  as the grasp trials and :func:`app.drivers.base.execute_motion` release. A
  gripper segment lasts at least as long as its ramp (``grip_s`` or ``open_s``): when its
  trajectory is shorter, the arm holds the trajectory's last point for the rest.
* After the last segment the arm holds still for ``settle_after_release_s`` and the outcome is
  judged.

How the planned placement is compared
-------------------------------------
The planner's ``x_p`` is the SE(2) pose of the pick object's *observed cloud centroid*, which the
simulator cannot reproduce exactly. The executor instead compares *rigid motions*: the caller
passes ``object_motion``, the ``(4, 4)`` world-frame transform the plan applies to the object,
``T_world_obj_place = object_motion @ T_world_obj_pick``. For a grasp-and-place plan it is
``T_world_palm_place @ inv(T_world_palm_grasp)`` (the object rides rigidly in the palm:
:func:`object_motion_from_palms`); from a pick and a place SE(2) pose of the same point (e.g. the
centroid before and after) it is the rotation about the vertical through that point followed by
the translation (:func:`object_motion_from_se2`). The executor knows the object's true pose when
execution starts (``T_world_obj_pick``, after settling), predicts
``T_world_obj_predicted = object_motion @ T_world_obj_pick`` and compares it with the true final
pose after release and settling:

* position error: x/y distance between the object's true centre (centre of its mesh's bounding
  box in the object frame) at the predicted and at the final pose;
* yaw error: angle about world z between a horizontal object axis at the predicted and final
  poses (wrapped to [-180, 180] deg), to the nearest pose that looks the same for an object
  standing with a rotational symmetry (:func:`app.objects.library.yaw_symmetry`: a box turned
  by 180 deg; a can by any angle, whose yaw error is 0);
* tilt: angle between world z and the object axis that pointed up at pick (the same face must
  stay down, upright).

Success
-------
* grasp: at the end of ``"lift"`` the object rose more than ``lift_success_m`` and its centre is
  near the palm (held by the hand, not tipped over);
* place: at the end, position, yaw and tilt within tolerance;
* no other object moved more than ``other_displacement_tol_m``;
* collision-free: no arm/hand link pressed on anything but the pick object (table included) in
  ``collision_phases``, and the carried object touched nothing in ``held_contact_phases``.

The release is measured, not judged: where the object was when the hand began to open (on
target and upright or not, :attr:`ExecutionOutcome.on_target_at_open`,
:attr:`ExecutionOutcome.upright_at_open`), how far the opening and the retreat
moved it, and which fingers were stopped while opening (:attr:`ExecutionOutcome.fingers_blocked`):
a place check that fails at the end but held at the opening is the release's
(:func:`app.bench.failures.release_failure`).

:attr:`ExecutionOutcome.success` requires all four; :attr:`ExecutionOutcome.reason` names every
check that failed (the contact: link, body, phase, impulse; the threshold and the value).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from app.errors import InputError
from app.objects.library import ObjectModel, yaw_symmetry
from app.robot.model import (
    ARM_DRIVE_DAMPING,
    ARM_DRIVE_STIFFNESS,
    ARM_EFFORT_LIMITS,
    ARM_JOINT_NAMES,
    ARM_Q_MAX,
    ARM_Q_MIN,
    HAND_DRIVES,
    HAND_JOINT_NAMES,
    PALM_LINK,
    HandDrives,
    check_open_flex,
)
from app.robot.urdf import default_urdf_path
from app.scenes.spec import SceneSpec
from app.sim.grasp_hand import (
    DISTAL_JOINTS,
    HELD_MARGIN_M,
    PRESHAPE_JOINTS,
    PROXIMAL_JOINTS,
    finger_targets,
    in_hand_change,
    make_room_to_open,
    release_start,
    set_hand_drives,
    set_open_stop,
)
from app.sim.physx import PhysxConfig
from app.sim.world import SceneWorld, WorldConfig, build_world
from app.types import MOTION_PHASES, SE2, JointTrajectory, PickPlaceMotion, se2_to_matrix

__all__ = [
    "SETTLE_PHASE",
    "ExecutionContact",
    "ExecutionOutcome",
    "ExecutionRecording",
    "ExecutorConfig",
    "PhaseTiming",
    "SequenceOutcome",
    "SequenceStep",
    "execute_motion",
    "execute_sequence",
    "object_motion_from_palms",
    "object_motion_from_se2",
]

GRIPPER_COMMANDS: tuple[str, ...] = ("open", "close", "hold")
#: The pseudo-phase after the last segment: the arm holds still, the released object settles.
SETTLE_PHASE = "settle"
#: At most this many colliding contacts are spelled out in a reason.
_MAX_REASON_CONTACTS = 5
#: Phases every executable motion must contain.
REQUIRED_PHASES: tuple[str, ...] = ("close", "lift", "open")


def _default_world() -> WorldConfig:
    # The robot's links take the world's default material: the hand's friction, as in the
    # grasp trials; the objects and the table get their own (WorldConfig's, the trials').
    f = HAND_DRIVES.link_friction
    return WorldConfig(physx=PhysxConfig(static_friction=f, dynamic_friction=f))


@dataclass(frozen=True)
class ExecutorConfig:
    """Physics, drives, gripper script and success thresholds of an execution.

    Attributes:
        world: how the scene is built (``world.physx``: timestep, solver iterations, the default
            material, which the robot's links use).
        settle_before_s: simulated settling of the objects before the motion starts.
        arm_stiffness, arm_damping: PD gains of the 7 arm drives (N m/rad, N m s/rad).
        arm_force_limits: drive torque limits (N m), the iiwa 14's.
        hand: the hand's drives and gripper script (the robot's, as in the grasp trials).
        settle_after_release_s: still time after the last segment before judging.
        lift_success_m: the object must rise more than this by the end of ``"lift"``.
        held_margin_m: a held object's centre is within (half its largest extent + this) of
            the palm origin (``HELD_MARGIN_M``, the grasp trials' criterion).
        place_position_tol_m, place_yaw_tol_deg, place_tilt_tol_deg: placement tolerances.
        place_height_tol_m: the object's centre ends at most this far above or below where the
            plan puts it: the hand let go of it (an object wedged between the open fingers is
            carried off by the retreat, its x/y still on target).
        other_displacement_tol_m: largest allowed motion of any other object (3-D, its origin).
        contact_impulse_min: a contact counts when its impulse over a step exceeds this (N s);
            pairs merely within the contact offset have impulse 0.
        contact_check_every: look at contacts every this many steps.
        collision_phases: phases in which a robot link touching anything but the pick object
            is a collision.
        held_contact_phases: phases in which the pick object touching anything but the robot is
            a collision (it is carried and must be in the air).
        ignored_links: robot links whose contacts are never collisions (the base, bolted on).
        max_start_gap_rad: consecutive segments must join within this (rad, per joint).
        pose_jitter_m, pose_jitter_yaw: std of seeded noise added to every object's x/y and yaw
            before settling (0: the given poses exactly).
        record_every_s: sampling period of the recorded states when ``record=True``.
    """

    world: WorldConfig = field(default_factory=_default_world)
    settle_before_s: float = 0.25
    arm_stiffness: tuple[float, ...] = ARM_DRIVE_STIFFNESS
    arm_damping: tuple[float, ...] = ARM_DRIVE_DAMPING
    arm_force_limits: tuple[float, ...] = tuple(float(x) for x in ARM_EFFORT_LIMITS)
    hand: HandDrives = HAND_DRIVES
    settle_after_release_s: float = 0.5
    lift_success_m: float = 0.05
    held_margin_m: float = HELD_MARGIN_M
    place_position_tol_m: float = 0.03
    place_yaw_tol_deg: float = 15.0
    place_tilt_tol_deg: float = 15.0
    place_height_tol_m: float = 0.02
    other_displacement_tol_m: float = 0.02
    contact_impulse_min: float = 1e-4
    contact_check_every: int = 4
    collision_phases: tuple[str, ...] = (
        "pre_grasp",
        "approach",
        "lift",
        "transfer",
        "descend",
        "retreat",
    )
    held_contact_phases: tuple[str, ...] = ("transfer",)
    ignored_links: tuple[str, ...] = ("lbr_iiwa_link_0",)
    max_start_gap_rad: float = 0.02
    pose_jitter_m: float = 0.0
    pose_jitter_yaw: float = 0.0
    record_every_s: float = 1.0 / 30.0


@dataclass(frozen=True)
class ExecutionContact:
    """A robot link (or the carried object) touching a body during one phase.

    Contacts are merged per ``(phase, link, body)``.

    Attributes:
        phase: the motion phase, or ``"settle"`` (after the last segment).
        link: robot link name, or the pick object's id for a contact of the carried object.
        body: the other body: an object id, ``"table"`` or ``"ground"``.
        impulse: the largest contact impulse of one step (N s).
        t_first: simulated time (s since the motion started) it was first seen.
        collision: whether this contact fails the execution (see :class:`ExecutorConfig`).
        kind: ``"robot"`` (an arm or hand link touched ``body``) or ``"held_object"`` (the pick
            object touched ``body``; ``link`` is then the pick object's id).
    """

    phase: str
    link: str
    body: str
    impulse: float
    t_first: float
    collision: bool
    kind: str = "robot"

    def describe(self) -> str:
        return (
            f"{self.link} touched {self.body} during {self.phase} "
            f"(t = {self.t_first:.2f} s, impulse {self.impulse:.3g} N s)"
        )


@dataclass(frozen=True)
class PhaseTiming:
    """When a phase ran: simulated start and end (s since the motion started), wall seconds."""

    phase: str
    sim_start_s: float
    sim_end_s: float
    wall_s: float


@dataclass(frozen=True)
class ExecutionRecording:
    """States sampled during the execution, for replay.

    Attributes:
        t: ``(K,)`` simulated seconds since the motion started.
        phase: ``(K,)`` phase names.
        arm_q: ``(K, 7)`` arm joint positions (``ARM_JOINT_NAMES`` order).
        hand_q: ``(K, 8)`` hand joint positions (``HAND_JOINT_NAMES`` order).
        object_ids: the scene's object ids, the order of ``T_world_obj``'s second axis.
        T_world_obj: ``(K, N, 4, 4)`` object poses.
    """

    t: np.ndarray
    phase: tuple[str, ...]
    arm_q: np.ndarray
    hand_q: np.ndarray
    object_ids: tuple[str, ...]
    T_world_obj: np.ndarray = field(repr=False)


@dataclass(frozen=True)
class ExecutionOutcome:
    """What happened when a motion ran in physics.

    Attributes:
        grasp_success: the object rose more than ``lift_success_m`` in the hand during lift.
        place_success: the final pose is within the position, yaw, tilt and height tolerances.
        collision_free: no contact in :attr:`contacts` is a collision.
        others_undisturbed: no other object moved more than ``other_displacement_tol_m``.
        lift_m: the object's rise at the end of lift (m).
        position_error_m: x/y distance of the object's centre, predicted vs final (m).
        yaw_error_deg: yaw of the final vs the predicted pose (deg, signed, wrapped; to the
            nearest equivalent yaw of a symmetric object standing, 0 for a can).
        tilt_deg: angle of the pick-time up axis from world z at the end (deg).
        max_other_displacement_m: the largest motion of another object (m); 0 with none.
        other_displacements_m: per other object id, its motion (m).
        contacts: every robot-link contact with a non-robot body, and every contact of the pick
            object with another object (with the table only in ``held_contact_phases``), above
            ``contact_impulse_min``, merged per (phase, link, body), in order of appearance.
        phases: per executed phase (and the final ``"settle"``), its timing.
        T_world_obj_pick: ``(4, 4)`` true pose of the pick object when the motion started.
        T_world_obj_predicted: ``(4, 4)`` where the plan puts it.
        T_world_obj_final: ``(4, 4)`` where it ended.
        sim_time_s: simulated seconds of the motion and the final settling.
        wall_time_s: wall seconds of the whole call (world build included).
        real_time_factor: ``sim_time_s / wall_time_s``.
        reason: ``"success"`` or every failed check, ``"; "``-separated, readable.
        recording: sampled states when asked for (``record=True``), else None.
        lifted: the object rose more than ``lift_success_m`` by the end of lift.
        held_after_lift: at the end of lift the object's centre was near the palm.
        dropped_phase: the phase at whose end the object was first found out of the hand after
            being held: ``"lift"`` (it rose but was not held at the end of lift), ``"transfer"``
            or ``"descend"``; None when it never left the hand (or was never lifted).
        on_target: the final position, yaw and height are within their tolerances (the
            height: the object was released where it was put).
        upright: the final tilt is within its tolerance.
        T_world_others_start: per other object id, its ``(4, 4)`` true pose when the motion
            started (after settling).
        grasp_shift_m, grasp_shift_deg: how far the object moved and turned in the hand from
            the end of the approach (before the fingers close) to the end of the transfer
            (:func:`app.sim.grasp_hand.in_hand_change`, the grasp trials' shift); None when it
            was not held through the transfer.
        height_error_m: the final height of the object's centre minus the planned one (m).
        released: ``height_error_m`` within ``place_height_tol_m``: the object stayed where the
            hand put it down (not carried off between the open fingers).
        on_target_at_open, upright_at_open: when the hand began to open (the end of
            ``"descend"``) the object's position and yaw were within their tolerances of the
            plan's; its tilt was within its tolerance. A place check that fails at the end but
            held then is the release's. None when the motion has no descent.
        release_shift_m, release_turn_deg: how far the object's centre moved (x/y, m) and its
            yaw turned (deg, wrapped) from when the hand began to open to the end; None
            without a descent.
        fingers_blocked: the fingers (1-3) whose proximal flex at the end of the ``"open"``
            segment was more than ``HandDrives.blocked_tol`` above its open target: stopped
            while opening (:meth:`app.robot.model.HandDrives.blocked`).
        release_backoff: the retreat held the fingers, backed the palm off
            ``HandDrives.release_backoff_m`` and opened the hand again (a finger was stopped).
    """

    grasp_success: bool
    place_success: bool
    collision_free: bool
    others_undisturbed: bool
    lift_m: float
    position_error_m: float
    yaw_error_deg: float
    tilt_deg: float
    max_other_displacement_m: float
    other_displacements_m: dict[str, float]
    contacts: list[ExecutionContact]
    phases: list[PhaseTiming]
    T_world_obj_pick: np.ndarray = field(repr=False)
    T_world_obj_predicted: np.ndarray = field(repr=False)
    T_world_obj_final: np.ndarray = field(repr=False)
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    real_time_factor: float = 0.0
    reason: str = ""
    recording: ExecutionRecording | None = field(default=None, repr=False)
    lifted: bool = False
    held_after_lift: bool = False
    dropped_phase: str | None = None
    on_target: bool = False
    upright: bool = False
    T_world_others_start: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    grasp_shift_m: float | None = None
    grasp_shift_deg: float | None = None
    height_error_m: float = 0.0
    released: bool = True
    on_target_at_open: bool | None = None
    upright_at_open: bool | None = None
    release_shift_m: float | None = None
    release_turn_deg: float | None = None
    fingers_blocked: tuple[int, ...] = ()
    release_backoff: bool = False

    @property
    def success(self) -> bool:
        """Grasped, placed, collision-free and nothing else disturbed."""
        return (
            self.grasp_success
            and self.place_success
            and self.collision_free
            and self.others_undisturbed
        )

    @property
    def collisions(self) -> list[ExecutionContact]:
        """The contacts that fail the execution."""
        return [c for c in self.contacts if c.collision]

    @property
    def first_collision(self) -> ExecutionContact | None:
        """The colliding contact seen first (the earliest ``t_first``), or None."""
        return min(self.collisions, key=lambda c: c.t_first, default=None)


# --------------------------------------------------------------------------------------------
# The planned object motion
# --------------------------------------------------------------------------------------------


def _rigid(T: np.ndarray, field_name: str) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InputError(field_name, f"expected a finite (4, 4) transform, got shape {T.shape}")
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-4 or np.linalg.det(R) < 0.0:
        raise InputError(field_name, "the rotation part is not a proper rotation matrix")
    if np.abs(T[3] - [0.0, 0.0, 0.0, 1.0]).max() > 1e-9:
        raise InputError(field_name, "the last row of a rigid transform must be [0, 0, 0, 1]")
    return T


def object_motion_from_palms(T_world_palm_grasp: np.ndarray, T_world_palm_place: np.ndarray):
    """The world-frame motion ``(4, 4)`` of an object carried rigidly from the palm pose at the
    grasp to the palm pose at the place: ``T_world_palm_place @ inv(T_world_palm_grasp)``."""
    Tg = _rigid(T_world_palm_grasp, "T_world_palm_grasp")
    Tp = _rigid(T_world_palm_place, "T_world_palm_place")
    return Tp @ np.linalg.inv(Tg)


def object_motion_from_se2(pick: SE2, place: SE2) -> np.ndarray:
    """The world-frame motion ``(4, 4)`` that takes a point with SE(2) pose ``pick`` (e.g. the
    observed cloud centroid before the move) to ``place`` (the planner's ``x_p``): a rotation by
    ``place.yaw - pick.yaw`` about the vertical through the pick point, then the translation."""
    T_world_place = se2_to_matrix(place.x, place.y, place.yaw)
    T_world_pick = se2_to_matrix(pick.x, pick.y, pick.yaw)
    return T_world_place @ np.linalg.inv(T_world_pick)


# --------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------


def _check_trajectory(tr: JointTrajectory, field_name: str) -> None:
    t = np.asarray(tr.t, dtype=np.float64)
    q = np.asarray(tr.q, dtype=np.float64)
    qd = np.asarray(tr.qd, dtype=np.float64)
    if t.ndim != 1 or len(t) < 1:
        raise InputError(f"{field_name}.t", "expected a non-empty (T,) array of times")
    if q.shape != (len(t), 7) or qd.shape != (len(t), 7):
        raise InputError(
            field_name, f"expected q and qd of shape ({len(t)}, 7), got {q.shape} and {qd.shape}"
        )
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
        raise InputError(field_name, "times and joint values must be finite")
    if abs(t[0]) > 1e-9 or np.any(np.diff(t) <= 0.0):
        raise InputError(f"{field_name}.t", "times must start at 0 and increase strictly")
    lo, hi = ARM_Q_MIN - 1e-6, ARM_Q_MAX + 1e-6
    bad = np.argwhere((q < lo) | (q > hi))
    if len(bad):
        k, j = bad[0]
        raise InputError(
            f"{field_name}.q",
            f"{ARM_JOINT_NAMES[j]} = {q[k, j]:.3f} rad at t = {t[k]:.2f} s is outside its limits "
            f"[{ARM_Q_MIN[j]:.3f}, {ARM_Q_MAX[j]:.3f}]",
        )


def _check_motion(motion: PickPlaceMotion, config: ExecutorConfig) -> None:
    segs = motion.segments
    if not segs:
        raise InputError("motion.segments", "the motion has no segments")
    order = [MOTION_PHASES.index(s.phase) if s.phase in MOTION_PHASES else -1 for s in segs]
    for i, s in enumerate(segs):
        f = f"motion.segments[{i}]"
        if order[i] < 0:
            raise InputError(f"{f}.phase", f"unknown phase {s.phase!r}; phases: {MOTION_PHASES}")
        if i and order[i] <= order[i - 1]:
            raise InputError(
                f"{f}.phase", f"phase {s.phase!r} out of order; phases run {MOTION_PHASES}"
            )
        if s.gripper not in GRIPPER_COMMANDS:
            raise InputError(f"{f}.gripper", f"expected one of {GRIPPER_COMMANDS}, got {s.gripper}")
        if not (np.isfinite(s.preshape) and -1e-6 <= s.preshape <= math.pi / 2 + 1e-6):
            raise InputError(f"{f}.preshape", f"must be in [0, pi/2], got {s.preshape}")
        check_open_flex(s.open_flex, f"{f}.open_flex")
        _check_trajectory(s.trajectory, f"{f}.trajectory")
        if i:
            gap = np.abs(np.asarray(s.trajectory.q[0]) - np.asarray(segs[i - 1].trajectory.q[-1]))
            if gap.max() > config.max_start_gap_rad:
                raise InputError(
                    f"{f}.trajectory.q",
                    f"starts {gap.max():.3f} rad away from where {segs[i - 1].phase!r} ends "
                    f"(allowed {config.max_start_gap_rad} rad)",
                )
    phases = {s.phase for s in segs}
    missing = [p for p in REQUIRED_PHASES if p not in phases]
    if missing:
        raise InputError("motion.segments", f"the motion lacks the phase(s) {missing}")


def _initial_poses(
    spec: SceneSpec, truth: Mapping | None, world: SceneWorld
) -> dict[str, np.ndarray]:
    """Object id -> the pose to start from: the truth's where given, else the built pose."""
    poses = {oid: world.pose(oid) for oid in spec.object_ids}
    if truth is None:
        return poses
    objs = truth.get("objects") if isinstance(truth, Mapping) else None
    if not isinstance(objs, Sequence):
        raise InputError("truth.objects", "expected a list of {id, T_world_obj} entries")
    seen = set()
    for i, o in enumerate(objs):
        if not isinstance(o, Mapping) or "id" not in o or "T_world_obj" not in o:
            raise InputError(f"truth.objects[{i}]", "expected an entry with id and T_world_obj")
        oid = o["id"]
        if oid not in poses:
            raise InputError(
                f"truth.objects[{i}].id",
                f"object {oid!r} is not in scene {spec.name!r} ({', '.join(spec.object_ids)})",
            )
        poses[oid] = _rigid(o["T_world_obj"], f"truth.objects[{i}].T_world_obj")
        seen.add(oid)
    missing = [oid for oid in spec.object_ids if oid not in seen]
    if missing:
        raise InputError("truth.objects", f"no ground-truth pose for {missing}")
    return poses


# --------------------------------------------------------------------------------------------
# Execution
# --------------------------------------------------------------------------------------------


def _interp(tr: JointTrajectory, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation of ``q`` and ``qd`` (7,) at time ``t`` (clamped to the ends)."""
    ts = tr.t
    if t >= ts[-1]:
        return np.asarray(tr.q[-1], dtype=np.float64), np.zeros(7)
    if t <= ts[0]:
        return np.asarray(tr.q[0], dtype=np.float64), np.asarray(tr.qd[0], dtype=np.float64)
    k = int(np.searchsorted(ts, t, side="right")) - 1
    w = (t - ts[k]) / (ts[k + 1] - ts[k])
    q = (1.0 - w) * tr.q[k] + w * tr.q[k + 1]
    qd = (1.0 - w) * tr.qd[k] + w * tr.qd[k + 1]
    return np.asarray(q, dtype=np.float64), np.asarray(qd, dtype=np.float64)


def _standing_symmetry(model: ObjectModel, up_obj: np.ndarray) -> int:
    """The pick object's yaw symmetry (:func:`app.objects.library.yaw_symmetry`) when it stands
    on its base or its top (its own z axis vertical, within 1 deg), else 1 (lying on a side,
    a turn about world z is a turn of the object)."""
    if abs(float(up_obj[2])) < math.cos(math.radians(1.0)):
        return 1
    return yaw_symmetry(model)


def _symmetric_yaw_error(yaw_error_deg: float, n: int) -> float:
    """The yaw error to the nearest equivalent yaw of an object with ``n``-fold symmetry (deg,
    in ``(-180/n, 180/n]``; 0 for a symmetry under every turn, ``n`` = 0)."""
    if n == 0:
        return 0.0
    return _wrap_deg(n * yaw_error_deg) / n


def _yaw_of(v: np.ndarray) -> float:
    return math.atan2(float(v[1]), float(v[0]))


def _wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


def _horizontal_axis(up_obj: np.ndarray) -> np.ndarray:
    """A unit object-frame axis perpendicular to ``up_obj`` (for yaw comparisons)."""
    for e in np.eye(3):
        h = e - up_obj * float(e @ up_obj)
        if np.linalg.norm(h) > 0.5:
            return h / np.linalg.norm(h)
    raise AssertionError("unreachable")


def execute_motion(
    scene: SceneSpec,
    motion: PickPlaceMotion,
    pick_id: str,
    object_motion: np.ndarray,
    *,
    truth: Mapping | None = None,
    config: ExecutorConfig | None = None,
    record: bool = False,
    seed: int = 0,
) -> ExecutionOutcome:
    """Run ``motion`` with the iiwa + Reflex in ``scene``'s physics world and judge the outcome.

    Args:
        scene: the scene (table, objects and their library shapes).
        motion: the plan's motion, phases in :data:`app.types.MOTION_PHASES` order; must contain
            ``close``, ``lift`` and ``open``; its first arm position is where the robot starts.
        pick_id: the id of the object to move.
        object_motion: ``(4, 4)`` world-frame rigid motion the plan applies to the pick object,
            ``T_world_obj_place = object_motion @ T_world_obj_pick`` (see the module docstring;
            :func:`object_motion_from_palms`, :func:`object_motion_from_se2`).
        truth: a rendered capture's ground truth (``Capture.truth``: ``{"objects": [{"id",
            "T_world_obj"}, ...]}``): the objects start at those poses instead of the scene
            file's, so the world is the one the capture was rendered from.
        config: physics, drives, gripper script, thresholds.
        record: keep sampled states (every ``record_every_s``) in the outcome, for replay.
        seed: seeds the optional object-pose jitter (``pose_jitter_m``/``pose_jitter_yaw``);
            the same inputs and seed give the same outcome.

    Returns:
        :class:`ExecutionOutcome`.

    Raises:
        InputError: an unknown ``pick_id``, a malformed motion (unknown or out-of-order phases,
            segments that do not join, joints outside their limits), a bad ``object_motion`` or
            ``truth``.
    """
    wall0 = time.perf_counter()
    c = config or ExecutorConfig()
    if pick_id not in scene.object_ids:
        raise InputError(
            "pick_id",
            f"no object {pick_id!r} in scene {scene.name!r}; objects: "
            f"{', '.join(scene.object_ids)}",
        )
    A = _rigid(object_motion, "object_motion")
    _check_motion(motion, c)
    if c.contact_check_every < 1:
        raise InputError("config.contact_check_every", "must be >= 1")

    run = _WorldRun(scene, motion, truth, c, seed)
    return run.execute(motion, pick_id, A, record=record, wall0=wall0)


class _WorldRun:
    """One physics world with the robot in it, executing motions one after the other (a single
    plan: one; a sequence: one per task). Built and settled once; every :meth:`execute` runs a
    motion from where the previous one left the robot and the objects, and judges it."""

    def __init__(
        self,
        scene: SceneSpec,
        first: PickPlaceMotion,
        truth: Mapping | None,
        c: ExecutorConfig,
        seed: int,
    ) -> None:
        self.scene, self.c = scene, c
        world = build_world(scene, c.world)
        self.world = world
        px = world.physx
        self.px = px
        self.dt = px.config.timestep
        poses0 = _initial_poses(scene, truth, world)
        rng = np.random.default_rng(seed)
        for oid in scene.object_ids:
            T = poses0[oid].copy()
            if c.pose_jitter_m > 0.0 or c.pose_jitter_yaw > 0.0:
                dx, dy = rng.normal(0.0, c.pose_jitter_m, 2)
                R_z = se2_to_matrix(0.0, 0.0, float(rng.normal(0.0, c.pose_jitter_yaw)))[:3, :3]
                T[:3, :3] = R_z @ T[:3, :3]  # turned about its own vertical
                T[:2, 3] += (dx, dy)
            px.set_body_pose(world.bodies[oid], T)

        robot = px.load_robot(default_urdf_path(visuals=False))
        self.robot = robot
        self.robot_links = set(robot.link_names)
        seg0 = first.segments[0]
        q_start = np.asarray(seg0.trajectory.q[0], dtype=np.float64)
        robot.set_qpos(q_start, ARM_JOINT_NAMES)
        robot.set_qpos([seg0.preshape, seg0.preshape], PRESHAPE_JOINTS)
        robot.set_drive(c.arm_stiffness, c.arm_damping, c.arm_force_limits, ARM_JOINT_NAMES)
        set_hand_drives(robot, c.hand, seg0.open_flex)
        robot.set_targets(q_start, np.zeros(7), ARM_JOINT_NAMES)
        robot.set_targets([seg0.preshape] * 2, joint_names=PRESHAPE_JOINTS)
        robot.set_qpos(np.full(3, seg0.open_flex), PROXIMAL_JOINTS)
        robot.set_targets(np.full(3, seg0.open_flex), joint_names=PROXIMAL_JOINTS)
        robot.set_targets(np.zeros(3), joint_names=DISTAL_JOINTS)
        self.arm_idx = [robot.joint_names.index(n) for n in ARM_JOINT_NAMES]
        self.hand_idx = [robot.joint_names.index(n) for n in HAND_JOINT_NAMES]
        self.prox_idx = [robot.joint_names.index(n) for n in PROXIMAL_JOINTS]
        self.dist_idx = [robot.joint_names.index(n) for n in DISTAL_JOINTS]
        self.q_target = q_start
        self.steps = 0
        # current flex targets (all fingers alike)
        self.finger = {"prox": seg0.open_flex, "dist": 0.0}

        # Objects settle under a robot holding still at its start (it should touch nothing).
        n_settle = max(0, round(c.settle_before_s / self.dt))
        for _ in range(n_settle):
            robot.compensate_gravity()
            px.step()

    def execute(
        self,
        motion: PickPlaceMotion,
        pick_id: str,
        A: np.ndarray,
        *,
        record: bool = False,
        wall0: float | None = None,
    ) -> ExecutionOutcome:
        """Run ``motion`` (it must start where the robot was last commanded) and judge it;
        ``wall0``: when the wall time of the outcome starts (default now)."""
        wall0 = time.perf_counter() if wall0 is None else wall0
        scene, c, world, px, robot, dt = (
            self.scene,
            self.c,
            self.world,
            self.px,
            self.robot,
            self.dt,
        )
        robot_links, arm_idx, hand_idx = self.robot_links, self.arm_idx, self.hand_idx
        first = motion.segments[0]
        model = world.models[pick_id]
        bounds = np.asarray(model.visual.bounds, dtype=np.float64)
        centre_obj = 0.5 * (bounds[0] + bounds[1])
        half_extent = 0.5 * float(np.max(bounds[1] - bounds[0]))
        others = [oid for oid in scene.object_ids if oid != pick_id]
        T_pick = world.pose(pick_id)
        T_others0 = {oid: world.pose(oid) for oid in others}
        up_obj = T_pick[:3, :3].T @ np.array([0.0, 0.0, 1.0])
        watched = frozenset(robot_links | {pick_id})  # the contacts that can matter

        # ------------------------------------------------------------ stepping
        contacts: dict[tuple[str, str, str], list] = {}
        rec: dict[str, list] = {"t": [], "phase": [], "arm": [], "hand": [], "T": []}
        rec_every = max(1, round(c.record_every_s / dt))
        finger = self.finger

        def observe(phase: str) -> None:
            k = self.steps
            t_now = k * dt
            if k % c.contact_check_every == 0:
                for con in px.contacts(involving=watched):
                    if con.impulse <= c.contact_impulse_min:
                        continue
                    a, b = con.name_a, con.name_b
                    if a in robot_links and b in robot_links:
                        continue  # self-contact
                    if a in robot_links or b in robot_links:
                        link, body = (a, b) if a in robot_links else (b, a)
                        collision = (
                            phase in c.collision_phases
                            and body != pick_id
                            and link not in c.ignored_links
                        )
                    elif pick_id in (a, b):
                        link, body = pick_id, (b if a == pick_id else a)
                        collision = phase in c.held_contact_phases
                        if body == world.table.name and not collision:
                            continue  # resting on the table: not news
                    else:
                        continue
                    key = (phase, link, body)
                    if key in contacts:
                        contacts[key][0] = max(contacts[key][0], con.impulse)
                    else:
                        contacts[key] = [con.impulse, t_now, collision]
            if record and k % rec_every == 0:
                qpos = robot.qpos()
                rec["t"].append(t_now)
                rec["phase"].append(phase)
                rec["arm"].append(qpos[arm_idx])
                rec["hand"].append(qpos[hand_idx])
                rec["T"].append(np.stack([world.pose(oid) for oid in scene.object_ids]))

        def step(phase: str) -> None:
            robot.compensate_gravity()
            px.step()
            self.steps += 1
            observe(phase)

        def set_fingers(prox: float, dist: float, prox_d: float = 0.0, dist_d: float = 0.0) -> None:
            robot.set_targets(np.full(3, prox), np.full(3, prox_d), PROXIMAL_JOINTS)
            robot.set_targets(np.full(3, dist), np.full(3, dist_d), DISTAL_JOINTS)

        def held_now() -> bool:
            T = world.pose(pick_id)
            centre = T[:3, :3] @ centre_obj + T[:3, 3]
            palm = robot.link_pose(PALM_LINK)[:3, 3]
            return bool(np.linalg.norm(centre - palm) < half_extent + c.held_margin_m)

        observe(first.phase)
        t_sim0 = self.steps * dt
        timings: list[PhaseTiming] = []
        lift_m = 0.0
        held_after_lift = False
        dropped_in: str | None = None
        T_palm_obj_grasp: np.ndarray | None = None
        shift: tuple[float, float] | None = None
        T_open: np.ndarray | None = None  # the object's pose when the hand began to open
        blocked: list[int] = []
        backed_off = False

        def palm_obj() -> np.ndarray:
            return np.linalg.inv(robot.link_pose(PALM_LINK)) @ world.pose(pick_id)

        for seg in motion.segments:
            w0 = time.perf_counter()
            s0 = self.steps * dt
            tr = seg.trajectory
            duration = tr.duration
            ramp_from = (finger["prox"], finger["dist"])
            if seg.gripper == "close":
                ramp_to, ramp_s = (c.hand.proximal_close, c.hand.distal_close), c.hand.close_s
                duration = max(duration, c.hand.grip_s)
            elif seg.gripper == "open":
                ramp_to, ramp_s = (seg.open_flex, 0.0), c.hand.open_s
                make_room_to_open(robot, seg.open_flex)
                if ramp_from != ramp_to:  # a closed hand (or another open one): let go at once
                    qpos = robot.qpos()
                    ramp_from = release_start(qpos[self.prox_idx], qpos[self.dist_idx])
                    duration = max(duration, c.hand.open_s)
            else:
                ramp_to, ramp_s = ramp_from, 0.0
            robot.set_targets([seg.preshape] * 2, joint_names=PRESHAPE_JOINTS)
            # A finger the object stopped while the hand opened: the retreat holds every finger
            # where it is, backs the palm off ``release_backoff_m`` and opens the hand again
            # there before it goes on (the grasp trials' release).
            backing = (
                seg.gripper == "open"
                and seg.backoff_t is not None
                and bool(blocked)
                and c.hand.release_backoff_m > 0.0
            )
            if backing:
                qpos = robot.qpos()
                set_fingers(*release_start(qpos[self.prox_idx], qpos[self.dist_idx]))
            n = max(1, round(duration / dt))
            for k in range(n):
                t = duration * (k + 1) / n
                q, qd = _interp(tr, t)
                robot.set_targets(q, qd, ARM_JOINT_NAMES)
                if ramp_s > 0.0 and not backing:
                    set_fingers(*finger_targets(t, ramp_from, ramp_to, ramp_s))
                step(seg.phase)
                if backing and t >= seg.backoff_t - 0.5 * dt:
                    backing, backed_off = False, True
                    robot.set_targets(q, np.zeros(7), ARM_JOINT_NAMES)  # the palm waits here
                    qpos = robot.qpos()
                    again = release_start(qpos[self.prox_idx], qpos[self.dist_idx])
                    for j in range(max(1, round(c.hand.open_s / dt))):
                        set_fingers(*finger_targets((j + 1) * dt, again, ramp_to, c.hand.open_s))
                        step(seg.phase)
            finger["prox"], finger["dist"] = ramp_to
            set_fingers(*ramp_to)
            if seg.gripper == "open":
                set_open_stop(robot, seg.open_flex)
            self.q_target = np.asarray(tr.q[-1], dtype=np.float64)
            robot.set_targets(self.q_target, np.zeros(7), ARM_JOINT_NAMES)
            if seg.phase == "open":  # the release: did every finger open?
                blocked = list(c.hand.blocked(robot.qpos()[self.prox_idx], seg.open_flex))
            if seg.phase == "descend":
                T_open = world.pose(pick_id)  # where the hand begins to let go of it
            if seg.phase == "approach":
                T_palm_obj_grasp = palm_obj()  # the in-hand pose before the fingers close
            elif seg.phase == "lift":
                lift_m = float(world.pose(pick_id)[2, 3] - T_pick[2, 3])
                held_after_lift = held_now()
            elif seg.phase in ("transfer", "descend") and held_after_lift and dropped_in is None:
                if not held_now():
                    dropped_in = seg.phase
                elif seg.phase == "transfer" and T_palm_obj_grasp is not None:
                    shift = in_hand_change(T_palm_obj_grasp, palm_obj(), centre_obj)
            timings.append(
                PhaseTiming(
                    seg.phase, s0 - t_sim0, self.steps * dt - t_sim0, time.perf_counter() - w0
                )
            )

        w0, s0 = time.perf_counter(), self.steps * dt
        n_after = max(0, round(c.settle_after_release_s / dt))
        for _ in range(n_after):
            step(SETTLE_PHASE)
        timings.append(
            PhaseTiming(
                SETTLE_PHASE, s0 - t_sim0, self.steps * dt - t_sim0, time.perf_counter() - w0
            )
        )
        sim_time = self.steps * dt - t_sim0
        return _judge(
            self,
            pick_id,
            A,
            T_pick,
            T_others0,
            centre_obj,
            up_obj,
            contacts,
            t_sim0,
            timings,
            lift_m,
            held_after_lift,
            dropped_in,
            rec if record else None,
            sim_time,
            wall0,
            shift,
            T_open,
            tuple(blocked),
            backed_off,
        )


def _judge(
    run: _WorldRun,
    pick_id: str,
    A: np.ndarray,
    T_pick: np.ndarray,
    T_others0: dict[str, np.ndarray],
    centre_obj: np.ndarray,
    up_obj: np.ndarray,
    contacts: dict,
    t_sim0: float,
    timings: list[PhaseTiming],
    lift_m: float,
    held_after_lift: bool,
    dropped_in: str | None,
    rec: dict | None,
    sim_time: float,
    wall0: float,
    shift: tuple[float, float] | None = None,
    T_open: np.ndarray | None = None,
    blocked: tuple[int, ...] = (),
    backed_off: bool = False,
) -> ExecutionOutcome:
    """The checks of one executed motion (see the module docstring)."""
    c, world, scene = run.c, run.world, run.scene
    others = list(T_others0)
    T_final = world.pose(pick_id)
    T_pred = A @ T_pick
    h_obj = _horizontal_axis(up_obj)
    symmetry = _standing_symmetry(world.models[pick_id], up_obj)

    def centre(T: np.ndarray) -> np.ndarray:
        return T[:3, :3] @ centre_obj + T[:3, 3]

    def moved(Ta: np.ndarray, Tb: np.ndarray) -> float:  # x/y distance of the centres (m)
        return float(np.hypot(*(centre(Ta)[:2] - centre(Tb)[:2])))

    def turn(Ta: np.ndarray, Tb: np.ndarray) -> float:  # yaw, to the nearest look-alike (deg)
        yaw = _wrap_deg(math.degrees(_yaw_of(Ta[:3, :3] @ h_obj) - _yaw_of(Tb[:3, :3] @ h_obj)))
        return float(_symmetric_yaw_error(yaw, symmetry))

    def tilt_of(T: np.ndarray) -> float:
        return math.degrees(math.acos(float(np.clip((T[:3, :3] @ up_obj)[2], -1.0, 1.0))))

    position_error = moved(T_final, T_pred)
    height_error = float(centre(T_final)[2] - centre(T_pred)[2])
    released = abs(height_error) <= c.place_height_tol_m
    yaw_error = turn(T_final, T_pred)
    tilt = tilt_of(T_final)
    on_target_at_open = upright_at_open = release_shift = release_turn = None
    if T_open is not None:
        on_target_at_open = bool(
            moved(T_open, T_pred) <= c.place_position_tol_m
            and abs(turn(T_open, T_pred)) <= c.place_yaw_tol_deg
        )
        upright_at_open = bool(tilt_of(T_open) <= c.place_tilt_tol_deg)
        release_shift = moved(T_final, T_open)
        release_turn = turn(T_final, T_open)
    disp = {
        oid: float(np.linalg.norm(world.pose(oid)[:3, 3] - T_others0[oid][:3, 3])) for oid in others
    }
    max_disp = max(disp.values(), default=0.0)

    contact_list = [
        ExecutionContact(
            phase,
            link,
            body,
            float(v[0]),
            float(v[1] - t_sim0),
            bool(v[2]),
            "held_object" if link == pick_id else "robot",
        )
        for (phase, link, body), v in contacts.items()
    ]
    contact_list.sort(key=lambda x: (x.t_first, x.link, x.body))
    collisions = [x for x in contact_list if x.collision]

    lifted = lift_m > c.lift_success_m
    grasp_ok = lifted and held_after_lift
    on_target = (
        position_error <= c.place_position_tol_m
        and abs(yaw_error) <= c.place_yaw_tol_deg
        and released
    )
    upright = tilt <= c.place_tilt_tol_deg
    place_ok = grasp_ok and on_target and upright
    if lifted and not held_after_lift:
        dropped_in = "lift"
    others_ok = max_disp <= c.other_displacement_tol_m

    reasons: list[str] = []
    for x in collisions[:_MAX_REASON_CONTACTS]:
        reasons.append("collision: " + x.describe())
    if len(collisions) > _MAX_REASON_CONTACTS:
        reasons.append(f"{len(collisions) - _MAX_REASON_CONTACTS} more colliding contacts")
    if not grasp_ok:
        if lift_m <= c.lift_success_m:
            reasons.append(
                f"grasp failed: {pick_id} rose {lift_m * 100:.1f} cm during lift "
                f"(needs > {c.lift_success_m * 100:.1f} cm)"
            )
        else:
            reasons.append(f"grasp failed: {pick_id} rose but is not held by the hand after lift")
    else:
        if dropped_in is not None:
            reasons.append(f"{pick_id} dropped out of the hand during {dropped_in}")
        if not released:
            where = "above" if height_error > 0 else "below"
            reasons.append(
                f"place failed: {pick_id} ended {abs(height_error) * 100:.1f} cm {where} the "
                f"planned place (tolerance {c.place_height_tol_m * 100:.1f} cm)"
                + (": the open hand did not let go of it" if height_error > 0 else "")
            )
        if position_error > c.place_position_tol_m:
            reasons.append(
                f"place failed: {pick_id} ended {position_error * 100:.1f} cm from the planned "
                f"place (tolerance {c.place_position_tol_m * 100:.1f} cm)"
            )
        if abs(yaw_error) > c.place_yaw_tol_deg:
            reasons.append(
                f"place failed: yaw off by {yaw_error:.1f} deg (tolerance "
                f"{c.place_yaw_tol_deg:.0f} deg)"
            )
        if tilt > c.place_tilt_tol_deg:
            reasons.append(
                f"place failed: {pick_id} tilted {tilt:.1f} deg from its pick-time up axis "
                f"(tolerance {c.place_tilt_tol_deg:.0f} deg; not upright on the same face)"
            )
    for oid, d in sorted(disp.items(), key=lambda kv: -kv[1]):
        if d > c.other_displacement_tol_m:
            reasons.append(
                f"{oid} was moved {d * 100:.1f} cm (tolerance "
                f"{c.other_displacement_tol_m * 100:.1f} cm)"
            )

    recording = None
    if rec is not None:
        recording = ExecutionRecording(
            t=np.asarray(rec["t"]) - t_sim0,
            phase=tuple(rec["phase"]),
            arm_q=np.asarray(rec["arm"]).reshape(-1, 7),
            hand_q=np.asarray(rec["hand"]).reshape(-1, len(HAND_JOINT_NAMES)),
            object_ids=scene.object_ids,
            T_world_obj=np.asarray(rec["T"]).reshape(-1, len(scene.object_ids), 4, 4),
        )
    wall = time.perf_counter() - wall0
    return ExecutionOutcome(
        grasp_success=bool(grasp_ok),
        place_success=bool(place_ok),
        collision_free=not collisions,
        others_undisturbed=bool(others_ok),
        lift_m=lift_m,
        position_error_m=position_error,
        yaw_error_deg=float(yaw_error),
        tilt_deg=float(tilt),
        max_other_displacement_m=float(max_disp),
        other_displacements_m=disp,
        contacts=contact_list,
        phases=timings,
        T_world_obj_pick=T_pick,
        T_world_obj_predicted=T_pred,
        T_world_obj_final=T_final,
        sim_time_s=float(sim_time),
        wall_time_s=float(wall),
        real_time_factor=float(sim_time / wall) if wall > 0 else 0.0,
        reason="; ".join(reasons) if reasons else "success",
        recording=recording,
        lifted=bool(lifted),
        held_after_lift=bool(held_after_lift),
        dropped_phase=dropped_in,
        on_target=bool(on_target),
        upright=bool(upright),
        T_world_others_start=T_others0,
        grasp_shift_m=None if shift is None else shift[0],
        grasp_shift_deg=None if shift is None else shift[1],
        height_error_m=height_error,
        released=bool(released),
        on_target_at_open=on_target_at_open,
        upright_at_open=upright_at_open,
        release_shift_m=release_shift,
        release_turn_deg=release_turn,
        fingers_blocked=tuple(blocked),
        release_backoff=bool(backed_off),
    )


# --------------------------------------------------------------------------------------------
# A sequence of motions in one world
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SequenceStep:
    """One task of a sequence to execute: its motion, the object it moves and the plan's rigid
    motion of that object (``object_motion``, as for :func:`execute_motion`)."""

    motion: PickPlaceMotion
    pick_id: str
    object_motion: np.ndarray


@dataclass(frozen=True)
class SequenceOutcome:
    """What happened when a sequence ran in one physics world.

    Attributes:
        tasks: per executed step, its :class:`ExecutionOutcome` (the single plan's checks:
            grasp, place, collisions, the other objects undisturbed during that step); the
            execution stops after the first step that fails.
        n_steps: the steps asked for.
        untouched_undisturbed: no object that no step moves moved more than
            ``other_displacement_tol_m`` over the whole sequence.
        untouched_displacements_m: per such object, its motion from the sequence's start (m).
        max_untouched_displacement_m: the largest of them (0 without any).
        sim_time_s, wall_time_s: of the whole sequence (world build included in the wall time).
        reason: ``"success"`` or the first failed step's reason, then the disturbed objects.
    """

    tasks: list[ExecutionOutcome]
    n_steps: int
    untouched_undisturbed: bool
    untouched_displacements_m: dict[str, float]
    max_untouched_displacement_m: float
    sim_time_s: float
    wall_time_s: float
    reason: str

    @property
    def success(self) -> bool:
        """Every step ran and succeeded, and nothing else was disturbed."""
        return (
            len(self.tasks) == self.n_steps
            and all(t.success for t in self.tasks)
            and self.untouched_undisturbed
        )


def execute_sequence(
    scene: SceneSpec,
    steps: Sequence[SequenceStep],
    *,
    truth: Mapping | None = None,
    config: ExecutorConfig | None = None,
    record: bool = False,
    seed: int = 0,
) -> SequenceOutcome:
    """Run the steps' motions one after the other in ONE physics world of ``scene`` and judge
    each as :func:`execute_motion` judges a single plan; the objects stay where the previous
    steps left them. Step ``k + 1``'s motion must start where step ``k``'s ends (within
    ``max_start_gap_rad``: the planner chains them, :func:`app.planning.rearrange.plan_sequence`).
    The execution stops after the first failed step.

    Raises:
        InputError: no steps, an unknown ``steps[k].pick_id``, a malformed
            ``steps[k].motion`` / ``object_motion``, motions that do not chain.
    """
    wall0 = time.perf_counter()
    c = config or ExecutorConfig()
    if not steps:
        raise InputError("steps", "no steps to execute")
    if c.contact_check_every < 1:
        raise InputError("config.contact_check_every", "must be >= 1")
    motions = []
    prev_end = None
    for k, s in enumerate(steps):
        if s.pick_id not in scene.object_ids:
            raise InputError(
                f"steps[{k}].pick_id",
                f"no object {s.pick_id!r} in scene {scene.name!r}; objects: "
                f"{', '.join(scene.object_ids)}",
            )
        A = _rigid(s.object_motion, f"steps[{k}].object_motion")
        try:
            _check_motion(s.motion, c)
        except InputError as exc:
            raise InputError(f"steps[{k}].{exc.field}", exc.message) from None
        q0 = np.asarray(s.motion.segments[0].trajectory.q[0], dtype=np.float64)
        if prev_end is not None:
            gap = float(np.abs(q0 - prev_end).max())
            if gap > c.max_start_gap_rad:
                raise InputError(
                    f"steps[{k}].motion",
                    f"starts {gap:.3f} rad from where step {k - 1} ends (at most "
                    f"{c.max_start_gap_rad} rad): the motions of a sequence must chain",
                )
        prev_end = np.asarray(s.motion.segments[-1].trajectory.q[-1], dtype=np.float64)
        motions.append(A)
    run = _WorldRun(scene, steps[0].motion, truth, c, seed)
    moved = {s.pick_id for s in steps}
    untouched = [oid for oid in scene.object_ids if oid not in moved]
    T0 = {oid: run.world.pose(oid) for oid in untouched}
    outcomes: list[ExecutionOutcome] = []
    sim = 0.0
    for k, (s, A) in enumerate(zip(steps, motions, strict=True)):
        out = run.execute(s.motion, s.pick_id, A, record=record, wall0=wall0 if k == 0 else None)
        outcomes.append(out)
        sim += out.sim_time_s
        if not out.success:
            break
    disp = {
        oid: float(np.linalg.norm(run.world.pose(oid)[:3, 3] - T0[oid][:3, 3])) for oid in untouched
    }
    max_disp = max(disp.values(), default=0.0)
    ok = max_disp <= c.other_displacement_tol_m
    reasons = [
        f"step {k} ({s.pick_id}): {o.reason}"
        for k, (s, o) in enumerate(zip(steps, outcomes, strict=False))
        if not o.success
    ]
    if len(outcomes) < len(steps):
        reasons.append(f"steps {len(outcomes)}..{len(steps) - 1} not run")
    for oid, d in sorted(disp.items(), key=lambda kv: -kv[1]):
        if d > c.other_displacement_tol_m:
            reasons.append(
                f"{oid} (moved by no step) was moved {d * 100:.1f} cm over the sequence "
                f"(tolerance {c.other_displacement_tol_m * 100:.1f} cm)"
            )
    return SequenceOutcome(
        tasks=outcomes,
        n_steps=len(steps),
        untouched_undisturbed=bool(ok),
        untouched_displacements_m=disp,
        max_untouched_displacement_m=float(max_disp),
        sim_time_s=float(sim),
        wall_time_s=float(time.perf_counter() - wall0),
        reason="; ".join(reasons) if reasons else "success",
    )
