"""The robot's Reflex TakkTile 2 hand, floating, for simulated grasp trials; the hand's drives and
gripper ramps, shared by the trials and the executor.

The floating hand is the robot model's hand (:func:`app.robot.urdf.hand_urdf_lines`: the same
links, collision shapes and their poses, inertials, joint axes and limits) bolted to a 6-DoF
chain instead of the iiwa's flange: three prismatic joints along the world axes x, y, z, then
three revolute joints about z, y, x (intrinsic: ``R = Rz(a) Ry(b) Rx(c)``). The chain's base is
world-aligned and its end frame is the palm frame ``reflex_palm``, so palm positions are the
prismatic values (plus the base position) and a turn about world z is the first revolute joint.
PD drives move the hand with physical forces; teleporting the root fails every grasp
(``shared/notes/sapien.md``).

Hand frames follow docs/ARCHITECTURE.md: ``reflex_palm`` has its origin at the centre of the palm
contact surface, +z the palm normal (approach direction), +x from the thumb toward fingers 1 and
2. Joints: ``reflex_preshape_1``, ``reflex_preshape_2`` (swivels of fingers 1 and 2),
``reflex_proximal_1..3`` and ``reflex_distal_1..3`` (flexion; positive closes).
"""

from __future__ import annotations

import hashlib
import math
import os
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from app.robot import model as m
from app.robot.model import HAND_DRIVES, HandDrives
from app.robot.urdf import hand_urdf_lines

__all__ = [
    "CHAIN_JOINTS",
    "DISTAL_JOINTS",
    "FINGER_JOINTS",
    "HAND_JOINTS",
    "HELD_MARGIN_M",
    "PALM_LINK",
    "PRESHAPE_JOINTS",
    "PROXIMAL_JOINTS",
    "FloatingHandConfig",
    "chain_angles",
    "finger_targets",
    "floating_hand_urdf",
    "grip_targets",
    "in_hand_change",
    "make_room_to_open",
    "set_hand_drives",
    "set_open_stop",
    "write_floating_hand_urdf",
]

PALM_LINK = m.PALM_LINK
CHAIN_JOINTS: tuple[str, ...] = (
    "float_x",
    "float_y",
    "float_z",
    "float_rz",
    "float_ry",
    "float_rx",
)
PRESHAPE_JOINTS: tuple[str, ...] = m.HAND_JOINT_NAMES[:2]
PROXIMAL_JOINTS: tuple[str, ...] = m.HAND_JOINT_NAMES[2:5]
DISTAL_JOINTS: tuple[str, ...] = m.HAND_JOINT_NAMES[5:8]
FINGER_JOINTS: tuple[str, ...] = PROXIMAL_JOINTS + DISTAL_JOINTS
HAND_JOINTS: tuple[str, ...] = m.HAND_JOINT_NAMES
#: An object is in the hand while its centre is within half its largest extent plus this of the
#: palm origin (the fingers' reach): the grasp trials' and the executor's one criterion.
HELD_MARGIN_M = 0.15
#: The chain's last link: its frame is the palm frame.
_CHAIN_END = "float_palm"


def in_hand_change(
    T_palm_obj_a: np.ndarray, T_palm_obj_b: np.ndarray, centre_obj: np.ndarray
) -> tuple[float, float]:
    """How far the object's centre moved (m) and how far the object turned (deg) in the palm
    frame between two in-hand poses ``T_palm_obj`` ``(4, 4)``; ``centre_obj`` ``(3,)`` in the
    object frame. The one measure of the trials' slip and shift and of the executor's shift."""
    centre_a = T_palm_obj_a[:3, :3] @ centre_obj + T_palm_obj_a[:3, 3]
    centre_b = T_palm_obj_b[:3, :3] @ centre_obj + T_palm_obj_b[:3, 3]
    R = T_palm_obj_a[:3, :3].T @ T_palm_obj_b[:3, :3]
    turn = math.degrees(math.acos(float(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))
    return float(np.linalg.norm(centre_b - centre_a)), turn


def set_hand_drives(
    robot, drives: HandDrives = HAND_DRIVES, open_flex: float | None = None
) -> None:
    """The PD drives of the Reflex joints of ``robot`` (an ``app.sim.physx.Robot``: the floating
    hand or the iiwa + Reflex) from ``drives``, and the fingers' open stop at ``open_flex``
    (default ``drives.proximal_open``; :func:`set_open_stop`): the one place the hand's drives
    are set."""
    d = drives
    robot.set_drive(
        d.preshape_stiffness, d.preshape_damping, d.preshape_force_limit, PRESHAPE_JOINTS
    )
    f_prox = [d.finger_force_limit, d.finger_force_limit, d.thumb_force_limit]
    robot.set_drive(d.finger_stiffness, d.finger_damping, f_prox, PROXIMAL_JOINTS)
    robot.set_drive(
        d.finger_stiffness,
        d.finger_damping,
        [f * d.distal_force_scale for f in f_prox],
        DISTAL_JOINTS,
    )
    set_open_stop(robot, d.proximal_open if open_flex is None else open_flex)


def set_open_stop(robot, open_flex: float) -> None:
    """The proximal joints' lower limit at ``open_flex`` (rad): an open finger is held where the
    tendon's spool left it and pushing on it does not bend it further open (a PD drive alone
    lets a spread finger yield outward, and a spread hand then holds far fewer grasps: README,
    "The open hand"). ``open_flex`` must lie in ``HandGeometry.proximal_range``."""
    lo, hi = m.HAND.proximal_range
    if not (lo - 1e-9 <= open_flex <= hi):
        raise ValueError(f"open_flex {open_flex} is outside the flex range [{lo}, {hi}]")
    robot.set_limits(open_flex, hi, PROXIMAL_JOINTS)


def _smooth(s: float) -> tuple[float, float]:
    """Smoothstep value and derivative on [0, 1]."""
    s = min(max(s, 0.0), 1.0)
    return 3 * s * s - 2 * s * s * s, 6 * s - 6 * s * s


def finger_targets(t: float, start: tuple, end: tuple, ramp_s: float) -> tuple:
    """The flex drive targets ``(proximal, distal, proximal rate, distal rate)`` at ``t`` seconds
    into a gripper ramp from ``start`` to ``end`` (each ``(proximal, distal)``, rad: floats for
    all three fingers alike, or ``(3,)`` arrays, one per finger) over ``ramp_s`` (smoothstep,
    velocity feedforward; held at ``end`` after it). The trials and the executor close
    (``HandDrives.close_s``, then squeeze) the hand with this, step for step; the executor opens
    it with this from where each finger is (:func:`release_start`)."""
    if ramp_s <= 0.0:
        return end[0], end[1], 0.0, 0.0
    s, ds = _smooth(t / ramp_s)
    rate = ds / ramp_s if t < ramp_s else 0.0
    return (
        start[0] + (end[0] - start[0]) * s,
        start[1] + (end[1] - start[1]) * s,
        (end[0] - start[0]) * rate,
        (end[1] - start[1]) * rate,
    )


def make_room_to_open(robot, open_flex: float) -> None:
    """Before the hand opens to ``open_flex``: where that is wider than the fingers' open stop
    now, the stop goes there first (the fingers need the room while they open); once the hand
    is open, :func:`set_open_stop` puts the stop at ``open_flex``."""
    if open_flex < robot.joint_info(PROXIMAL_JOINTS[0]).lower:
        set_open_stop(robot, open_flex)


def grip_targets(
    t: float, drives: HandDrives = HAND_DRIVES, open_flex: float | None = None
) -> tuple:
    """The flex drive targets (as :func:`finger_targets`) at ``t`` seconds into the grip: the
    closing ramp from the open hand (``open_flex``, default ``drives.proximal_open``) over
    ``close_s``, then held closed (the squeeze): the trials' grip, and the executor's
    ``"close"`` segment from the open hand (:func:`finger_targets` with the same ends), step for
    step."""
    d = drives
    start = d.proximal_open if open_flex is None else open_flex
    return finger_targets(t, (start, 0.0), (d.proximal_close, d.distal_close), d.close_s)


def release_start(q_proximal: np.ndarray, q_distal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where the opening ramp starts: each finger's measured flex ``(3,)`` (rad), not the closed
    targets. A closed hand's targets lie far beyond the fingers the object stops (1.9 / 1.4 rad
    against 0.0-0.3), so a ramp down from them frees the fingers one by one, each when the
    target passes it, while the others still squeeze: the last ones shove the released object
    (a box placed 5 mm above the table turned 20-30 deg). From the measured positions every
    finger lets go at once."""
    return (
        np.asarray(q_proximal, dtype=np.float64).copy(),
        np.asarray(q_distal, dtype=np.float64).copy(),
    )


@dataclass(frozen=True)
class FloatingHandConfig:
    """The 6-DoF chain that carries the floating hand (m, kg).

    Attributes:
        chain_link_mass: mass of each of the chain's massless-in-spirit links (PhysX needs one).
        travel: range of each prismatic joint (+-) around the chain's base.
        geometry: the hand on the chain: the robot's (:data:`app.robot.model.HAND`), or a
            variant of it to compare in the trials.
    """

    chain_link_mass: float = 0.05
    travel: float = 1.0
    geometry: m.HandGeometry = m.HAND


def _empty_link(name: str, mass: float) -> str:
    i = mass * 0.02**2 / 6.0
    return (
        f'  <link name="{name}"><inertial><origin xyz="0 0 0"/><mass value="{mass:.6g}"/>'
        f'<inertia ixx="{i:.6g}" iyy="{i:.6g}" izz="{i:.6g}" ixy="0" ixz="0" iyz="0"/>'
        "</inertial></link>"
    )


def _chain_joint(name: str, kind: str, parent: str, child: str, axis: str, lim: float) -> str:
    return (
        f'  <joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="{axis}"/>'
        f'<limit lower="{-lim:.6g}" upper="{lim:.6g}" effort="1000" velocity="10"/></joint>'
    )


def floating_hand_urdf(config: FloatingHandConfig = FloatingHandConfig()) -> str:
    """The URDF text of the floating hand (collision only, no visuals, no meshes).

    Active joints, in order: :data:`CHAIN_JOINTS` (prismatic along world x, y, z of the
    base, then revolute about z, y, x), then the hand joints (:data:`HAND_JOINTS`).
    """
    c = config
    lines = [
        '<?xml version="1.0"?>',
        "<!-- Generated by app/sim/grasp_hand.py: the robot's hand on a 6-DoF chain. -->",
        '<robot name="floating_reflex">',
        _empty_link("float_base", c.chain_link_mass),
    ]
    links = ["float_base", "float_lx", "float_ly", "float_lz", "float_lrz", "float_lry", _CHAIN_END]
    axes = ["1 0 0", "0 1 0", "0 0 1", "0 0 1", "0 1 0", "1 0 0"]
    for i, joint in enumerate(CHAIN_JOINTS):
        lines.append(_empty_link(links[i + 1], c.chain_link_mass))
        prismatic = i < 3
        lines.append(
            _chain_joint(
                joint,
                "prismatic" if prismatic else "revolute",
                links[i],
                links[i + 1],
                axes[i],
                c.travel if prismatic else 2.0 * math.pi,
            )
        )
    depth = c.geometry.palm_size[2]
    lines += hand_urdf_lines(
        visuals=False, mount_parent=_CHAIN_END, mount_xyz=(0.0, 0.0, -depth), hand=c.geometry
    )
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


def chain_angles(R_world_palm: np.ndarray) -> np.ndarray:
    """The chain's revolute values ``(3,)`` ``(a, b, c)`` with ``R = Rz(a) Ry(b) Rx(c)`` for a
    palm orientation ``(3, 3)`` (``b`` in [-pi/2, pi/2])."""
    R = np.asarray(R_world_palm, dtype=np.float64)
    b = -math.asin(float(np.clip(R[2, 0], -1.0, 1.0)))
    if abs(R[2, 0]) < 1.0 - 1e-9:
        a = math.atan2(R[1, 0], R[0, 0])
        c = math.atan2(R[2, 1], R[2, 2])
    else:  # b = +-pi/2: only a - c (or a + c) is defined; put it all in a
        a = math.atan2(-R[0, 1], R[1, 1])
        c = 0.0
    return np.array([a, b, c])


def write_floating_hand_urdf(
    config: FloatingHandConfig = FloatingHandConfig(), directory: Path | None = None
) -> Path:
    """Write :func:`floating_hand_urdf` to a file named by its content hash (reused when it
    exists) and return the path. ``directory`` defaults to the system temp dir."""
    text = floating_hand_urdf(config)
    digest = hashlib.sha1(repr(sorted(asdict(config).items())).encode() + text.encode())
    d = Path(directory) if directory is not None else Path(tempfile.gettempdir())
    path = d / f"pnp_floating_reflex_{digest.hexdigest()[:12]}.urdf"
    if not path.is_file():
        d.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(text)
        os.replace(tmp, path)
    return path
