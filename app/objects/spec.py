"""Object specs of the procedural library: :class:`ObjectSpec`, presets, scene-file parsing.

An :class:`ObjectSpec` is a small, hashable, validated description of one object: its ``shape``
and the dimensions that shape needs (metres). Validation happens on construction and raises
:class:`app.errors.InputError` naming the offending field (``radius``, ``size``, ...);
:func:`spec_from_dict` parses a scene-file object entry and prefixes those field names
(``objects[2].radius``).

Dimensions per shape (everything else must be left unset):

* ``box``: ``size`` (x, y, z).
* ``cylinder``: ``radius``, ``height``.
* ``bottle``: ``height`` and either ``radius`` (round) or ``size`` (x, y) (elliptical footprint);
  ``size`` (x, y, z) gives the height too.
* ``mug``, ``pitcher``: ``radius`` (of the body, the handle is extra), ``height``.
* ``brick``: duplo-like; ``studs`` (nx, ny) and/or ``size`` (x, y, z of the body, without studs).
* ``mesh``: ``path`` (OBJ/STL/PLY, relative to the base dir given at build time), optional
  ``scale`` (a factor or three per-axis factors).

Every shape takes an optional ``mass`` (kg); without it the mass comes from a default density.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from numbers import Integral, Real
from typing import Any

from app.errors import InputError

__all__ = [
    "MAX_DIMENSION",
    "PRESETS",
    "SHAPES",
    "ObjectSpec",
    "preset",
    "spec_from_dict",
]

SHAPES: tuple[str, ...] = ("box", "cylinder", "bottle", "mug", "pitcher", "brick", "mesh")

#: Largest dimension (m) accepted for a primitive: a bigger one is almost surely millimetres.
MAX_DIMENSION = 2.0

# Which of the optional dimension fields each shape may use.
_ALLOWED: dict[str, frozenset[str]] = {
    "box": frozenset({"size"}),
    "cylinder": frozenset({"radius", "height"}),
    "bottle": frozenset({"radius", "height", "size"}),
    "mug": frozenset({"radius", "height"}),
    "pitcher": frozenset({"radius", "height"}),
    "brick": frozenset({"studs", "size"}),
    "mesh": frozenset({"path", "scale"}),
}
_DIM_FIELDS = ("size", "radius", "height", "studs", "path", "scale")


def _positive(
    field: str, value: Any, upper: float | None = MAX_DIMENSION, unit: str = "metres"
) -> float:
    if isinstance(value, bool) or not isinstance(value, Real):
        raise InputError(field, f"must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or v <= 0.0:
        raise InputError(field, f"must be a positive number ({unit}), got {value!r}")
    if upper is not None and v > upper:
        raise InputError(
            field, f"{v} m is larger than {upper} m; dimensions are metres (not millimetres)"
        )
    return v


def _vector(
    field: str, value: Any, lengths: tuple[int, ...], upper: float | None, unit: str = "metres"
) -> tuple:
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
        raise InputError(field, f"must be a list of {' or '.join(map(str, lengths))} numbers")
    if len(value) not in lengths:
        raise InputError(
            field,
            f"must have {' or '.join(map(str, lengths))} entries, got {len(value)}",
        )
    return tuple(_positive(field, v, upper, unit) for v in value)


@dataclass(frozen=True)
class ObjectSpec:
    """A validated, hashable object description (see the module docstring for the shapes).

    Attributes:
        shape: one of :data:`SHAPES`.
        size: box / brick ``(x, y, z)``, bottle ``(x, y)`` footprint, metres.
        radius: cylinder / round bottle / mug / pitcher body radius, metres.
        height: cylinder / bottle / mug / pitcher height, metres.
        studs: brick ``(nx, ny)`` stud counts.
        path: mesh file (OBJ/STL/PLY), relative to the build's base dir unless absolute.
        scale: mesh scale ``(sx, sy, sz)`` (a single number is accepted and broadcast).
        mass: kg, or None for the library's default density times the volume.
        name: preset name or a free label ("" = use the shape).
    """

    shape: str
    size: tuple[float, ...] | None = None
    radius: float | None = None
    height: float | None = None
    studs: tuple[int, int] | None = None
    path: str | None = None
    scale: tuple[float, float, float] | None = None
    mass: float | None = None
    name: str = ""

    def __post_init__(self) -> None:
        if self.shape not in SHAPES:
            raise InputError("shape", f"unknown shape {self.shape!r}; valid: {', '.join(SHAPES)}")
        allowed = _ALLOWED[self.shape]
        for f in _DIM_FIELDS:
            if getattr(self, f) is not None and f not in allowed:
                raise InputError(
                    f,
                    f"is not used by shape {self.shape!r} (it takes: {', '.join(sorted(allowed))})",
                )
        set_ = object.__setattr__
        if self.radius is not None:
            set_(self, "radius", _positive("radius", self.radius))
        if self.height is not None:
            set_(self, "height", _positive("height", self.height))
        if self.mass is not None:
            set_(self, "mass", _positive("mass", self.mass, upper=None, unit="kg"))
        if not isinstance(self.name, str):
            raise InputError("name", f"must be a string, got {self.name!r}")
        getattr(self, f"_check_{self.shape}")()

    # -- per-shape checks (normalise in place; frozen, hence object.__setattr__) -------------

    def _require(self, *names: str) -> None:
        for n in names:
            if getattr(self, n) is None:
                raise InputError(n, f"is required for shape {self.shape!r}")

    def _check_box(self) -> None:
        self._require("size")
        object.__setattr__(self, "size", _vector("size", self.size, (3,), MAX_DIMENSION))

    def _check_cylinder(self) -> None:
        self._require("radius", "height")

    _check_mug = _check_cylinder

    def _check_pitcher(self) -> None:
        self._require("radius", "height")
        if self.height < 1.2 * self.radius:
            raise InputError("height", "a pitcher must be taller than 1.2 x its radius")

    def _check_bottle(self) -> None:
        if self.size is not None:
            if self.radius is not None:
                raise InputError("radius", "give a bottle either radius or size, not both")
            size = _vector("size", self.size, (2, 3), MAX_DIMENSION)
            if len(size) == 3:
                if self.height is not None and not math.isclose(self.height, size[2]):
                    raise InputError("height", f"conflicts with size[2] = {size[2]}")
                object.__setattr__(self, "height", size[2])
            object.__setattr__(self, "size", size[:2])
        elif self.radius is None:
            raise InputError("radius", "a bottle needs radius or size (x, y)")
        self._require("height")
        footprint = min(self.size) if self.size is not None else 2.0 * self.radius
        if self.height < 1.2 * footprint:
            raise InputError("height", "a bottle must be taller than 1.2 x its width")

    def _check_brick(self) -> None:
        if self.studs is None and self.size is None:
            raise InputError("studs", "a brick needs studs (nx, ny) or size (x, y, z)")
        if self.studs is not None:
            s = self.studs
            if isinstance(s, (str, bytes)) or not hasattr(s, "__len__") or len(s) != 2:
                raise InputError("studs", f"must be two stud counts [nx, ny], got {s!r}")
            for v in s:
                if isinstance(v, bool) or not isinstance(v, Integral) or not 1 <= v <= 32:
                    raise InputError("studs", f"stud counts must be integers 1..32, got {s!r}")
            object.__setattr__(self, "studs", (int(s[0]), int(s[1])))
        if self.size is not None:
            object.__setattr__(self, "size", _vector("size", self.size, (3,), MAX_DIMENSION))

    def _check_mesh(self) -> None:
        self._require("path")
        if not isinstance(self.path, str) or not self.path.strip():
            raise InputError("path", f"must be a non-empty file path, got {self.path!r}")
        if self.scale is not None:
            s = self.scale
            if isinstance(s, Real) and not isinstance(s, bool):
                s = (s, s, s)
            scale = _vector("scale", s, (3,), upper=None, unit="a factor")
            object.__setattr__(self, "scale", scale)


# --------------------------------------------------------------------------------------------
# Presets (YCB-like sizes, masses from the YCB object set where known)
# --------------------------------------------------------------------------------------------


def _presets() -> dict[str, ObjectSpec]:
    specs = [
        ObjectSpec("box", size=(0.16, 0.06, 0.21), mass=0.411, name="cracker_box"),
        ObjectSpec("box", size=(0.09, 0.04, 0.175), mass=0.514, name="sugar_box"),
        ObjectSpec("bottle", size=(0.095, 0.058), height=0.19, mass=0.603, name="mustard_bottle"),
        ObjectSpec("cylinder", radius=0.033, height=0.101, mass=0.349, name="tomato_soup_can"),
        ObjectSpec("pitcher", radius=0.07, height=0.24, mass=0.178, name="pitcher"),
        ObjectSpec("box", size=(0.085, 0.073, 0.028), mass=0.097, name="gelatin_box"),
        ObjectSpec("box", size=(0.10, 0.05, 0.084), mass=0.370, name="potted_meat_can"),
        ObjectSpec("bottle", size=(0.10, 0.065), height=0.25, mass=1.131, name="bleach_bottle"),
        ObjectSpec("mug", radius=0.04, height=0.08, mass=0.118, name="mug"),
        ObjectSpec("brick", studs=(2, 2), mass=0.006, name="duplo_2x2"),
        ObjectSpec("brick", studs=(2, 4), mass=0.012, name="duplo_2x4"),
        ObjectSpec("brick", studs=(1, 2), mass=0.004, name="duplo_1x2"),
    ]
    return {s.name: s for s in specs}


#: Named presets, by name. ``ObjectSpec.name`` equals the key.
PRESETS: dict[str, ObjectSpec] = _presets()


def preset(name: str) -> ObjectSpec:
    """The preset spec called ``name``; :class:`InputError` (field ``preset``) lists valid names."""
    try:
        return PRESETS[name]
    except (KeyError, TypeError):
        raise InputError(
            "preset", f"unknown preset {name!r}; valid presets: {', '.join(sorted(PRESETS))}"
        ) from None


# --------------------------------------------------------------------------------------------
# Scene-file entries
# --------------------------------------------------------------------------------------------

_IGNORED_KEYS = frozenset({"id", "pose"})
_SPEC_KEYS = frozenset(f.name for f in fields(ObjectSpec))
_KNOWN_KEYS = _IGNORED_KEYS | _SPEC_KEYS | {"preset"}


def _join(prefix: str, field: str) -> str:
    if not prefix:
        return field
    return f"{prefix}.{field}" if field else prefix


def spec_from_dict(d: dict, field_prefix: str = "") -> ObjectSpec:
    """Parse a scene-file object entry into an :class:`ObjectSpec`.

    ``d`` is the entry's mapping: ``{id, pose, shape, radius, height, size, studs, path, scale,
    mass, name, preset}``; ``id`` and ``pose`` belong to the scene loader and are ignored here.
    With ``preset``, the preset's spec is the start and the given dimensions override it
    (``shape``, if given, must match). Unknown keys are an error.

    Raises:
        InputError: with ``field`` = ``field_prefix + "." + key`` (e.g. ``objects[2].radius``).
    """
    if not isinstance(d, dict):
        raise InputError(field_prefix, f"an object entry must be a mapping, got {type(d).__name__}")
    unknown = sorted(str(k) for k in d if k not in _KNOWN_KEYS)
    if unknown:
        raise InputError(
            _join(field_prefix, unknown[0]),
            f"unknown key {unknown[0]!r}; valid keys: {', '.join(sorted(_KNOWN_KEYS))}",
        )
    values = {k: v for k, v in d.items() if k in _SPEC_KEYS}
    if isinstance(values.get("size"), list):
        values["size"] = tuple(values["size"])
    if isinstance(values.get("studs"), list):
        values["studs"] = tuple(values["studs"])
    if isinstance(values.get("scale"), list):
        values["scale"] = tuple(values["scale"])
    try:
        if "preset" in d:
            base = preset(d["preset"])
            if "shape" in values and values["shape"] != base.shape:
                raise InputError(
                    "shape",
                    f"preset {base.name!r} is a {base.shape!r}, not {values['shape']!r}",
                )
            merged = {f.name: getattr(base, f.name) for f in fields(ObjectSpec)}
            if base.shape == "bottle" and ("radius" in values or "size" in values):
                # A bottle's footprint is radius *or* size: a new one replaces the preset's.
                merged.update(radius=None, size=None)
                size = values.get("size")
                if hasattr(size, "__len__") and len(size) == 3 and "height" not in values:
                    merged["height"] = None  # size (x, y, z) carries the height
            merged.update(values)
            return ObjectSpec(**merged)
        if "shape" not in values:
            raise InputError("shape", f"is required (one of {', '.join(SHAPES)}) or give a preset")
        if not isinstance(values["shape"], str):
            raise InputError("shape", f"must be a string, got {values['shape']!r}")
        return ObjectSpec(**values)
    except InputError as e:
        raise InputError(_join(field_prefix, e.field), e.message) from None
