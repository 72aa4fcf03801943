"""The procedural object library: YCB-like objects as a visual mesh plus convex collision pieces.

Shapes (dimensions in metres, see :mod:`app.objects.spec` for which fields each takes):

* ``box`` – a cuboid ``size`` (x, y, z).
* ``cylinder`` – an upright cylinder ``radius``, ``height`` (a 32-gon prism by default).
* ``bottle`` – a body with a rounded bottom edge and a shoulder, a neck and a cap; round
  (``radius``) or elliptical (``size`` x, y) footprint; ``height`` overall.
* ``mug`` – a solid body ``radius``, ``height`` with a C handle on +x (auto-sized; the mug is
  modelled without its cavity).
* ``pitcher`` – a solid bulged body ``radius``, ``height`` with a waist and flared lip, a spout on
  -x and a tall C handle on +x.
* ``brick`` – a duplo-like brick: ``studs`` (nx, ny) on a 16 mm pitch, body 19.2 mm tall, studs
  r 4.8 mm, h 4.5 mm; or a body ``size`` with studs on top. Solid (no hollow underside).
* ``mesh`` – an OBJ/STL/PLY file ``path`` (relative to the build's base dir), optional ``scale``.

Object frame (docs/ARCHITECTURE.md): origin at the centre of the bottom face, z up, the object
rests on z = 0. For primitives, x/y are the shape's own axes (box size x along x; handles on +x);
a mesh's bounding-box centre is moved onto the z axis and its lowest point onto z = 0.

For the grasp trials' object variety, :func:`vary_size` scales a preset's dimensions and
:func:`random_shape` draws a box or cylinder of any size in :class:`RandomShapes`' ranges (the
object types ``random_box`` and ``random_cylinder`` of the grasp data).

:func:`build_object` gives an :class:`ObjectModel`: one watertight ``visual`` mesh (the parts
united with manifold3d) and a list of convex ``collision`` pieces that cover it (boxes, prism
hulls, one hull per handle segment, ...) for SAPIEN. Built models are cached by spec; each call
returns fresh copies of the meshes.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np
import trimesh

from app.errors import InputError
from app.objects import shapes
from app.objects.spec import PRESETS, SHAPES, ObjectSpec, preset, spec_from_dict

__all__ = [
    "PRESETS",
    "RANDOM_SHAPES",
    "SHAPES",
    "LibraryConfig",
    "ObjectModel",
    "ObjectSpec",
    "RandomShapes",
    "build_object",
    "preset",
    "random_shape",
    "spec_from_dict",
    "vary_size",
    "yaw_symmetry",
]


@dataclass(frozen=True)
class LibraryConfig:
    """Tessellation and physical defaults of the library.

    Attributes:
        sections: segments around revolved shapes and cylinders.
        handle_segments: convex pieces per handle arc.
        default_density: kg/m^3 used when a spec gives no mass (a light household object).
        max_mesh_pieces: a mesh file with more connected bodies than this gets a single hull.
    """

    sections: int = 32
    handle_segments: int = 8
    default_density: float = 400.0
    max_mesh_pieces: int = 16


@dataclass(frozen=True)
class ObjectModel:
    """A built library object, everything in the object frame (bottom centre, z up).

    Attributes:
        name: the spec's name, or its shape when unnamed.
        shape: the spec's shape.
        spec: the spec it was built from.
        visual: single watertight mesh, positive volume.
        collision: convex pieces whose union covers ``visual``.
        extent: ``(3,)`` axis-aligned size of ``visual`` (x, y, z), metres.
        mass: kg (the spec's, or ``default_density`` x volume).
        density: kg/m^3, ``mass / visual.volume``.
        center_of_mass: ``(3,)`` of the solid visual at uniform density.
        inertia: ``(3, 3)`` inertia tensor about ``center_of_mass`` (object axes), kg m^2.
    """

    name: str
    shape: str
    spec: ObjectSpec
    visual: trimesh.Trimesh = field(repr=False)
    collision: list[trimesh.Trimesh] = field(repr=False)
    extent: np.ndarray
    mass: float
    density: float
    center_of_mass: np.ndarray
    inertia: np.ndarray = field(repr=False)


#: Footprint sides equal within this (m): a square box or brick, a round bottle (the spec's
#: dimensions, not the mesh's extent, which a polygon makes unequal).
_SQUARE_TOL_M = 1e-6


def yaw_symmetry(model: ObjectModel) -> int:
    """Order ``n`` of the object's rotational symmetry about its own z axis, standing upright:
    it looks the same turned by ``2 pi / n``; 0 for every turn (a cylinder, a round bottle).
    Boxes and bricks 2 (4 with a square footprint), an oval bottle 2, mugs and pitchers (the
    handle) and meshes 1."""
    spec = model.spec
    if model.shape == "cylinder":
        return 0
    if model.shape == "brick" and spec.studs is not None:
        square = spec.studs[0] == spec.studs[1]
    elif model.shape in ("box", "brick", "bottle"):
        square = abs(float(spec.size[0]) - float(spec.size[1])) <= _SQUARE_TOL_M
    if model.shape == "bottle":
        return 0 if square else 2
    if model.shape in ("box", "brick"):
        return 4 if square else 2
    return 1


#: Largest ``fraction`` of :func:`vary_size`: beyond it a preset stops being its type (a bottle
#: or a pitcher may no longer be taller than wide).
MAX_SIZE_FRACTION = 0.3


def vary_size(spec: ObjectSpec, rng: np.random.Generator, fraction: float) -> ObjectSpec:
    """A variant of ``spec`` with its dimensions scaled, for the object variety of the grasp
    trials: each dimension gets its own factor drawn uniformly from ``[1 - fraction, 1 +
    fraction]`` (a box's x, y, z; a brick's body x, y, z, its stud count kept; a cylinder's, a
    mug's or a pitcher's radius and height; a bottle's footprint and height; a mesh's scale per
    axis). A given ``mass`` is scaled with the volume (the density kept); ``name`` is kept (it
    names the object type). ``fraction`` 0 returns ``spec`` and draws nothing from ``rng``.

    Raises:
        InputError: ``fraction`` outside ``[0, MAX_SIZE_FRACTION]``.
    """
    f = float(fraction)
    if not 0.0 <= f <= MAX_SIZE_FRACTION:
        raise InputError("fraction", f"must be within [0, {MAX_SIZE_FRACTION}], got {fraction!r}")
    if f == 0.0:
        return spec

    def draw(n: int) -> np.ndarray:
        return rng.uniform(1.0 - f, 1.0 + f, n)

    changes: dict = {}
    if spec.shape in ("box", "brick"):
        k = draw(3)
        body = spec.size if spec.shape == "box" else _brick_body(spec)[0]
        changes["size"] = tuple(float(v) for v in np.asarray(body) * k)
        volume = float(np.prod(k))
    elif spec.shape == "bottle" and spec.size is not None:
        k = draw(3)
        changes["size"] = tuple(float(v) for v in np.asarray(spec.size) * k[:2])
        changes["height"] = float(spec.height * k[2])
        volume = float(np.prod(k))
    elif spec.shape in ("cylinder", "bottle", "mug", "pitcher"):
        k = draw(2)
        changes["radius"] = float(spec.radius * k[0])
        changes["height"] = float(spec.height * k[1])
        volume = float(k[0] ** 2 * k[1])
    elif spec.shape == "mesh":
        k = draw(3)
        changes["scale"] = tuple(float(v) for v in np.asarray(spec.scale or (1.0, 1.0, 1.0)) * k)
        volume = float(np.prod(k))
    else:  # pragma: no cover - every shape is handled above
        raise InputError("shape", f"unknown shape {spec.shape!r}")
    if spec.mass is not None:
        changes["mass"] = spec.mass * volume
    return replace(spec, **changes)


@dataclass(frozen=True)
class RandomShapes:
    """Ranges of the random boxes and cylinders (:func:`random_shape`), each drawn uniformly
    per object (metres, kg/m^3). They span the household objects the presets stand for and
    the sizes between and around them: footprints from narrower than a duplo brick to wider
    than the spread open hand, from flat to taller than the presets, as light as an empty
    carton or as dense as a full can.

    Attributes:
        box_side_m: each footprint side (x, y) of a box.
        box_height_m: a box's height (z).
        cylinder_radius_m, cylinder_height_m: an upright cylinder's radius and height.
        density_kg_m3: the solid's density (its mass is the density times its volume).
    """

    box_side_m: tuple[float, float] = (0.02, 0.13)
    box_height_m: tuple[float, float] = (0.02, 0.25)
    cylinder_radius_m: tuple[float, float] = (0.015, 0.065)
    cylinder_height_m: tuple[float, float] = (0.03, 0.25)
    density_kg_m3: tuple[float, float] = (150.0, 1000.0)

    def __post_init__(self) -> None:
        for f in fields(self):
            lo, hi = getattr(self, f.name)
            if not 0.0 < lo <= hi:
                raise InputError(f.name, f"need 0 < low <= high, got ({lo}, {hi})")


#: The random object types, by name (the name an object type has in the grasp data), and the
#: shape each draws.
RANDOM_SHAPES: dict[str, str] = {"random_box": "box", "random_cylinder": "cylinder"}


def random_shape(
    name: str, rng: np.random.Generator, ranges: RandomShapes | None = None
) -> ObjectSpec:
    """A box or cylinder of random size and density, named ``name`` (one of
    :data:`RANDOM_SHAPES`): object variety beyond the presets for the grasp trials (the sizes
    no preset has; a preset varied by :func:`vary_size` stays near its own).

    Raises:
        InputError: ``name`` not among :data:`RANDOM_SHAPES`.
    """
    if name not in RANDOM_SHAPES:
        raise InputError(
            "name", f"unknown random shape {name!r}; valid: {', '.join(sorted(RANDOM_SHAPES))}"
        )
    r = ranges or RandomShapes()
    density = float(rng.uniform(*r.density_kg_m3))
    if RANDOM_SHAPES[name] == "box":
        size = (
            float(rng.uniform(*r.box_side_m)),
            float(rng.uniform(*r.box_side_m)),
            float(rng.uniform(*r.box_height_m)),
        )
        return ObjectSpec("box", size=size, mass=density * float(np.prod(size)), name=name)
    radius = float(rng.uniform(*r.cylinder_radius_m))
    height = float(rng.uniform(*r.cylinder_height_m))
    mass = density * np.pi * radius * radius * height
    return ObjectSpec("cylinder", radius=radius, height=height, mass=float(mass), name=name)


def build_object(
    spec: ObjectSpec, base_dir: Path | None = None, config: LibraryConfig | None = None
) -> ObjectModel:
    """Build ``spec`` into an :class:`ObjectModel` (cached; returns fresh mesh copies).

    ``base_dir`` resolves a relative mesh ``path`` (default: the current directory).

    Raises:
        InputError: ``path`` when a mesh file is missing, unreadable, empty or not a closed
            surface; ``scale`` when the scaled mesh is degenerate.
    """
    if not isinstance(spec, ObjectSpec):
        raise InputError("spec", f"expected an ObjectSpec, got {type(spec).__name__}")
    config = config or LibraryConfig()
    key_path, mtime = None, None
    if spec.shape == "mesh":
        p = Path(spec.path).expanduser()
        if not p.is_absolute():
            p = Path(base_dir if base_dir is not None else Path.cwd()) / p
        if not p.is_file():
            raise InputError("path", f"mesh file {str(p)!r} does not exist or is not a file")
        key_path, mtime = str(p.resolve()), p.stat().st_mtime_ns
    model = _build_cached(spec, key_path, mtime, config)
    return ObjectModel(
        name=model.name,
        shape=model.shape,
        spec=model.spec,
        visual=model.visual.copy(),
        collision=[m.copy() for m in model.collision],
        extent=model.extent.copy(),
        mass=model.mass,
        density=model.density,
        center_of_mass=model.center_of_mass.copy(),
        inertia=model.inertia.copy(),
    )


@functools.lru_cache(maxsize=256)
def _build_cached(
    spec: ObjectSpec, mesh_path: str | None, mtime: int | None, config: LibraryConfig
) -> ObjectModel:
    del mtime  # part of the cache key only
    if spec.shape == "mesh":
        parts, collision = _mesh_parts(Path(mesh_path), spec.scale, config)
    else:
        parts, collision = _primitive_parts(spec, config)
    visual = _union(parts)
    if not visual.is_watertight or visual.volume <= 0:
        raise InputError("shape", f"could not build a closed surface for {spec.shape!r}")
    volume = float(visual.volume)
    mass = spec.mass if spec.mass is not None else config.default_density * volume
    solid = visual.copy()
    solid.density = mass / volume
    return ObjectModel(
        name=spec.name or spec.shape,
        shape=spec.shape,
        spec=spec,
        visual=visual,
        collision=collision,
        extent=np.asarray(visual.extents, dtype=np.float64),
        mass=float(mass),
        density=float(mass / volume),
        center_of_mass=np.asarray(solid.center_mass, dtype=np.float64),
        inertia=np.asarray(solid.moment_inertia, dtype=np.float64),
    )


def _union(parts: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    if len(parts) == 1:
        return parts[0].copy()
    return trimesh.boolean.union(parts, engine="manifold")


def _brick_body(spec: ObjectSpec) -> tuple[tuple[float, ...], tuple[int, ...]]:
    """A brick's body size ``(x, y, z)`` (without studs) and its stud counts ``(nx, ny)``: the
    given size, or the studs' pitch and the duplo height; the given studs, or those the size
    holds."""
    if spec.size is not None:
        studs = spec.studs or tuple(max(1, round(s / shapes.DUPLO_PITCH)) for s in spec.size[:2])
        return spec.size, studs
    nx, ny = spec.studs
    return (nx * shapes.DUPLO_PITCH, ny * shapes.DUPLO_PITCH, shapes.DUPLO_HEIGHT), spec.studs


def _primitive_parts(spec: ObjectSpec, config: LibraryConfig) -> shapes.Parts:
    n, k = config.sections, config.handle_segments
    if spec.shape == "box":
        return shapes.box_parts(spec.size)
    if spec.shape == "cylinder":
        return shapes.cylinder_parts(spec.radius, spec.height, n)
    if spec.shape == "bottle":
        rx, ry = (spec.radius, spec.radius) if spec.size is None else (s / 2 for s in spec.size)
        return shapes.bottle_parts(rx, ry, spec.height, n)
    if spec.shape == "mug":
        return shapes.mug_parts(spec.radius, spec.height, n, k)
    if spec.shape == "pitcher":
        return shapes.pitcher_parts(spec.radius, spec.height, n, k)
    if spec.shape == "brick":
        return shapes.brick_parts(*_brick_body(spec), n)
    raise InputError("shape", f"unknown shape {spec.shape!r}")  # pragma: no cover


def _mesh_parts(
    path: Path, scale: tuple[float, float, float] | None, config: LibraryConfig
) -> shapes.Parts:
    """Load a mesh file, scale it, put its bottom centre at the origin; hull its bodies."""
    try:
        mesh = trimesh.load(str(path), force="mesh")
    except Exception as e:  # trimesh raises many kinds on bad files
        raise InputError("path", f"cannot read mesh file {str(path)!r}: {e}") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise InputError("path", f"mesh file {str(path)!r} holds no triangles")
    mesh = trimesh.Trimesh(vertices=mesh.vertices, faces=mesh.faces, process=True)
    if scale is not None:
        mesh.apply_scale(np.asarray(scale, dtype=np.float64))
    if not mesh.is_watertight:
        mesh.fill_holes()
    if not mesh.is_watertight:
        raise InputError(
            "path", f"mesh {str(path)!r} is not a closed surface (watertight); repair it first"
        )
    if mesh.volume < 0:
        mesh.invert()
    if mesh.volume <= 1e-12 or np.min(mesh.extents) <= 1e-6:
        raise InputError("scale", f"mesh {str(path)!r} is degenerate (zero volume) at this scale")
    lo, hi = mesh.bounds
    mesh.apply_translation([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    bodies = mesh.split(only_watertight=False)
    if 1 < len(bodies) <= config.max_mesh_pieces:
        collision = [b.convex_hull for b in bodies]
    else:
        collision = [mesh.convex_hull]
    return [mesh], collision
