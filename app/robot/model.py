"""Facts of the robot: a KUKA LBR iiwa 14 R820 arm with a Reflex TakkTile 2 hand on its flange.

Everything here is plain data (numpy only); :mod:`app.robot.urdf` turns it into a URDF and
:mod:`app.robot.spheres` into a sphere model.

Arm
---
Joint and link names follow pybullet_data's ``kuka_iiwa/model.urdf`` (``lbr_iiwa_joint_1..7``,
``lbr_iiwa_link_0..7``) so that its meshes line up with our link frames. The joint origins below
are the ones of that model; they realise the iiwa 14 R820's offsets: base->J2 0.1575 + 0.2025 =
0.36 m, J2->J4 0.2045 + 0.2155 = 0.42 m, J4->J6 0.1845 + 0.2155 = 0.40 m, J6->flange 0.081 +
0.045 = 0.126 m (the flange is 0.045 m along z of ``lbr_iiwa_link_7``, the top of its mesh).

Limits: position (deg) +-170, 120, 170, 120, 170, 120, 175; velocity (deg/s) 85, 85, 100, 75, 130,
135, 135 (KUKA data sheet); torque (N m) 320, 320, 176, 176, 110, 40, 40 (iiwa 14 data sheet).
KUKA publishes no acceleration limits; we chose ``ARM_ACC_LIMITS = 3 * ARM_VEL_LIMITS`` per
second (each joint reaches full speed in 1/3 s), a moderate value for trajectory timing that
stays well inside what the drives manage.

Hand (Reflex TakkTile 2, modelled from primitives)
--------------------------------------------------
* ``reflex_base``: the palm body, a 0.09 x 0.09 x 0.05 m box whose bottom face sits on the flange
  (fixed joint ``reflex_mount`` from ``lbr_iiwa_link_7``, no rotation: palm normal = flange z).
* ``reflex_palm``: the tool frame (docs/ARCHITECTURE.md): origin at the centre of the palm's
  contact surface (0.05 m above the flange), +z the palm normal away from the wrist, +x from the
  thumb toward fingers 1 and 2. ``T_flange_palm`` is a pure translation of 0.05 m along z.
* Fingers 1 and 2 stand at ``x = +0.045`` (the palm's +x edge), ``y = +0.026`` and ``-0.026``
  (swivel axes 52 mm apart); finger 3 (thumb) at ``x = -0.045, y = 0``, fixed opposite them.
* Each finger: a flex joint ``reflex_proximal_i`` 0.010 m above the palm surface, a proximal link
  of 0.076 m (flex axis to distal joint), a distal joint ``reflex_distal_i`` and a 0.040 m distal
  link. At flex 0 the fingers point straight along the palm normal (+z); a positive flex closes
  the finger toward the palm normal axis through the palm centre (toward the opposing finger),
  a negative one spreads it outward. The real fingers open beyond straight: RightHand Robotics'
  description of the hand (``reflex-ros-pkg``, ``reflex_visualizer/urdf/full_reflex_model.urdf
  .xacro``) puts the proximal links at the driver's zero, the open hand, along the palm plane.
  This model's flex range is [-0.2, 2.8]. A grasp opens its hand one of two ways (its
  ``open_flex``): straight (``HAND_DRIVES.proximal_open``, 0: a 74 mm gap between the thumb
  and fingers 1/2, the hand every grasp dataset and the shipped grasp weights were made with) or
  spread (``HAND_DRIVES.proximal_spread``, -0.2 rad: the fingertips 23 mm further out each),
  the spread one where the object does not fit between straight fingers
  (:func:`app.planning.arm.open_flex_for`). Every hand releases spread
  (``HAND_DRIVES.proximal_release``). In simulation the open flex is also the fingers'
  lower stop (the tendon holds an open finger where its spool left it:
  :func:`app.sim.grasp_hand.set_hand_drives`); README, "The open hand".
* Preshape: ``reflex_preshape_1`` and ``reflex_preshape_2`` swivel fingers 1 and 2 about axes
  parallel to the palm normal, in [0, pi/2]. Sign convention: for the same value ``s``, finger 1
  turns by ``+s`` about palm +z and finger 2 by ``-s`` (its URDF axis is -z). At ``s = 0`` fingers
  1 and 2 both close toward the thumb (-x); at ``s = pi/2`` they close toward each other (finger
  1 toward -y, finger 2 toward +y: a pinch between fingers 1 and 2). The real hand couples the
  two through one motor: set both to the same value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "ALL_JOINT_NAMES",
    "ARM_ACC_LIMITS",
    "ARM_DRIVE_DAMPING",
    "ARM_DRIVE_STIFFNESS",
    "ARM_EFFORT_LIMITS",
    "ARM_HOME_Q",
    "ARM_JOINTS",
    "ARM_JOINT_NAMES",
    "ARM_LINK_INERTIALS",
    "ARM_LINK_NAMES",
    "ARM_Q_MAX",
    "ARM_Q_MIN",
    "ARM_VEL_LIMITS",
    "CAREFUL_CARRY_LIMITS",
    "CARRY_LIMITS",
    "FINGER_DISTAL_LENGTH",
    "FINGER_PROXIMAL_LENGTH",
    "FLANGE_LINK",
    "HAND",
    "HAND_BASE_LINK",
    "HAND_DRIVES",
    "HAND_JOINTS",
    "HAND_JOINT_NAMES",
    "HAND_LINK_NAMES",
    "HAND_Q_MAX",
    "HAND_Q_MIN",
    "PALM_LINK",
    "T_FLANGE_PALM",
    "T_LINK7_FLANGE",
    "T_LINK7_PALM",
    "CarryLimits",
    "HandDrives",
    "HandGeometry",
    "JointSpec",
    "check_open_flex",
    "hand_joints",
    "hand_q",
]


@dataclass(frozen=True)
class JointSpec:
    """One URDF joint.

    Attributes:
        name: joint name.
        parent, child: link names.
        xyz, rpy: the joint origin in the parent link frame (URDF convention: fixed-axis
            roll-pitch-yaw, ``R = Rz(yaw) Ry(pitch) Rx(roll)``).
        axis: rotation axis in the child (= joint) frame; None for a fixed joint.
        lower, upper: position limits (rad).
        velocity: velocity limit (rad/s).
        effort: torque limit (N m).
    """

    name: str
    parent: str
    child: str
    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axis: tuple[float, float, float] | None = (0.0, 0.0, 1.0)
    lower: float = 0.0
    upper: float = 0.0
    velocity: float = 0.0
    effort: float = 0.0

    @property
    def fixed(self) -> bool:
        return self.axis is None

    def origin_matrix(self) -> np.ndarray:
        """``(4, 4)`` T_parent_joint (the child link frame at zero joint position)."""
        return _xyz_rpy_matrix(self.xyz, self.rpy)


def _xyz_rpy_matrix(xyz, rpy) -> np.ndarray:
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    T = np.eye(4)
    T[:3, :3] = [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
    T[:3, 3] = xyz
    return T


# --------------------------------------------------------------------------------------------
# Arm
# --------------------------------------------------------------------------------------------

_DEG = np.pi / 180.0
_HALF_PI = np.pi / 2

ARM_JOINT_NAMES: tuple[str, ...] = tuple(f"lbr_iiwa_joint_{i}" for i in range(1, 8))
ARM_LINK_NAMES: tuple[str, ...] = tuple(f"lbr_iiwa_link_{i}" for i in range(8))
FLANGE_LINK = "lbr_iiwa_link_7"

#: (7,) the ready pose motions start from and drivers start in (rad): the palm about 0.42 m above
#: the table in front of the robot, pointing down.
ARM_HOME_Q: tuple[float, ...] = (0.0, 0.3, 0.0, -1.7, 0.0, 1.1, 0.0)
#: (7,) position limits (rad).
ARM_Q_MAX: np.ndarray = np.array([170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0]) * _DEG
ARM_Q_MIN: np.ndarray = -ARM_Q_MAX
#: (7,) velocity limits (rad/s).
ARM_VEL_LIMITS: np.ndarray = np.array([85.0, 85.0, 100.0, 75.0, 130.0, 135.0, 135.0]) * _DEG
#: (7,) acceleration limits (rad/s^2): our choice, 3 x the velocity limit per second.
ARM_ACC_LIMITS: np.ndarray = 3.0 * ARM_VEL_LIMITS
#: (7,) torque limits (N m).
ARM_EFFORT_LIMITS: np.ndarray = np.array([320.0, 320.0, 176.0, 176.0, 110.0, 40.0, 40.0])

#: (7,) PD gains of the arm's joint drives in simulation (N m/rad, N m s/rad; gravity is
#: compensated separately, velocity targets are fed forward): stiff enough that the closing
#: fingers do not push the palm off the grasp (the grasp trials' hand rides on a 1e5 chain; with
#: a fifth of these gains 3 of 10 replayed grasps that held as floating-hand trials were not
#: lifted by the arm). The executor and the simulated driver use them.
ARM_DRIVE_STIFFNESS: tuple[float, ...] = (1e5, 1e5, 5e4, 5e4, 2.5e4, 1e4, 1e4)
ARM_DRIVE_DAMPING: tuple[float, ...] = (1760.0, 1760.0, 880.0, 880.0, 330.0, 132.0, 132.0)

# Joint origins (parent link frame -> child link frame at q = 0), as in pybullet's model.
_ARM_ORIGINS: tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...] = (
    ((0.0, 0.0, 0.1575), (0.0, 0.0, 0.0)),
    ((0.0, 0.0, 0.2025), (_HALF_PI, 0.0, np.pi)),
    ((0.0, 0.2045, 0.0), (_HALF_PI, 0.0, np.pi)),
    ((0.0, 0.0, 0.2155), (_HALF_PI, 0.0, 0.0)),
    ((0.0, 0.1845, 0.0), (-_HALF_PI, np.pi, 0.0)),
    ((0.0, 0.0, 0.2155), (_HALF_PI, 0.0, 0.0)),
    ((0.0, 0.081, 0.0), (-_HALF_PI, np.pi, 0.0)),
)

ARM_JOINTS: tuple[JointSpec, ...] = tuple(
    JointSpec(
        name=ARM_JOINT_NAMES[i],
        parent=ARM_LINK_NAMES[i],
        child=ARM_LINK_NAMES[i + 1],
        xyz=_ARM_ORIGINS[i][0],
        rpy=_ARM_ORIGINS[i][1],
        axis=(0.0, 0.0, 1.0),
        lower=float(ARM_Q_MIN[i]),
        upper=float(ARM_Q_MAX[i]),
        velocity=float(ARM_VEL_LIMITS[i]),
        effort=float(ARM_EFFORT_LIMITS[i]),
    )
    for i in range(7)
)

#: Arm link masses (kg) and centres of mass in the link frames (m), as in pybullet's model
#: (its base mass is 0 for a fixed base; we give it 5 kg).
ARM_LINK_INERTIALS: dict[str, tuple[float, tuple[float, float, float], tuple[float, float, float]]]
ARM_LINK_INERTIALS = {
    # name: (mass, com xyz, diagonal inertia)
    "lbr_iiwa_link_0": (5.0, (-0.1, 0.0, 0.07), (0.05, 0.06, 0.03)),
    "lbr_iiwa_link_1": (4.0, (0.0, -0.03, 0.12), (0.1, 0.09, 0.02)),
    "lbr_iiwa_link_2": (4.0, (0.0003, 0.059, 0.042), (0.05, 0.018, 0.044)),
    "lbr_iiwa_link_3": (3.0, (0.0, 0.03, 0.13), (0.08, 0.075, 0.01)),
    "lbr_iiwa_link_4": (2.7, (0.0, 0.067, 0.034), (0.03, 0.01, 0.029)),
    "lbr_iiwa_link_5": (1.7, (0.0001, 0.021, 0.076), (0.02, 0.018, 0.005)),
    "lbr_iiwa_link_6": (1.8, (0.0, 0.0006, 0.0004), (0.005, 0.0036, 0.0047)),
    "lbr_iiwa_link_7": (0.3, (0.0, 0.0, 0.02), (0.001, 0.001, 0.001)),
}

#: ``(4, 4)`` flange frame in ``lbr_iiwa_link_7``.
T_LINK7_FLANGE: np.ndarray = _xyz_rpy_matrix((0.0, 0.0, 0.045), (0.0, 0.0, 0.0))


# --------------------------------------------------------------------------------------------
# Hand
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class HandGeometry:
    """Dimensions of the Reflex TakkTile 2 model (metres, kilograms).

    The finger cross-section is ``finger_thickness`` along the closing direction and
    ``finger_width`` across it.
    """

    palm_size: tuple[float, float, float] = (0.09, 0.09, 0.05)
    finger_x: float = 0.045  # fingers 1/2 at +finger_x, thumb at -finger_x (palm frame)
    swivel_separation: float = 0.052  # distance between the swivel axes of fingers 1 and 2
    flex_height: float = 0.010  # flex axes above the palm contact surface
    swivel_radius: float = 0.011  # the swivel hubs of fingers 1/2, cylinders on the palm
    proximal_length: float = 0.076
    distal_length: float = 0.040
    finger_width: float = 0.020
    finger_thickness: float = 0.016
    palm_mass: float = 0.60
    swivel_mass: float = 0.02
    proximal_mass: float = 0.05
    distal_mass: float = 0.03
    preshape_range: tuple[float, float] = (0.0, np.pi / 2)
    proximal_range: tuple[float, float] = (-0.2, 2.8)
    distal_range: tuple[float, float] = (0.0, 1.5)
    preshape_velocity: float = 2.0  # rad/s
    flex_velocity: float = 4.0  # rad/s
    preshape_effort: float = 2.0  # N m
    flex_effort: float = 5.0  # N m


HAND = HandGeometry()
FINGER_PROXIMAL_LENGTH = HAND.proximal_length
FINGER_DISTAL_LENGTH = HAND.distal_length
PALM_LINK = "reflex_palm"
HAND_BASE_LINK = "reflex_base"

#: Hand joints in the order of a hand configuration vector ``q_hand`` (8,).
HAND_JOINT_NAMES: tuple[str, ...] = (
    "reflex_preshape_1",
    "reflex_preshape_2",
    "reflex_proximal_1",
    "reflex_proximal_2",
    "reflex_proximal_3",
    "reflex_distal_1",
    "reflex_distal_2",
    "reflex_distal_3",
)
ALL_JOINT_NAMES: tuple[str, ...] = ARM_JOINT_NAMES + HAND_JOINT_NAMES


def hand_joints(h: HandGeometry) -> tuple[JointSpec, ...]:
    depth = h.palm_size[2]
    y = h.swivel_separation / 2
    joints = [
        JointSpec("reflex_mount", FLANGE_LINK, HAND_BASE_LINK, (0.0, 0.0, 0.045), axis=None),
        JointSpec("reflex_palm_joint", HAND_BASE_LINK, PALM_LINK, (0.0, 0.0, depth), axis=None),
    ]
    # Finger frames: z along the finger at flex 0, x the closing direction, flex about +y.
    # Fingers 1/2 close toward -x of the palm at preshape 0: their frames are turned by pi.
    for i, (sy, axis_z) in ((1, (1.0, 1.0)), (2, (-1.0, -1.0))):
        joints.append(
            JointSpec(
                f"reflex_preshape_{i}",
                HAND_BASE_LINK,
                f"reflex_swivel_link_{i}",
                (h.finger_x, sy * y, depth),
                (0.0, 0.0, np.pi),
                axis=(0.0, 0.0, axis_z),
                lower=h.preshape_range[0],
                upper=h.preshape_range[1],
                velocity=h.preshape_velocity,
                effort=h.preshape_effort,
            )
        )
    parents = {
        1: ("reflex_swivel_link_1", (0.0, 0.0, h.flex_height), (0.0, 0.0, 0.0)),
        2: ("reflex_swivel_link_2", (0.0, 0.0, h.flex_height), (0.0, 0.0, 0.0)),
        3: (HAND_BASE_LINK, (-h.finger_x, 0.0, depth + h.flex_height), (0.0, 0.0, 0.0)),
    }
    for i in (1, 2, 3):
        parent, xyz, rpy = parents[i]
        joints.append(
            JointSpec(
                f"reflex_proximal_{i}",
                parent,
                f"reflex_proximal_link_{i}",
                xyz,
                rpy,
                axis=(0.0, 1.0, 0.0),
                lower=h.proximal_range[0],
                upper=h.proximal_range[1],
                velocity=h.flex_velocity,
                effort=h.flex_effort,
            )
        )
    for i in (1, 2, 3):
        joints.append(
            JointSpec(
                f"reflex_distal_{i}",
                f"reflex_proximal_link_{i}",
                f"reflex_distal_link_{i}",
                (0.0, 0.0, h.proximal_length),
                axis=(0.0, 1.0, 0.0),
                lower=h.distal_range[0],
                upper=h.distal_range[1],
                velocity=h.flex_velocity,
                effort=h.flex_effort,
            )
        )
    return tuple(joints)


HAND_JOINTS: tuple[JointSpec, ...] = hand_joints(HAND)
HAND_LINK_NAMES: tuple[str, ...] = (
    HAND_BASE_LINK,
    PALM_LINK,
    "reflex_swivel_link_1",
    "reflex_swivel_link_2",
    "reflex_proximal_link_1",
    "reflex_proximal_link_2",
    "reflex_proximal_link_3",
    "reflex_distal_link_1",
    "reflex_distal_link_2",
    "reflex_distal_link_3",
)

#: ``(4, 4)`` palm tool frame in the flange frame and in ``lbr_iiwa_link_7``.
T_FLANGE_PALM: np.ndarray = _xyz_rpy_matrix((0.0, 0.0, HAND.palm_size[2]), (0.0, 0.0, 0.0))
T_LINK7_PALM: np.ndarray = T_LINK7_FLANGE @ T_FLANGE_PALM

#: Hand joint limits (8,) in HAND_JOINT_NAMES order.
_HAND_BY_NAME = {j.name: j for j in HAND_JOINTS}
HAND_Q_MIN: np.ndarray = np.array([_HAND_BY_NAME[n].lower for n in HAND_JOINT_NAMES])
HAND_Q_MAX: np.ndarray = np.array([_HAND_BY_NAME[n].upper for n in HAND_JOINT_NAMES])


def hand_q(preshape: float = 0.0, proximal: float = 0.0, distal: float = 0.0) -> np.ndarray:
    """A hand configuration ``(8,)`` in HAND_JOINT_NAMES order: both swivels at ``preshape``,
    every proximal flex at ``proximal`` and every distal flex at ``distal``."""
    return np.array([preshape, preshape, proximal, proximal, proximal, distal, distal, distal])


# --------------------------------------------------------------------------------------------
# Hand drives and carrying limits (every simulation of the hand: grasp trials and execution)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class HandDrives:
    """The Reflex's joint drives and gripper script in simulation (N m/rad, N m s/rad, N m, rad,
    s). The grasp trials and the executor build the same drives from this and close, squeeze and
    open the hand step for step alike (``app.sim.grasp_hand.set_hand_drives`` and
    ``finger_targets``); measured settings: ``shared/notes/sapien.md``.

    Attributes:
        preshape_stiffness, preshape_damping, preshape_force_limit: swivel drives.
        finger_stiffness, finger_damping: flex drives (proximal and distal).
        finger_force_limit, thumb_force_limit: proximal flex torque limits of fingers 1+2 and
            of the thumb (with equal limits fingers 1 and 2 overpower the thumb).
        distal_force_scale: distal torque limits as a fraction of the proximal ones.
        proximal_open: proximal flex of the straight open hand (before the grasp; the distal
            flex opens to 0): 0 = every finger straight along the palm
            normal.
        proximal_spread: proximal flex of the spread open hand (negative: outward, the lower
            end of ``HandGeometry.proximal_range``); a grasp's ``open_flex`` is one of the two.
        proximal_release: proximal flex the hand opens to at the release, whatever its grasp
            opened to: spread. A hand opened straight can keep the object it carried wedged
            between its fingers (on the benchmark a can and a mug rose with the retreating
            hand; opened spread, both were let go and placed).
        proximal_close, distal_close: flex targets of a closed hand.
        close_s: the closing ramp (smoothstep, velocity feedforward); squeeze_s: the closed
            hold that follows it before the hand may move; open_s: the opening ramp.
        link_friction: friction (static = dynamic) of every hand link (the simulation's default
            material).
        blocked_tol: a finger whose proximal flex at the end of the opening ramp is more than
            this above its open target was stopped by the object (the flex sensors tell).
        release_backoff_m: a release in which a finger was stopped holds every finger where it
            is (no squeeze), backs the palm off this far along the retreat, and opens again:
            the stopped finger lay across the object's top and swings out above it (opening it
            in place pressed it into the object, and the retreat dragged the object off).
    """

    preshape_stiffness: float = 1e4
    preshape_damping: float = 20.0
    preshape_force_limit: float = 10.0
    finger_stiffness: float = 3e3
    finger_damping: float = 5.0
    finger_force_limit: float = 2.0
    thumb_force_limit: float = 4.0
    distal_force_scale: float = 0.5
    proximal_open: float = 0.0
    proximal_spread: float = -0.2
    proximal_release: float = -0.2
    proximal_close: float = 1.9
    distal_close: float = 1.4
    close_s: float = 0.6
    squeeze_s: float = 0.3
    open_s: float = 0.5
    link_friction: float = 1.5
    blocked_tol: float = 0.1
    release_backoff_m: float = 0.03

    @property
    def grip_s(self) -> float:
        """Closing ramp plus squeeze: how long the hand holds still at the grasp."""
        return self.close_s + self.squeeze_s

    def blocked(self, q_proximal, open_flex: float) -> tuple[int, ...]:
        """The fingers (1-3) whose measured proximal flex ``(3,)`` after the opening ramp is
        more than ``blocked_tol`` above ``open_flex``: the object stopped them."""
        q = np.asarray(q_proximal, dtype=np.float64).reshape(3)
        return tuple(i + 1 for i, f in enumerate(q) if f > float(open_flex) + self.blocked_tol)


HAND_DRIVES = HandDrives()


def check_open_flex(value, field: str = "open_flex") -> float:
    """``value`` as the proximal flex of an open hand (rad), between the spread and the
    straight open hand (``[HAND_DRIVES.proximal_spread, HAND_DRIVES.proximal_open]``), or a
    :class:`app.errors.InputError` naming ``field``."""
    from app.errors import check_range

    d = HAND_DRIVES
    return check_range(value, d.proximal_spread, d.proximal_open, field, "open flex")


@dataclass(frozen=True)
class CarryLimits:
    """How fast the palm may move (m/s, m/s^2, rad/s, rad/s^2).

    The motion's straight palm lines (approach, lift, descend, retreat) follow a trapezoidal
    speed profile at ``line_speed`` / ``line_accel``; while the hand holds the object the
    transfer's palm stays within ``speed``, ``accel``, ``angular_speed`` and
    ``angular_accel`` (the joint-space timing is slowed down where it would exceed them). The
    grasp trials lift with the same line profile and carry at these limits, so a grasp labelled
    a success has held through a carry at least as hard as the one it is executed with.
    """

    line_speed: float = 0.25
    line_accel: float = 1.0
    speed: float = 0.6
    accel: float = 2.0
    angular_speed: float = 1.5
    angular_accel: float = 5.0

    def scaled(self, k: float) -> CarryLimits:
        """The same motion ``1 / k`` times slower: speeds times ``k``, accelerations times
        ``k ** 2`` (``0 < k <= 1``)."""
        from app.errors import InputError

        if not (math.isfinite(k) and 0.0 < k <= 1.0):
            raise InputError("k", f"the carry limits' scale must be in (0, 1], got {k}")
        return CarryLimits(
            line_speed=self.line_speed * k,
            line_accel=self.line_accel * k * k,
            speed=self.speed * k,
            accel=self.accel * k * k,
            angular_speed=self.angular_speed * k,
            angular_accel=self.angular_accel * k * k,
        )


CARRY_LIMITS = CarryLimits()

#: The careful carry: :data:`CARRY_LIMITS` at half speed (a quarter of the accelerations), for
#: plans whose grasp the model rates low (a ``low_grasp_confidence`` caution,
#: :attr:`app.planning.motion.MotionConfig.careful_carry`). Gentler than the carry the grasp
#: trials label with, so F stays a lower bound. README, "Grasp confidence".
CAREFUL_CARRY_LIMITS = CARRY_LIMITS.scaled(0.5)
