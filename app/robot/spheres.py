"""Sphere model of the arm and hand links, for fast batched collision queries.

Each link's collision geometry (pybullet's ``.stl`` mesh for an arm link; the box/cylinder
primitives of a hand link) is covered by a few spheres given in the link frame. Deterministic.

Hand links (boxes, cylinders) get an exact grid cover: each box is split into near-cubic cells of
edge <= ``palm_cell`` / ``finger_cell`` and each cell gets the sphere through its corners. Arm
links (meshes):

1. sample the mesh surface and take its vertices: the points to cover;
2. lay a grid of centres along the principal axes of those points, spacing
   ``spacing_factor * smallest extent`` (one layer along a thin axis), and pull centres that lie
   outside the hull, or too close to its faces, toward its centroid;
3. assign each point to the centre where it costs the least protrusion
   (``|p - c| - depth(c)``, depth = distance of ``c`` to the hull's faces), drop unused centres;
4. radius = distance to the farthest assigned point + ``margin``.

Every sampled point is therefore inside the union by construction. Spheres stick out of flat
faces (the caps where the arm links meet): measured protrusion beyond an arm link's convex hull
is up to 0.04-0.07 m (largest radii ~0.1 m); on the hand, up to 0.012 m (palm) and 0.008 m
(fingers). PhysX collides with the convex hull of each arm mesh, which is larger than the mesh:
a point on the hull but off the mesh may lie outside the spheres. Arm link
``lbr_iiwa_link_0`` (the base, never moving) is included: filter it out where it does not matter.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import trimesh

from app.robot import model as m
from app.robot.urdf import hand_link_shapes, mesh_dir

__all__ = ["SphereConfig", "link_collision_mesh", "link_spheres", "sphere_link_names"]


@dataclass(frozen=True)
class SphereConfig:
    """Parameters of the sphere cover.

    Attributes:
        arm_spacing: grid spacing of centres on an arm link, as a fraction of its smallest extent.
        palm_cell: largest cell edge (m) of the grid of spheres on the palm box.
        finger_cell: the same on the finger boxes.
        margin: added to every radius (m).
        n_surface: surface samples per geometry (hull and mesh each).
        seed: sampling seed.
    """

    arm_spacing: float = 0.7
    palm_cell: float = 0.03
    finger_cell: float = 0.02
    margin: float = 0.002
    n_surface: int = 3000
    seed: int = 0


def sphere_link_names(hand: bool = True) -> tuple[str, ...]:
    """Links that carry spheres, in the order of :func:`link_spheres`."""
    names = m.ARM_LINK_NAMES
    if hand:
        names = names + tuple(n for n in m.HAND_LINK_NAMES if n != m.PALM_LINK)
    return names


def link_collision_mesh(link: str) -> trimesh.Trimesh:
    """The collision geometry of a link as one mesh in its link frame (arm: pybullet's ``.stl``;
    hand: the union of its primitives as separate bodies in one mesh)."""
    if link in m.ARM_LINK_NAMES:
        i = link.rsplit("_", 1)[1]
        return trimesh.load(mesh_dir() / f"link_{i}.stl", force="mesh")
    shapes = hand_link_shapes().get(link)
    if not shapes:
        raise KeyError(f"link {link!r} has no collision geometry")
    parts = []
    for kind, dims, xyz in shapes:
        if kind == "box":
            part = trimesh.creation.box(dims)
        else:
            part = trimesh.creation.cylinder(radius=dims[0], height=dims[1], sections=32)
        part.apply_translation(xyz)
        parts.append(part)
    return trimesh.util.concatenate(parts)


def _cover(mesh: trimesh.Trimesh, spacing: float, cfg: SphereConfig, rng) -> np.ndarray:
    hull = mesh.convex_hull
    normals = hull.face_normals
    offsets = np.einsum("ij,ij->i", normals, hull.triangles[:, 0])
    pts = np.vstack(
        [
            trimesh.sample.sample_surface(mesh, cfg.n_surface, seed=rng)[0],
            mesh.vertices,
        ]
    )
    mu = pts.mean(axis=0)
    axes = np.linalg.svd(pts - mu, full_matrices=False)[2]  # (3, 3) rows: principal axes
    local = (pts - mu) @ axes.T
    lo, hi = local.min(axis=0), local.max(axis=0)
    extent = hi - lo
    step = spacing * float(extent.min())
    counts = np.maximum(1, np.round(extent / step)).astype(int)
    ticks = [lo[i] + (np.arange(counts[i]) + 0.5) * extent[i] / counts[i] for i in range(3)]
    centres = mu + np.stack(np.meshgrid(*ticks, indexing="ij"), -1).reshape(-1, 3) @ axes
    centroid = hull.centroid
    min_depth = 0.35 * float(extent.min()) / 2

    def depth(c: np.ndarray) -> np.ndarray:
        return (offsets[None] - c @ normals.T).min(axis=1)

    for _ in range(40):
        bad = depth(centres) < min_depth
        if not bad.any():
            break
        centres[bad] += 0.15 * (centroid - centres[bad])
    for _ in range(2):  # assign, drop unused centres, assign again
        dist = np.linalg.norm(pts[:, None] - centres[None], axis=2)
        owner = np.argmin(dist - depth(centres)[None], axis=1)
        centres = centres[np.unique(owner)]
    dist = np.linalg.norm(pts[:, None] - centres[None], axis=2)
    owner = np.argmin(dist - depth(centres)[None], axis=1)
    radii = np.array([dist[owner == k, k].max() for k in range(len(centres))]) + cfg.margin
    return np.hstack([centres, radii[:, None]])


def _cover_primitive(kind: str, dims: tuple, xyz: tuple, cell: float, margin: float) -> np.ndarray:
    """Exact cover of a box (grid of near-cubic cells, one sphere through each cell's corners)
    or of a short cylinder along z (one sphere through its rims)."""
    centre = np.asarray(xyz, dtype=np.float64)
    if kind == "cylinder":
        radius, length = dims
        return np.array([[*centre, np.hypot(radius, length / 2) + margin]])
    size = np.asarray(dims, dtype=np.float64)
    counts = np.maximum(1, np.ceil(size / cell - 1e-9)).astype(int)
    step = size / counts
    ticks = [-size[i] / 2 + (np.arange(counts[i]) + 0.5) * step[i] for i in range(3)]
    grid = np.stack(np.meshgrid(*ticks, indexing="ij"), -1).reshape(-1, 3) + centre
    r = float(np.linalg.norm(step / 2)) + margin
    return np.hstack([grid, np.full((len(grid), 1), r)])


@functools.lru_cache(maxsize=4)
def _link_spheres_cached(cfg: SphereConfig, hand: bool) -> dict[str, np.ndarray]:
    out = {}
    shapes = hand_link_shapes()
    for i, link in enumerate(sphere_link_names(hand)):
        if link in m.ARM_LINK_NAMES:
            rng = np.random.default_rng([cfg.seed, i])
            spheres = _cover(link_collision_mesh(link), cfg.arm_spacing, cfg, rng)
        else:
            cell = cfg.finger_cell if ("proximal" in link or "distal" in link) else cfg.palm_cell
            spheres = np.vstack(
                [_cover_primitive(k, d, x, cell, cfg.margin) for k, d, x in shapes[link]]
            )
        spheres.setflags(write=False)
        out[link] = spheres
    return out


def link_spheres(config: SphereConfig | None = None, hand: bool = True) -> dict[str, np.ndarray]:
    """Spheres per link: ``{link name: (K, 4) [x, y, z, radius]}`` in the link frame.

    Computed on first use (about 0.3 s) and cached in memory; the arrays are read-only.
    """
    return dict(_link_spheres_cached(config or SphereConfig(), bool(hand)))
