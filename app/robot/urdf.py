"""URDF of the iiwa 14 + Reflex TakkTile 2, generated from :mod:`app.robot.model`.

The XML is written here from the model's facts. The arm's meshes are pybullet_data's
``kuka_iiwa/meshes`` (``.obj`` visuals, ``.stl`` collisions), referenced by absolute path found at
run time; the hand is made of primitives (boxes and cylinders).

Variants (file names inside ``out_dir``):

* ``iiwa14_reflex.urdf``: arm + hand with visuals (viser, yourdfpy, pytorch-kinematics).
* ``iiwa14_reflex_collision.urdf``: arm + hand, no ``<visual>`` (what SAPIEN can load here).
* ``iiwa14.urdf`` / ``iiwa14_collision.urdf``: the arm alone.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from dataclasses import replace
from pathlib import Path
from xml.sax.saxutils import quoteattr

from app.robot import model as m

__all__ = [
    "cache_dir",
    "default_urdf_path",
    "hand_link_shapes",
    "hand_urdf_lines",
    "joint_limits_from_urdf",
    "mesh_dir",
    "urdf_filename",
    "urdf_text",
    "write_urdf",
]


def mesh_dir() -> Path:
    """Folder of pybullet_data's iiwa meshes (absolute)."""
    import pybullet_data

    path = Path(pybullet_data.getDataPath()) / "kuka_iiwa" / "meshes"
    if not (path / "link_0.stl").is_file():
        raise FileNotFoundError(f"pybullet_data's kuka_iiwa meshes are missing under {path}")
    return path.resolve()


def urdf_filename(*, visuals: bool = True, hand: bool = True) -> str:
    """The file name of a URDF variant."""
    return ("iiwa14_reflex" if hand else "iiwa14") + ("" if visuals else "_collision") + ".urdf"


def _f(x: float) -> str:
    return repr(float(x)) if x != 0.0 else "0"


def _vec(v) -> str:
    return " ".join(_f(x) for x in v)


def _origin(xyz=(0.0, 0.0, 0.0), rpy=(0.0, 0.0, 0.0)) -> str:
    return f'<origin xyz="{_vec(xyz)}" rpy="{_vec(rpy)}"/>'


def _inertial(mass: float, com, diag) -> list[str]:
    ixx, iyy, izz = diag
    return [
        "    <inertial>",
        f"      {_origin(com)}",
        f'      <mass value="{_f(mass)}"/>',
        f'      <inertia ixx="{_f(ixx)}" ixy="0" ixz="0" iyy="{_f(iyy)}" iyz="0" izz="{_f(izz)}"/>',
        "    </inertial>",
    ]


def _box_inertia(mass: float, size) -> tuple[float, float, float]:
    x, y, z = size
    return (
        mass * (y * y + z * z) / 12.0,
        mass * (x * x + z * z) / 12.0,
        mass * (x * x + y * y) / 12.0,
    )


def _geometry_element(
    tag: str, geometry: str, xyz=(0.0, 0.0, 0.0), material: str | None = None
) -> list[str]:
    lines = [f"    <{tag}>", f"      {_origin(xyz)}", f"      <geometry>{geometry}</geometry>"]
    if material is not None:
        lines.append(f'      <material name="{material}"/>')
    lines.append(f"    </{tag}>")
    return lines


def _box(size) -> str:
    return f'<box size="{_vec(size)}"/>'


def _cylinder(radius: float, length: float) -> str:
    return f'<cylinder radius="{_f(radius)}" length="{_f(length)}"/>'


def _mesh(path: Path) -> str:
    return f"<mesh filename={quoteattr(str(path))}/>"


def _joint(j: m.JointSpec) -> list[str]:
    kind = "fixed" if j.fixed else "revolute"
    lines = [
        f'  <joint name="{j.name}" type="{kind}">',
        f'    <parent link="{j.parent}"/>',
        f'    <child link="{j.child}"/>',
        f"    {_origin(j.xyz, j.rpy)}",
    ]
    if not j.fixed:
        lines += [
            f'    <axis xyz="{_vec(j.axis)}"/>',
            f'    <limit lower="{_f(j.lower)}" upper="{_f(j.upper)}" '
            f'effort="{_f(j.effort)}" velocity="{_f(j.velocity)}"/>',
        ]
    lines.append("  </joint>")
    return lines


def hand_link_shapes(h: m.HandGeometry = m.HAND) -> dict[str, list[tuple[str, tuple, tuple]]]:
    """Primitive collision (and visual) shapes of the hand links, in link frames.

    Returns:
        link name -> list of ``(kind, dims, xyz)``: ``("box", (sx, sy, sz), centre)`` or
        ``("cylinder", (radius, length), centre)`` (cylinders along the link's z).
    """
    px, py, pz = h.palm_size
    t, w = h.finger_thickness, h.finger_width
    shapes: dict[str, list[tuple[str, tuple, tuple]]] = {
        m.HAND_BASE_LINK: [("box", (px, py, pz), (0.0, 0.0, pz / 2))],
        m.PALM_LINK: [],
    }
    for i in (1, 2):
        shapes[f"reflex_swivel_link_{i}"] = [
            ("cylinder", (h.swivel_radius, h.flex_height * 0.8), (0.0, 0.0, h.flex_height * 0.4))
        ]
    for i in (1, 2, 3):
        shapes[f"reflex_proximal_link_{i}"] = [
            ("box", (t, w, h.proximal_length), (0.0, 0.0, h.proximal_length / 2))
        ]
        shapes[f"reflex_distal_link_{i}"] = [
            ("box", (t, w, h.distal_length), (0.0, 0.0, h.distal_length / 2))
        ]
    return shapes


def _hand_inertial(name: str, h: m.HandGeometry) -> list[str]:
    if name == m.HAND_BASE_LINK:
        return _inertial(
            h.palm_mass, (0.0, 0.0, h.palm_size[2] / 2), _box_inertia(h.palm_mass, h.palm_size)
        )
    if name == m.PALM_LINK:  # a massless tool frame is not allowed by PhysX: a token mass
        return _inertial(1e-3, (0.0, 0.0, 0.0), (1e-7, 1e-7, 1e-7))
    if name.startswith("reflex_swivel"):
        r = h.swivel_radius
        return _inertial(h.swivel_mass, (0.0, 0.0, 0.004), _box_inertia(h.swivel_mass, (r, r, r)))
    length = h.proximal_length if "proximal" in name else h.distal_length
    mass = h.proximal_mass if "proximal" in name else h.distal_mass
    size = (h.finger_thickness, h.finger_width, length)
    return _inertial(mass, (0.0, 0.0, length / 2), _box_inertia(mass, size))


def urdf_text(*, visuals: bool = True, hand: bool = True) -> str:
    """The URDF XML of a variant (absolute mesh paths into pybullet_data)."""
    meshes = mesh_dir()
    name = "iiwa14_reflex" if hand else "iiwa14"
    lines = [
        '<?xml version="1.0"?>',
        "<!-- Generated by app/robot/urdf.py from app/robot/model.py: do not edit. -->",
        f'<robot name="{name}">',
    ]
    if visuals and hand:
        lines += [
            '  <material name="reflex_dark"><color rgba="0.15 0.15 0.15 1"/></material>',
            '  <material name="reflex_finger"><color rgba="0.3 0.3 0.35 1"/></material>',
        ]
    for link in m.ARM_LINK_NAMES:
        i = link.rsplit("_", 1)[1]
        mass, com, diag = m.ARM_LINK_INERTIALS[link]
        lines.append(f'  <link name="{link}">')
        lines += _inertial(mass, com, diag)
        if visuals:
            lines += _geometry_element("visual", _mesh(meshes / f"link_{i}.obj"))
        lines += _geometry_element("collision", _mesh(meshes / f"link_{i}.stl"))
        lines.append("  </link>")
    for j in m.ARM_JOINTS:
        lines += _joint(j)
    if hand:
        lines += hand_urdf_lines(visuals=visuals)
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


def hand_urdf_lines(
    *,
    visuals: bool = False,
    mount_parent: str = m.FLANGE_LINK,
    mount_xyz: tuple[float, float, float] | None = None,
    hand: m.HandGeometry = m.HAND,
) -> list[str]:
    """The Reflex's links and joints as URDF lines (no ``<robot>`` element): every hand link with
    its inertial and primitive shapes, every hand joint with its axis and limits, and the fixed
    ``reflex_mount`` joint from ``mount_parent`` (default: the iiwa's ``lbr_iiwa_link_7``, at
    the flange) to ``reflex_base``. The robot's URDF and the grasp trials' floating hand
    (:mod:`app.sim.grasp_hand`) are both made of these lines: one hand.

    Args:
        visuals: add ``<visual>`` elements (materials ``reflex_dark`` / ``reflex_finger``,
            declared by the caller).
        mount_parent: the link the hand is bolted to.
        mount_xyz: ``reflex_base``'s origin in ``mount_parent`` (default: the flange's).
        hand: the hand's dimensions and limits (default: the robot's, :data:`app.robot.model.HAND`;
            another is for comparing a variant of the hand in the grasp trials).
    """
    h = hand
    lines: list[str] = []
    for link, shapes in hand_link_shapes(h).items():
        lines.append(f'  <link name="{link}">')
        lines += _hand_inertial(link, h)
        for kind, dims, xyz in shapes:
            geom = _box(dims) if kind == "box" else _cylinder(*dims)
            if visuals:
                mat = "reflex_dark" if link == m.HAND_BASE_LINK else "reflex_finger"
                lines += _geometry_element("visual", geom, xyz, mat)
            lines += _geometry_element("collision", geom, xyz)
        lines.append("  </link>")
    for j in m.hand_joints(h):
        if j.name == "reflex_mount":
            j = replace(j, parent=mount_parent, xyz=j.xyz if mount_xyz is None else mount_xyz)
        lines += _joint(j)
    return lines


def _write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_urdf(out_dir: Path, *, visuals: bool = True, hand: bool = True) -> Path:
    """Write a URDF variant into ``out_dir`` (created if needed) and return its path.

    ``visuals=False`` leaves out every ``<visual>`` (SAPIEN's loader needs that without a
    renderer); ``hand=False`` writes the arm alone (ending at ``lbr_iiwa_link_7``).
    """
    path = Path(out_dir) / urdf_filename(visuals=visuals, hand=hand)
    _write_atomic(path, urdf_text(visuals=visuals, hand=hand))
    return path


def cache_dir() -> Path:
    """``$PNP_CACHE_DIR/robot`` if set, else ``<repo>/.cache/robot``."""
    env = os.environ.get("PNP_CACHE_DIR")
    if env:
        return Path(env).expanduser() / "robot"
    return Path(__file__).resolve().parents[2] / ".cache" / "robot"


def default_urdf_path(visuals: bool = True, hand: bool = True) -> Path:
    """The cached URDF of a variant, (re)written only when missing or different from what the
    current model generates (compared by content hash)."""
    text = urdf_text(visuals=visuals, hand=hand)
    path = cache_dir() / urdf_filename(visuals=visuals, hand=hand)
    want = hashlib.sha256(text.encode()).hexdigest()
    if path.is_file() and hashlib.sha256(path.read_bytes()).hexdigest() == want:
        return path
    _write_atomic(path, text)
    return path


def joint_limits_from_urdf(text: str) -> dict[str, tuple[float, float]]:
    """``{joint name: (lower, upper)}`` of every revolute joint in URDF text (for checks)."""
    import xml.etree.ElementTree as ET

    root = ET.fromstring(text)
    out = {}
    for j in root.iter("joint"):
        if j.get("type") in ("revolute", "prismatic"):
            lim = j.find("limit")
            out[j.get("name")] = (float(lim.get("lower")), float(lim.get("upper")))
    return out
