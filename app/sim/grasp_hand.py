"""A floating Reflex TakkTile 2 hand for simulated grasp trials: URDF generation.

The hand is built from primitive collision boxes (no meshes, no visuals) on top of a 6-DoF chain
from a fixed base link: three prismatic joints (x, y, z of the base frame) and three revolute
joints (about z, y, x). The chain lets PD drives move the hand with physical forces; teleporting
the root fails every grasp (``shared/notes/sapien.md``).

Hand frames follow docs/ARCHITECTURE.md: the link ``reflex_palm`` has its origin at the centre of
the palm contact surface, +z the palm normal (approach direction), +x from the thumb (finger 3)
toward fingers 1 and 2. Joints: ``reflex_preshape_1``, ``reflex_preshape_2`` (swivels of fingers 1
and 2 about the palm normal, opposite senses, in [0, pi/2]; at pi/2 fingers 1 and 2 face each
other), ``reflex_proximal_1..3`` and ``reflex_distal_1..3`` (flexion; positive closes).

The geometry is generated here from the Reflex facts of DESIGN.md (fingers 1 and 2 52 mm apart,
proximal ~0.076 m to the distal joint) because app/robot has no hand-only builder.
"""

from __future__ import annotations

import hashlib
import math
import os
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

__all__ = [
    "CHAIN_JOINTS",
    "DISTAL_JOINTS",
    "FINGER_JOINTS",
    "HAND_JOINTS",
    "PALM_LINK",
    "PRESHAPE_JOINTS",
    "PROXIMAL_JOINTS",
    "FloatingHandConfig",
    "floating_hand_urdf",
    "set_hand_drives",
    "write_floating_hand_urdf",
]

PALM_LINK = "reflex_palm"
CHAIN_JOINTS: tuple[str, ...] = (
    "float_x",
    "float_y",
    "float_z",
    "float_rz",
    "float_ry",
    "float_rx",
)
PRESHAPE_JOINTS: tuple[str, ...] = ("reflex_preshape_1", "reflex_preshape_2")
PROXIMAL_JOINTS: tuple[str, ...] = ("reflex_proximal_1", "reflex_proximal_2", "reflex_proximal_3")
DISTAL_JOINTS: tuple[str, ...] = ("reflex_distal_1", "reflex_distal_2", "reflex_distal_3")
FINGER_JOINTS: tuple[str, ...] = PROXIMAL_JOINTS + DISTAL_JOINTS
HAND_JOINTS: tuple[str, ...] = PRESHAPE_JOINTS + FINGER_JOINTS


def set_hand_drives(robot, c) -> None:
    """PD drives of the Reflex joints of ``robot`` (an ``app.sim.physx.Robot``) from a config
    ``c`` with ``preshape_stiffness/_damping/_force_limit``, ``finger_stiffness/_damping``,
    ``finger_force_limit`` (fingers 1 and 2), ``thumb_force_limit`` and ``distal_force_scale``
    (the grasp trials' and the executor's configs): the same hand is driven alike in both."""
    robot.set_drive(
        c.preshape_stiffness, c.preshape_damping, c.preshape_force_limit, PRESHAPE_JOINTS
    )
    f_prox = [c.finger_force_limit, c.finger_force_limit, c.thumb_force_limit]
    robot.set_drive(c.finger_stiffness, c.finger_damping, f_prox, PROXIMAL_JOINTS)
    robot.set_drive(
        c.finger_stiffness,
        c.finger_damping,
        [f * c.distal_force_scale for f in f_prox],
        DISTAL_JOINTS,
    )


@dataclass(frozen=True)
class FloatingHandConfig:
    """Geometry (m, rad, kg) of the floating hand.

    Attributes:
        palm_size: palm collision box (x, y, z); its top face is the palm surface (z = 0).
        finger_x: |x| of the finger knuckles (thumb at -x, fingers 1 and 2 at +x).
        finger_spacing: y distance between fingers 1 and 2.
        knuckle_height: z of the proximal joints above the palm surface.
        proximal_length, distal_length: link lengths along the finger.
        finger_width, finger_thickness: finger cross-section (across / along the closing
            direction).
        proximal_limit, distal_limit: upper flexion limits.
        palm_mass, finger_link_mass, chain_link_mass: masses.
        travel: range of each prismatic chain joint (+-).
    """

    palm_size: tuple[float, float, float] = (0.09, 0.10, 0.06)
    finger_x: float = 0.055
    finger_spacing: float = 0.052
    knuckle_height: float = 0.012
    proximal_length: float = 0.076
    distal_length: float = 0.045
    finger_width: float = 0.020
    finger_thickness: float = 0.016
    proximal_limit: float = 2.0
    distal_limit: float = 1.8
    palm_mass: float = 0.4
    finger_link_mass: float = 0.03
    chain_link_mass: float = 0.05
    travel: float = 1.0


def _inertial(mass: float, size: tuple[float, float, float], xyz: str = "0 0 0") -> str:
    x, y, z = size
    ixx = mass * (y * y + z * z) / 12.0
    iyy = mass * (x * x + z * z) / 12.0
    izz = mass * (x * x + y * y) / 12.0
    return (
        f'<inertial><origin xyz="{xyz}"/><mass value="{mass:.6g}"/>'
        f'<inertia ixx="{ixx:.6g}" iyy="{iyy:.6g}" izz="{izz:.6g}" ixy="0" ixz="0" iyz="0"/>'
        "</inertial>"
    )


def _box_link(name: str, mass: float, size: tuple[float, float, float], xyz: str) -> str:
    sx, sy, sz = size
    return (
        f'<link name="{name}">{_inertial(mass, size, xyz)}'
        f'<collision><origin xyz="{xyz}"/><geometry><box size="{sx:.6g} {sy:.6g} {sz:.6g}"/>'
        "</geometry></collision></link>"
    )


def _empty_link(name: str, mass: float) -> str:
    return f'<link name="{name}">{_inertial(mass, (0.02, 0.02, 0.02))}</link>'


def _joint(
    name: str,
    kind: str,
    parent: str,
    child: str,
    xyz: str = "0 0 0",
    rpy: str = "0 0 0",
    axis: str = "0 0 1",
    lower: float = 0.0,
    upper: float = 0.0,
) -> str:
    s = (
        f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="{xyz}" rpy="{rpy}"/>'
    )
    if kind != "fixed":
        s += (
            f'<axis xyz="{axis}"/>'
            f'<limit lower="{lower:.6g}" upper="{upper:.6g}" effort="1000" velocity="10"/>'
        )
    return s + "</joint>"


def floating_hand_urdf(config: FloatingHandConfig = FloatingHandConfig()) -> str:
    """The URDF text of the floating hand (collision only, no visuals, no meshes).

    Active joints, in order: :data:`CHAIN_JOINTS` (prismatic x, y, z of the base frame, then
    revolute about z, y, x), then the hand joints.
    """
    c = config
    parts = ['<?xml version="1.0"?>', '<robot name="floating_reflex">']
    parts.append(_empty_link("float_base", c.chain_link_mass))
    chain_links = ["float_base", "float_lx", "float_ly", "float_lz", "float_lrz", "float_lry"]
    axes = ["1 0 0", "0 1 0", "0 0 1", "0 0 1", "0 1 0", "1 0 0"]
    for i, joint in enumerate(CHAIN_JOINTS):
        parent = chain_links[i]
        child = chain_links[i + 1] if i + 1 < len(chain_links) else "float_lrx"
        parts.append(_empty_link(child, c.chain_link_mass))
        prismatic = i < 3
        lim = c.travel if prismatic else math.pi
        parts.append(
            _joint(
                joint,
                "prismatic" if prismatic else "revolute",
                parent,
                child,
                axis=axes[i],
                lower=-lim,
                upper=lim,
            )
        )
    # Palm: box below the palm surface (z = 0), origin = centre of the contact surface.
    px, py, pz = c.palm_size
    parts.append(_box_link(PALM_LINK, c.palm_mass, (px, py, pz), f"0 0 {-pz / 2 - 0.002:.6g}"))
    parts.append(_joint("float_palm_fixed", "fixed", "float_lrx", PALM_LINK))

    half = c.finger_spacing / 2.0
    # (finger index, knuckle xyz, yaw of the finger base so that local +x is the closing
    # direction at preshape 0, swivel axis sign or None for the fixed thumb)
    fingers = [
        (1, (c.finger_x, half), math.pi, 1.0),
        (2, (c.finger_x, -half), math.pi, -1.0),
        (3, (-c.finger_x, 0.0), 0.0, None),
    ]
    finger_size_p = (c.finger_thickness, c.finger_width, c.proximal_length)
    finger_size_d = (c.finger_thickness, c.finger_width, c.distal_length)
    for k, (x, y), yaw, swivel in fingers:
        base = f"reflex_swivel_{k}" if swivel is not None else f"reflex_thumb_base_{k}"
        parts.append(_empty_link(base, c.finger_link_mass))
        xyz = f"{x:.6g} {y:.6g} {c.knuckle_height:.6g}"
        if swivel is None:
            parts.append(
                _joint(f"reflex_thumb_fixed_{k}", "fixed", PALM_LINK, base, xyz, f"0 0 {yaw:.6g}")
            )
        else:
            parts.append(
                _joint(
                    f"reflex_preshape_{k}",
                    "revolute",
                    PALM_LINK,
                    base,
                    xyz,
                    f"0 0 {yaw:.6g}",
                    axis=f"0 0 {swivel:g}",
                    lower=0.0,
                    upper=math.pi / 2,
                )
            )
        prox, dist = f"reflex_proximal_link_{k}", f"reflex_distal_link_{k}"
        parts.append(
            _box_link(prox, c.finger_link_mass, finger_size_p, f"0 0 {c.proximal_length / 2:.6g}")
        )
        # Positive rotation about local +y moves the finger's tip (+z) toward local +x.
        parts.append(
            _joint(
                f"reflex_proximal_{k}",
                "revolute",
                base,
                prox,
                axis="0 1 0",
                lower=0.0,
                upper=c.proximal_limit,
            )
        )
        parts.append(
            _box_link(dist, c.finger_link_mass, finger_size_d, f"0 0 {c.distal_length / 2:.6g}")
        )
        parts.append(
            _joint(
                f"reflex_distal_{k}",
                "revolute",
                prox,
                dist,
                xyz=f"0 0 {c.proximal_length:.6g}",
                axis="0 1 0",
                lower=0.0,
                upper=c.distal_limit,
            )
        )
    parts.append("</robot>")
    return "\n".join(parts)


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
