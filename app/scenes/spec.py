"""Scene files (``scenes/*.yaml``): the typed :class:`SceneSpec`, loading and validation.

The contract (DESIGN.md, docs/ARCHITECTURE.md)::

    name: clutter-5-a
    table: {center: [0.60, 0.0], size: [0.80, 1.10], height: 0.0}
    objects:
      - {id: can1, shape: cylinder, radius: 0.033, height: 0.101, pose: [0.55, 0.25, 0.0]}
      - {id: box1, preset: cracker_box, pose: [0.65, 0.30, 0.6]}
    pick: can1
    place_region: {min: [0.45, 0.05], max: [0.80, 0.45]}
    target: [0.62, 0.20, 0.0]
    camera: {model: d455, position: [1.3, 0.0, 0.75], look_at: [0.6, 0.1, 0.0]}

An object's ``pose`` ``[x, y, yaw]`` puts its bottom-face centre at ``(x, y, table.height)``.
An optional top-level ``description`` (a string) is kept as metadata. Every problem raises
:class:`app.errors.InputError` whose ``field`` is the dotted path of the offending value
(``objects[2].radius``, ``place_region.min``, ``camera.model``).

Footprint checks (object on the table, objects not overlapping) use the convex hull of the
object's library mesh projected on the table (handles included); a ``mesh`` object's file is
resolved relative to the scene file's folder.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from numbers import Real
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from scipy.spatial import ConvexHull

from app.errors import InputError
from app.objects.library import ObjectModel, build_object
from app.objects.spec import ObjectSpec, spec_from_dict
from app.types import SE2, PickSelector, PlaceRegion, SceneTask

__all__ = [
    "CAMERA_MODELS",
    "CameraSpec",
    "SceneObject",
    "SceneSpec",
    "TableSpec",
    "footprint_xy",
    "load_scene",
    "nominal_height",
    "scene_from_dict",
]

CAMERA_MODELS: tuple[str, ...] = ("d455",)

_TOP_REQUIRED = ("name", "table", "objects", "pick", "place_region", "target", "camera")
_TOP_OPTIONAL = ("description",)
_TABLE_KEYS = ("center", "size", "height")
_REGION_KEYS = ("min", "max")
_CAMERA_REQUIRED = ("model", "position", "look_at")
_CAMERA_OPTIONAL = ("width", "height")

#: Slack (m) allowed when checking that an object's footprint lies on the table.
_TABLE_SLACK = 1e-6


# --------------------------------------------------------------------------------------------
# Types
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TableSpec:
    """The table: an axis-aligned box whose top face is at ``height``.

    ``center`` and ``size`` are the top face's centre and extent in world x/y (m).
    """

    center: tuple[float, float]
    size: tuple[float, float]
    height: float = 0.0

    @property
    def min(self) -> tuple[float, float]:
        return (self.center[0] - self.size[0] / 2, self.center[1] - self.size[1] / 2)

    @property
    def max(self) -> tuple[float, float]:
        return (self.center[0] + self.size[0] / 2, self.center[1] + self.size[1] / 2)

    def contains(self, xy: np.ndarray, slack: float = _TABLE_SLACK) -> bool:
        """Whether every point of ``xy`` ``(N, 2)`` lies on the table top."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        lo, hi = np.asarray(self.min) - slack, np.asarray(self.max) + slack
        return bool(np.all((xy >= lo) & (xy <= hi)))


@dataclass(frozen=True)
class SceneObject:
    """One object of a scene: its ``id``, its library spec and its pose on the table."""

    id: str
    spec: ObjectSpec
    pose: SE2


@dataclass(frozen=True)
class CameraSpec:
    """The camera: a RealSense ``model`` at ``position`` looking at ``look_at`` (world, m).

    ``width``/``height`` override the model's default image size (848x480 for the D455).
    """

    model: str
    position: tuple[float, float, float]
    look_at: tuple[float, float, float]
    width: int | None = None
    height: int | None = None


@dataclass(frozen=True)
class SceneSpec:
    """A validated simulated scene (see the module docstring for the file format)."""

    name: str
    table: TableSpec
    objects: tuple[SceneObject, ...]
    pick: str
    place_region: PlaceRegion
    target: SE2
    camera: CameraSpec
    description: str = ""
    source: Path | None = None

    @property
    def object_ids(self) -> tuple[str, ...]:
        return tuple(o.id for o in self.objects)

    def object(self, object_id: str) -> SceneObject:
        """The object called ``object_id``."""
        for o in self.objects:
            if o.id == object_id:
                return o
        raise InputError("pick", f"no object {object_id!r}; objects: {', '.join(self.object_ids)}")

    def task(self) -> SceneTask:
        """The operator's task: pick the object nearest the pick object's nominal centre point.

        A rendered capture carries a pixel mask instead (:func:`app.sim.render.render_scene`).
        """
        obj = self.object(self.pick)
        base_dir = None if self.source is None else self.source.parent
        z = self.table.height + 0.5 * nominal_height(obj.spec, base_dir)
        return SceneTask(
            pick=PickSelector(point=(obj.pose.x, obj.pose.y, z)),
            place_region=self.place_region,
            target=self.target,
        )

    def to_dict(self) -> dict[str, Any]:
        """The scene as a plain mapping in the file format (``scene_from_dict`` reads it back)."""
        objects = []
        for o in self.objects:
            d: dict[str, Any] = {"id": o.id, "shape": o.spec.shape}
            for key in ("size", "radius", "height", "studs", "path", "scale", "mass", "name"):
                v = getattr(o.spec, key)
                if v is not None and v != "":
                    d[key] = list(v) if isinstance(v, tuple) else v
            d["pose"] = [o.pose.x, o.pose.y, o.pose.yaw]
            objects.append(d)
        camera: dict[str, Any] = {
            "model": self.camera.model,
            "position": list(self.camera.position),
            "look_at": list(self.camera.look_at),
        }
        if self.camera.width is not None:
            camera["width"] = self.camera.width
        if self.camera.height is not None:
            camera["height"] = self.camera.height
        out: dict[str, Any] = {
            "name": self.name,
            "table": {
                "center": list(self.table.center),
                "size": list(self.table.size),
                "height": self.table.height,
            },
            "objects": objects,
            "pick": self.pick,
            "place_region": {
                "min": list(self.place_region.min),
                "max": list(self.place_region.max),
            },
            "target": [self.target.x, self.target.y, self.target.yaw],
            "camera": camera,
        }
        if self.description:
            out["description"] = self.description
        return out


# --------------------------------------------------------------------------------------------
# Footprints
# --------------------------------------------------------------------------------------------


def _model(spec: ObjectSpec, base_dir: Path | None) -> ObjectModel:
    return build_object(spec, base_dir=base_dir)


def nominal_height(spec: ObjectSpec, base_dir: Path | None = None) -> float:
    """The object's height (m) as built by the library."""
    return float(_model(spec, base_dir).extent[2])


def footprint_xy(spec: ObjectSpec, pose: SE2, base_dir: Path | None = None) -> np.ndarray:
    """``(N, 2)`` world x/y vertices (counter-clockwise) of the object's convex footprint.

    The footprint is the convex hull of the library's visual mesh projected on the table,
    handles and spouts included. ``base_dir`` resolves a relative mesh path.
    """
    xy = np.asarray(_model(spec, base_dir).visual.vertices, dtype=np.float64)[:, :2]
    local = xy[ConvexHull(xy).vertices]
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    R = np.array([[c, -s], [s, c]])
    return local @ R.T + np.array([pose.x, pose.y])


def _polygon_gap(a: np.ndarray, b: np.ndarray) -> float:
    """Separating-axis gap (m) between convex polygons ``a``, ``b`` ``(N, 2)``; <= 0 overlaps.

    Exact for overlap; for disjoint polygons a lower bound of the distance along edge normals.
    """
    best = -np.inf
    for poly in (a, b):
        if len(poly) < 2:
            continue
        edges = np.roll(poly, -1, axis=0) - poly
        normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)
        norms = np.linalg.norm(normals, axis=1)
        normals = normals[norms > 1e-12] / norms[norms > 1e-12, None]
        pa, pb = a @ normals.T, b @ normals.T
        gaps = np.maximum(pb.min(0) - pa.max(0), pa.min(0) - pb.max(0))
        best = max(best, float(gaps.max()))
    if best == -np.inf:  # two points
        return float(np.linalg.norm(a.mean(0) - b.mean(0)))
    return best


# --------------------------------------------------------------------------------------------
# Parsing helpers
# --------------------------------------------------------------------------------------------


def _mapping(field: str, v: Any) -> Mapping:
    if not isinstance(v, Mapping):
        raise InputError(field, f"must be a mapping ({{key: value, ...}}), got {_kind(v)}")
    return v


def _kind(v: Any) -> str:
    return "nothing" if v is None else type(v).__name__


def _keys(field: str, d: Mapping, required: tuple[str, ...], optional: tuple[str, ...] = ()):
    prefix = f"{field}." if field else ""
    for k in d:
        if not isinstance(k, str) or k not in required + optional:
            valid = ", ".join(required + optional)
            raise InputError(f"{prefix}{k}", f"unknown key {k!r}; valid keys: {valid}")
    for k in required:
        if k not in d:
            raise InputError(f"{prefix}{k}", "is missing")


def _number(field: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, Real) or not math.isfinite(float(v)):
        raise InputError(field, f"must be a finite number, got {v!r}")
    return float(v)


def _numbers(field: str, v: Any, n: int, what: str) -> tuple[float, ...]:
    if not isinstance(v, (list, tuple)) or len(v) != n:
        raise InputError(field, f"must be a list of {n} numbers {what}, got {v!r}")
    return tuple(_number(f"{field}[{i}]", x) for i, x in enumerate(v))


def _positive(field: str, v: Any) -> float:
    x = _number(field, v)
    if x <= 0:
        raise InputError(field, f"must be positive, got {v!r}")
    return x


def _string(field: str, v: Any) -> str:
    if not isinstance(v, str) or not v.strip():
        raise InputError(field, f"must be a non-empty string, got {v!r}")
    return v.strip()


def _se2(field: str, v: Any) -> SE2:
    x, y, yaw = _numbers(field, v, 3, "[x, y, yaw] (m, m, rad)")
    return SE2(x, y, yaw)


# --------------------------------------------------------------------------------------------
# Scene parsing
# --------------------------------------------------------------------------------------------


def _table_range(table: TableSpec) -> str:
    lo, hi = table.min, table.max
    return f"x {lo[0]:.3f}..{hi[0]:.3f}, y {lo[1]:.3f}..{hi[1]:.3f}"


def _parse_table(v: Any) -> TableSpec:
    d = _mapping("table", v)
    _keys("table", d, ("center", "size"), ("height",))
    center = _numbers("table.center", d["center"], 2, "[x, y] (m)")
    size = _numbers("table.size", d["size"], 2, "[x, y] (m)")
    for i, s in enumerate(size):
        if s <= 0:
            raise InputError(f"table.size[{i}]", f"must be positive, got {s}")
    height = _number("table.height", d.get("height", 0.0))
    return TableSpec(center=center, size=size, height=height)


def _parse_objects(v: Any, table: TableSpec, base_dir: Path | None) -> tuple[SceneObject, ...]:
    if not isinstance(v, list) or not v:
        raise InputError("objects", f"must be a non-empty list of object entries, got {v!r}")
    objects: list[SceneObject] = []
    footprints: list[np.ndarray] = []
    seen: dict[str, int] = {}
    for i, entry in enumerate(v):
        field = f"objects[{i}]"
        d = _mapping(field, entry)
        for k in ("id", "pose"):
            if k not in d:
                raise InputError(f"{field}.{k}", "is missing")
        oid = _string(f"{field}.id", d["id"])
        if oid in seen:
            raise InputError(f"{field}.id", f"duplicate id {oid!r} (also objects[{seen[oid]}])")
        seen[oid] = i
        pose = _se2(f"{field}.pose", d["pose"])
        spec = spec_from_dict(dict(d), field)
        try:
            fp = footprint_xy(spec, pose, base_dir)
        except InputError as e:
            raise InputError(f"{field}.{e.field}", e.message) from None
        footprints.append(fp)
        if not table.contains(fp):
            raise InputError(
                f"{field}.pose",
                f"object {oid!r} at ({pose.x:.3f}, {pose.y:.3f}) is not fully on the table "
                f"({_table_range(table)})",
            )
        objects.append(SceneObject(id=oid, spec=spec, pose=pose))
    for j in range(len(objects)):
        for i in range(j):
            a, b = objects[i], objects[j]
            gap = _polygon_gap(footprints[i], footprints[j])
            if gap <= 0.0:
                raise InputError(
                    f"objects[{j}].pose", f"object {b.id!r} overlaps object {a.id!r} (objects[{i}])"
                )
    return tuple(objects)


def _parse_region(v: Any, table: TableSpec) -> PlaceRegion:
    d = _mapping("place_region", v)
    _keys("place_region", d, _REGION_KEYS)
    lo = _numbers("place_region.min", d["min"], 2, "[x, y] (m)")
    hi = _numbers("place_region.max", d["max"], 2, "[x, y] (m)")
    for i, axis in enumerate("xy"):
        if lo[i] >= hi[i]:
            raise InputError(
                "place_region.min", f"min {axis} ({lo[i]}) must be below max {axis} ({hi[i]})"
            )
    if not table.contains(np.array([lo, hi])):
        raise InputError(
            "place_region",
            f"must lie on the table ({_table_range(table)}), got min {list(lo)} max {list(hi)}",
        )
    return PlaceRegion(min=lo, max=hi)


def _parse_camera(v: Any) -> CameraSpec:
    d = _mapping("camera", v)
    _keys("camera", d, _CAMERA_REQUIRED, _CAMERA_OPTIONAL)
    model = d["model"]
    if not isinstance(model, str) or model.lower() not in CAMERA_MODELS:
        raise InputError(
            "camera.model", f"unknown camera model {model!r}; supported: {', '.join(CAMERA_MODELS)}"
        )
    position = _numbers("camera.position", d["position"], 3, "[x, y, z] (m)")
    look_at = _numbers("camera.look_at", d["look_at"], 3, "[x, y, z] (m)")
    if np.linalg.norm(np.subtract(position, look_at)) < 0.05:
        raise InputError("camera.look_at", "must be at least 5 cm away from camera.position")
    dims: dict[str, int | None] = {}
    for k in _CAMERA_OPTIONAL:
        x = d.get(k)
        if x is not None and (isinstance(x, bool) or not isinstance(x, int) or not 16 <= x <= 4096):
            raise InputError(
                f"camera.{k}", f"must be an integer number of pixels 16..4096, got {x!r}"
            )
        dims[k] = x
    return CameraSpec(
        model=model.lower(),
        position=position,
        look_at=look_at,
        width=dims["width"],
        height=dims["height"],
    )


def scene_from_dict(d: Any, source: str | Path | None = None) -> SceneSpec:
    """Validate a parsed scene file ``d`` into a :class:`SceneSpec`.

    Args:
        d: the scene file's top-level mapping.
        source: where it came from (kept in :attr:`SceneSpec.source`), or None.

    Raises:
        InputError: ``field`` names the offending value (``objects[1].pose``, ``camera.model``).
    """
    d = _mapping("scene", d)
    _keys("", d, _TOP_REQUIRED, _TOP_OPTIONAL)
    name = _string("name", d["name"])
    description = d.get("description", "")
    if not isinstance(description, str):
        raise InputError("description", f"must be a string, got {description!r}")
    table = _parse_table(d["table"])
    base_dir = None if source is None else Path(source).parent
    objects = _parse_objects(d["objects"], table, base_dir)
    ids = [o.id for o in objects]
    pick = d["pick"]
    if not isinstance(pick, str) or pick not in ids:
        raise InputError("pick", f"{pick!r} is not an object id; objects: {', '.join(ids)}")
    region = _parse_region(d["place_region"], table)
    target = _se2("target", d["target"])
    if not region.contains(target.x, target.y):
        raise InputError(
            "target",
            f"({target.x}, {target.y}) lies outside place_region "
            f"(min {list(region.min)}, max {list(region.max)})",
        )
    camera = _parse_camera(d["camera"])
    return SceneSpec(
        name=name,
        table=table,
        objects=objects,
        pick=pick,
        place_region=region,
        target=target,
        camera=camera,
        description=description,
        source=None if source is None else Path(source),
    )


class _UniqueKeyLoader(yaml.SafeLoader):
    """A safe YAML loader that refuses duplicate keys in a mapping."""


def _construct_unique_mapping(loader: yaml.SafeLoader, node: yaml.MappingNode, deep: bool = False):
    seen: set = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        try:
            dup = key in seen
        except TypeError:
            dup = False
        if dup:
            mark = key_node.start_mark
            raise yaml.constructor.ConstructorError(None, None, f"duplicate key {key!r}", mark)
        try:
            seen.add(key)
        except TypeError:
            pass
    return loader.construct_mapping(node, deep=deep)


_UniqueKeyLoader.add_constructor(
    yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_unique_mapping
)


def load_scene(path: str | Path) -> SceneSpec:
    """Read and validate a scene file.

    Raises:
        InputError: field ``scene`` when the file is missing, unreadable or not valid YAML (the
            message gives the line and column); otherwise the field of the offending value.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("scene", f"scene file {str(path)!r} does not exist")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise InputError("scene", f"cannot read scene file {str(path)!r}: {e}") from None
    try:
        data = yaml.load(text, Loader=_UniqueKeyLoader)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        problem = getattr(e, "problem", None) or str(e)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        raise InputError("scene", f"{path.name}: YAML syntax error{where}: {problem}") from None
    if data is None:
        raise InputError("scene", f"{path.name} is empty")
    return scene_from_dict(data, source=path)
