"""Procedural geometry of the library shapes (pure trimesh/numpy).

Every builder returns ``(parts, collision)`` in the object frame (origin at the centre of the
bottom face, z up, the object resting on z = 0): ``parts`` are watertight meshes whose union is the
visual mesh, ``collision`` are convex meshes whose union covers it. Revolved bodies are made with
:func:`trimesh.creation.revolve`; their collision pieces are convex hulls of the visual's own
vertices within z slabs over which the profile is concave (so each hull equals that slab).
Handles are swept tubes built directly from convex segments (hulls of consecutive rings), so the
visual handle and its collision pieces coincide.

Modelling choices: mugs and pitchers are *solid* bodies with a handle (no cavity); duplo bricks
are solid (no hollow underside); bottles have an elliptical footprint when given ``size``.
"""

from __future__ import annotations

import itertools

import numpy as np
import trimesh

__all__ = [
    "DUPLO_HEIGHT",
    "DUPLO_PITCH",
    "DUPLO_STUD_HEIGHT",
    "DUPLO_STUD_RADIUS",
    "bottle_parts",
    "box_parts",
    "brick_parts",
    "cylinder_parts",
    "mug_parts",
    "pitcher_parts",
]

DUPLO_PITCH = 0.016
DUPLO_HEIGHT = 0.0192
DUPLO_STUD_RADIUS = 0.0048
DUPLO_STUD_HEIGHT = 0.0045

Parts = tuple[list[trimesh.Trimesh], list[trimesh.Trimesh]]


# --------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------


def _hull(points: np.ndarray) -> trimesh.Trimesh:
    """Convex hull ``Trimesh`` of ``(N, 3)`` points."""
    return trimesh.convex.convex_hull(np.asarray(points, dtype=np.float64))


def _revolve(profile: np.ndarray, sections: int, sx: float = 1.0, sy: float = 1.0):
    """Revolve a closed ``(N, 2)`` ``(r, z)`` profile (from and back to the axis) about z.

    The result is scaled by ``sx``, ``sy`` in x and y (an elliptical section when they differ).
    """
    mesh = trimesh.creation.revolve(np.asarray(profile, dtype=np.float64), sections=sections)
    if mesh.volume < 0:
        mesh.invert()
    if sx != 1.0 or sy != 1.0:
        mesh.apply_scale([sx, sy, 1.0])
    return mesh


def _slab_hulls(mesh: trimesh.Trimesh, z_breaks: list[float]) -> list[trimesh.Trimesh]:
    """Convex hulls of ``mesh``'s vertices in the z slabs between consecutive ``z_breaks``."""
    v = mesh.vertices
    eps = 1e-9
    out = []
    for z0, z1 in itertools.pairwise(z_breaks):
        sel = v[(v[:, 2] >= z0 - eps) & (v[:, 2] <= z1 + eps)]
        out.append(_hull(sel))
    return out


def _quarter_arc(
    r0: float, z0: float, r1: float, z1: float, n: int, bulge_r: bool
) -> list[tuple[float, float]]:
    """Points of a quarter ellipse from ``(r0, z0)`` to ``(r1, z1)`` (both ends excluded).

    ``bulge_r``: the arc bulges outward in r (a shoulder); otherwise downward in z (a bottom
    rounding), so the profile stays concave either way.
    """
    t = np.linspace(0.0, np.pi / 2, n + 2)[1:-1]
    if bulge_r:  # r falls slowly first: centre (r1, z0)
        r = r1 + (r0 - r1) * np.cos(t)
        z = z0 + (z1 - z0) * np.sin(t)
    else:  # z rises slowly first: centre (r0, z1)
        r = r0 + (r1 - r0) * np.sin(t)
        z = z1 - (z1 - z0) * np.cos(t)
    return list(zip(r.tolist(), z.tolist(), strict=True))


def _tube(centres: np.ndarray, radius: float, ring: int = 12) -> list[trimesh.Trimesh]:
    """Convex segments of a tube of ``radius`` along a polyline ``(K+1, 3)`` in the xz plane.

    Segment k is the hull of the rings at centres k and k+1 (rings perpendicular to the local
    tangent), each pushed a quarter radius outward along the tangent, so consecutive segments
    overlap and their union is one closed tube.
    """
    centres = np.asarray(centres, dtype=np.float64)
    tang = np.gradient(centres, axis=0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    y = np.array([0.0, 1.0, 0.0])
    normal = np.cross(tang, y)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    a = np.linspace(0.0, 2 * np.pi, ring, endpoint=False)
    rings = (
        centres[:, None, :]
        + radius * np.cos(a)[None, :, None] * normal[:, None, :]
        + radius * np.sin(a)[None, :, None] * y[None, None, :]
    )
    # Each segment reaches a little past its end rings so neighbours overlap (an exactly shared
    # face would leave the boolean union with separate touching bodies).
    ext = 0.25 * radius
    return [
        _hull(np.vstack([rings[k] - ext * tang[k], rings[k + 1] + ext * tang[k + 1]]))
        for k in range(len(centres) - 1)
    ]


def _handle(
    x_low: float,
    x_high: float,
    z_low: float,
    z_high: float,
    reach: float,
    tube_radius: float,
    segments: int,
) -> list[trimesh.Trimesh]:
    """A C-shaped handle on the +x side: a half ellipse from ``(x_low, z_low)`` to
    ``(x_high, z_high)`` reaching ``reach`` further out in x, as ``segments`` convex pieces.
    The end points should lie inside the body so the handle fuses with it."""
    t = np.linspace(-np.pi / 2, np.pi / 2, segments + 1)
    s = (t + np.pi / 2) / np.pi  # 0 at the bottom end, 1 at the top end
    base_x = x_low + (x_high - x_low) * s
    zc, az = 0.5 * (z_low + z_high), 0.5 * (z_high - z_low)
    centres = np.stack([base_x + reach * np.cos(t), np.zeros_like(t), zc + az * np.sin(t)], axis=1)
    return _tube(centres, tube_radius)


def _profile_radius(profile: np.ndarray, z: float) -> float:
    """Outer radius of a revolve profile ``(N, 2)`` at height ``z`` (the largest crossing)."""
    r_best = 0.0
    for (r0, z0), (r1, z1) in itertools.pairwise(profile):
        lo, hi = min(z0, z1), max(z0, z1)
        if lo <= z <= hi and hi > lo:
            r_best = max(r_best, r0 + (r1 - r0) * (z - z0) / (z1 - z0))
    return r_best


# --------------------------------------------------------------------------------------------
# Shapes
# --------------------------------------------------------------------------------------------


def box_parts(size: tuple[float, float, float]) -> Parts:
    """Box ``size`` (x, y, z)."""
    box = trimesh.creation.box(extents=size)
    box.apply_translation([0.0, 0.0, size[2] / 2])
    return [box], [box.copy()]


def cylinder_parts(radius: float, height: float, sections: int) -> Parts:
    """Upright cylinder (a regular ``sections``-gon prism, vertices on the radius)."""
    cyl = trimesh.creation.cylinder(radius=radius, height=height, sections=sections)
    cyl.apply_translation([0.0, 0.0, height / 2])
    return [cyl], [cyl.copy()]


def bottle_parts(rx: float, ry: float, height: float, sections: int) -> Parts:
    """A bottle with semi-axes ``rx``, ``ry``: rounded body, shoulder, neck and a cap.

    Body to 80% of the height (rounded bottom edge, straight wall to 62%, a quarter-ellipse
    shoulder); a round neck of 0.42 x the smaller semi-axis to 88%; a cap 15% wider on top.
    Collision: body (convex), neck cylinder, cap.
    """
    h = height
    z_sh0, z_sh1, z_cap = 0.62 * h, 0.80 * h, 0.88 * h
    r_neck = 0.42 * min(rx, ry)
    r_cap = 1.15 * r_neck
    top = 1.1 * r_neck / min(rx, ry)  # normalised radius of the shoulder's top ring
    fz, k = min(0.012, 0.08 * h), 0.12  # bottom rounding: height, normalised inset
    prof = [(0.0, 0.0), (1.0 - k, 0.0)]
    prof += _quarter_arc(1.0 - k, 0.0, 1.0, fz, 3, bulge_r=False)
    prof += [(1.0, fz), (1.0, z_sh0)]
    prof += _quarter_arc(1.0, z_sh0, top, z_sh1, 5, bulge_r=True)
    prof += [(top, z_sh1), (0.0, z_sh1)]
    body = _revolve(np.array(prof), sections, rx, ry)

    overlap = 0.002
    neck = trimesh.creation.cylinder(
        radius=r_neck, height=z_cap - z_sh1 + 2 * overlap, sections=sections
    )
    neck.apply_translation([0.0, 0.0, 0.5 * (z_sh1 + z_cap)])
    ch = 0.25 * (h - z_cap)
    cap_prof = [(0.0, z_cap), (r_cap, z_cap), (r_cap, h - ch), (r_cap - ch, h), (0.0, h)]
    cap = _revolve(np.array(cap_prof), sections)
    parts = [body, neck, cap]
    return parts, [m.copy() for m in parts]


def mug_parts(radius: float, height: float, sections: int, handle_segments: int) -> Parts:
    """A solid mug body (chamfered bottom edge) with a C handle on +x.

    Handle: tube radius 0.12 r, from 18% to 82% of the height, reaching 0.7 r out from its
    roots, which sit 1.5 tube radii inside the wall (clear opening about 0.4 r).
    """
    r, h = radius, height
    c = 0.08 * r
    prof = np.array([(0.0, 0.0), (r - c, 0.0), (r, c), (r, h), (0.0, h)])
    body = _revolve(prof, sections)
    rho = 0.12 * r
    x0 = r - 1.5 * rho
    handle = _handle(x0, x0, 0.18 * h, 0.82 * h, 0.7 * r, rho, handle_segments)
    return [body, *handle], [body.copy(), *(m.copy() for m in handle)]


def pitcher_parts(radius: float, height: float, sections: int, handle_segments: int) -> Parts:
    """A solid pitcher: bulged body tapering to a waist at 86% of the height, flaring to a lip,
    a spout-ish wedge on -x at the lip and a tall C handle on +x.

    Collision: lower body (convex), upper flare (convex frustum), spout, handle segments.
    """
    r, h = radius, height
    c = 0.08 * r
    z_waist = 0.86 * h
    prof = np.array(
        [
            (0.0, 0.0),
            (r - c, 0.0),
            (r, c),
            (r, 0.5 * h),
            (0.82 * r, z_waist),
            (0.88 * r, h),
            (0.0, h),
        ]
    )
    body = _revolve(prof, sections)
    lower, upper = _slab_hulls(body, [0.0, z_waist, h])
    r_lip = 0.88 * r
    spout = _hull(
        [
            (-0.5 * r, 0.3 * r, 0.78 * h),
            (-0.5 * r, -0.3 * r, 0.78 * h),
            (-0.5 * r, 0.3 * r, h),
            (-0.5 * r, -0.3 * r, h),
            (-0.8 * r, 0.0, 0.78 * h),
            (-(r_lip + 0.28 * r), 0.0, h),
        ]
    )
    rho = 0.1 * r
    z_low, z_high = 0.25 * h, 0.8 * h
    x_low = _profile_radius(prof, z_low) - 1.5 * rho
    x_high = _profile_radius(prof, z_high) - 1.5 * rho
    handle = _handle(x_low, x_high, z_low, z_high, 0.7 * r, rho, handle_segments)
    return [body, spout, *handle], [lower, upper, spout.copy(), *(m.copy() for m in handle)]


def brick_parts(body: tuple[float, float, float], studs: tuple[int, int], sections: int) -> Parts:
    """A duplo-like brick: solid body ``body`` (x, y, z) with ``studs`` (nx, ny) on top.

    Studs sit on a regular grid of pitch body / studs; radius and height are duplo's (4.8 mm,
    4.5 mm), the radius shrunk to 0.3 x the pitch when the pitch is small.
    """
    bx, by, bz = body
    nx, ny = studs
    px, py = bx / nx, by / ny
    r_stud = min(DUPLO_STUD_RADIUS, 0.3 * min(px, py))
    h_stud = DUPLO_STUD_HEIGHT
    sink = 0.001  # studs reach into the body so the union is robust
    box = trimesh.creation.box(extents=body)
    box.apply_translation([0.0, 0.0, bz / 2])
    parts = [box]
    for i in range(nx):
        for j in range(ny):
            s = trimesh.creation.cylinder(
                radius=r_stud, height=h_stud + sink, sections=max(12, sections // 2)
            )
            s.apply_translation(
                [(i + 0.5) * px - bx / 2, (j + 0.5) * py - by / 2, bz + (h_stud - sink) / 2]
            )
            parts.append(s)
    return parts, [m.copy() for m in parts]
