"""Capture folders: write and read the on-disk form of a :class:`~app.types.Capture`.

The folder format is specified in ``docs/ARCHITECTURE.md`` ("Capture folder")::

    camera.json   {"model", "width", "height", "fx", "fy", "cx", "cy", "depth_scale",
                   "T_world_camera": 4x4}
    depth.png     uint16 depth units, 0 = invalid
       or recording.db3 / recording.bag (RealSense recording, read by app.scenes.realsense)
    color.png     uint8 RGB (optional)
    scene.json    {"name", "pick": {"mask": "pick_mask.png"} | {"point": [x, y, z]}
                                    | {"region": {"min": [x, y], "max": [x, y]}},
                   "place_region": {"min": [x, y], "max": [x, y]}, "target": [x, y, yaw]}
    labels.png    uint16 per-pixel object index (optional, simulated only)
    truth.json    ground-truth metadata (optional, simulated only)

Every problem with a folder raises :class:`~app.errors.CaptureError` (unreadable or unusable
sensor data) or :class:`~app.errors.InputError` (a malformed field; ``field`` is
``"<file>.<key>"``), with a message that names the file and the field.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from app.errors import CaptureError, InputError
from app.types import (
    SE2,
    CameraIntrinsics,
    Capture,
    PickSelector,
    PlaceRegion,
    PoseCorrection,
    SceneTask,
    nearest_rotation,
    orthonormality_error,
)

__all__ = [
    "CAMERA_FILE",
    "COLOR_FILE",
    "DEPTH_FILE",
    "LABELS_FILE",
    "PICK_MASK_FILE",
    "RECORDING_FILES",
    "SCENE_FILE",
    "TRUTH_FILE",
    "CaptureIOConfig",
    "is_capture_folder",
    "read_camera_json",
    "read_capture",
    "write_capture",
]

CAMERA_FILE = "camera.json"
DEPTH_FILE = "depth.png"
COLOR_FILE = "color.png"
SCENE_FILE = "scene.json"
PICK_MASK_FILE = "pick_mask.png"
LABELS_FILE = "labels.png"
TRUTH_FILE = "truth.json"
#: The last row of T_world_camera must be [0, 0, 0, 1] within this.
_LAST_ROW_TOL = 1e-5
#: Recording file names, in the order they are looked for when there is no depth.png.
RECORDING_FILES = ("recording.db3", "recording.bag")


@dataclass(frozen=True)
class CaptureIOConfig:
    """Tolerances used when reading a capture folder.

    Attributes:
        rigid_tol: max deviation of ``R^T R`` from identity for ``T_world_camera``'s rotation
            to be used as given (and of the last row from ``[0, 0, 0, 1]``).
        reorthonormalize_tol: max deviation of ``R^T R`` from identity that is corrected: a
            rotation orthonormal within it (a calibration stored with a few significant
            digits) is replaced by the nearest rotation (SVD) and the correction is reported
            in ``Capture.pose_correction``; beyond it the pose is refused with the value.
        intrinsics_tol_px: max difference (pixels) between camera.json's fx/fy/cx/cy and those
            of a recording in the same folder (RealSense stores them as float32).
        depth_scale_rtol: max relative difference between camera.json's depth_scale and a
            recording's depth units.
    """

    rigid_tol: float = 1e-9
    reorthonormalize_tol: float = 1e-3
    intrinsics_tol_px: float = 1e-3
    depth_scale_rtol: float = 1e-5


# --------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------


def _write_json(path: Path, obj: Any) -> None:
    path.write_text(json.dumps(obj, indent=2, default=_json_default) + "\n")


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def _write_png_u16(path: Path, image: np.ndarray, what: str) -> None:
    image = np.asarray(image)
    if image.ndim != 2 or image.dtype != np.uint16:
        raise InputError(what, f"must be a (H, W) uint16 array, got {image.dtype} {image.shape}")
    Image.fromarray(np.ascontiguousarray(image)).save(path)


def _camera_dict(capture: Capture, model: str) -> dict[str, Any]:
    k = capture.intrinsics
    return {
        "model": model,
        "width": int(k.width),
        "height": int(k.height),
        "fx": float(k.fx),
        "fy": float(k.fy),
        "cx": float(k.cx),
        "cy": float(k.cy),
        "depth_scale": float(k.depth_scale),
        "T_world_camera": np.asarray(capture.T_world_camera, dtype=np.float64).tolist(),
    }


def _scene_dict(capture: Capture, out_dir: Path) -> dict[str, Any]:
    task = capture.task
    assert task is not None
    pick = task.pick
    if pick.mask is not None:
        mask = np.asarray(pick.mask, dtype=bool)
        if mask.shape != capture.depth.shape:
            raise InputError(
                "task.pick.mask",
                f"mask shape {mask.shape} does not match the depth image {capture.depth.shape}",
            )
        Image.fromarray(mask.astype(np.uint8) * 255).save(out_dir / PICK_MASK_FILE)
        pick_obj: dict[str, Any] = {"mask": PICK_MASK_FILE}
    elif pick.point is not None:
        pick_obj = {"point": [float(v) for v in pick.point]}
    elif pick.region is not None:
        (x0, y0), (x1, y1) = pick.region
        pick_obj = {"region": {"min": [float(x0), float(y0)], "max": [float(x1), float(y1)]}}
    else:
        raise InputError("task.pick", "no selector set: give a mask, a point or a region")
    return {
        "name": capture.name,
        "pick": pick_obj,
        "place_region": {
            "min": [float(v) for v in task.place_region.min],
            "max": [float(v) for v in task.place_region.max],
        },
        "target": [float(task.target.x), float(task.target.y), float(task.target.yaw)],
    }


def write_capture(capture: Capture, out_dir: Path, *, model: str = "d455") -> Path:
    """Write ``capture`` as a capture folder; returns ``out_dir``.

    Writes camera.json, depth.png (16-bit PNG, exact), color.png when ``capture.color`` is set,
    scene.json (and pick_mask.png for a mask selector) when ``capture.task`` is set, labels.png
    and truth.json when present. Existing files of the same names are overwritten.

    Args:
        capture: depth ``(H, W)`` uint16, color ``(H, W, 3)`` uint8 or None, labels ``(H, W)``
            uint16 or None.
        out_dir: the folder (created if missing).
        model: camera model name written to camera.json.
    """
    out_dir = Path(out_dir)
    depth = np.asarray(capture.depth)
    k = capture.intrinsics
    if depth.shape != (k.height, k.width):
        raise InputError(
            "capture.depth",
            f"shape {depth.shape} does not match the intrinsics' (height, width) = "
            f"({k.height}, {k.width})",
        )
    out_dir.mkdir(parents=True, exist_ok=True)
    _write_json(out_dir / CAMERA_FILE, _camera_dict(capture, model))
    _write_png_u16(out_dir / DEPTH_FILE, depth, "capture.depth")
    if capture.color is not None:
        color = np.asarray(capture.color)
        if color.shape != (*depth.shape, 3) or color.dtype != np.uint8:
            raise InputError(
                "capture.color",
                f"must be a {(*depth.shape, 3)} uint8 RGB array, got {color.dtype} {color.shape}",
            )
        Image.fromarray(np.ascontiguousarray(color)).save(out_dir / COLOR_FILE)
    if capture.task is not None:
        _write_json(out_dir / SCENE_FILE, _scene_dict(capture, out_dir))
    if capture.labels is not None:
        labels = np.asarray(capture.labels)
        if labels.shape != depth.shape:
            raise InputError(
                "capture.labels", f"shape {labels.shape} does not match the depth {depth.shape}"
            )
        _write_png_u16(out_dir / LABELS_FILE, labels, "capture.labels")
    if capture.truth is not None:
        _write_json(out_dir / TRUTH_FILE, capture.truth)
    return out_dir


# --------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------


def is_capture_folder(path: Path) -> bool:
    """True when ``path`` is a folder with camera.json and depth.png or a recording."""
    path = Path(path)
    if not (path.is_dir() and (path / CAMERA_FILE).is_file()):
        return False
    return (path / DEPTH_FILE).is_file() or any((path / f).is_file() for f in RECORDING_FILES)


def _load_json(path: Path) -> Any:
    if not path.is_file():
        raise CaptureError(f"{path}: file missing")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CaptureError(f"{path}: malformed JSON ({e})") from e


def _number(obj: dict, key: str, file: str, *, positive: bool = False) -> float:
    field = f"{file}.{key}"
    if key not in obj:
        raise InputError(field, "missing")
    v = obj[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise InputError(field, f"must be a finite number, got {v!r}")
    if positive and v <= 0:
        raise InputError(field, f"must be > 0, got {v!r}")
    return float(v)


def _integer(obj: dict, key: str, file: str) -> int:
    field = f"{file}.{key}"
    if key not in obj:
        raise InputError(field, "missing")
    v = obj[key]
    if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
        raise InputError(field, f"must be a positive integer, got {v!r}")
    return v


def _rigid_transform(
    value: Any, field: str, config: CaptureIOConfig
) -> tuple[np.ndarray, PoseCorrection | None]:
    """A camera pose from JSON: ``(T (4, 4), correction or None)``.

    A rotation orthonormal within ``config.rigid_tol`` is used as given; within
    ``config.reorthonormalize_tol`` it is replaced by the nearest rotation and the correction
    returned; beyond that, or a reflection, it is refused with the measured value.
    """
    try:
        T = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise InputError(field, f"must be a 4x4 nested list of numbers ({e})") from e
    if T.shape != (4, 4):
        raise InputError(field, f"must be a 4x4 nested list, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise InputError(field, "contains non-finite values")
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=_LAST_ROW_TOL):
        raise InputError(field, f"last row must be [0, 0, 0, 1], got {T[3].tolist()}")
    T[3] = [0.0, 0.0, 0.0, 1.0]
    R = T[:3, :3]
    ortho_err = orthonormality_error(R)
    det = float(np.linalg.det(R))
    if ortho_err > config.reorthonormalize_tol or det <= 0.0:
        what = "not a rigid transform" + (" (a reflection: det < 0)" if det <= 0.0 else "")
        raise InputError(
            field,
            f"rotation part is not a proper rotation (|R^T R - I| = {ortho_err:.3g}, "
            f"det = {det:.6g}; at most {config.reorthonormalize_tol:g} is corrected): {what}",
        )
    if ortho_err <= config.rigid_tol:
        return T, None
    R_fixed = nearest_rotation(R)
    correction = PoseCorrection(
        field=field,
        orthonormality_error=ortho_err,
        max_change=float(np.abs(R_fixed - R).max()),
        tolerance=float(config.reorthonormalize_tol),
    )
    T[:3, :3] = R_fixed
    return T, correction


def read_camera_json(
    path: Path, *, require_intrinsics: bool = True, config: CaptureIOConfig | None = None
) -> tuple[CameraIntrinsics | None, np.ndarray, PoseCorrection | None]:
    """Read a camera.json file: ``(intrinsics or None, T_world_camera (4, 4), correction)``.

    With ``require_intrinsics=False`` (a recording folder) the intrinsics fields may all be
    absent (then None is returned); when any is present, all must be valid. ``correction`` is
    set when the pose's rotation was nearly orthonormal and was replaced by the nearest
    rotation (:func:`_rigid_transform`).
    """
    config = config or CaptureIOConfig()
    path = Path(path)
    obj = _load_json(path)
    file = CAMERA_FILE
    if not isinstance(obj, dict):
        raise InputError(file, f"{path}: must be a JSON object, got {type(obj).__name__}")
    if "T_world_camera" not in obj:
        raise InputError(f"{file}.T_world_camera", f"{path}: missing")
    T, correction = _rigid_transform(obj["T_world_camera"], f"{file}.T_world_camera", config)
    if "model" in obj and not isinstance(obj["model"], str):
        raise InputError(f"{file}.model", f"must be a string, got {obj['model']!r}")
    keys = ("width", "height", "fx", "fy", "cx", "cy", "depth_scale")
    if not require_intrinsics and not any(k in obj for k in keys):
        return None, T, correction
    intr = CameraIntrinsics(
        width=_integer(obj, "width", file),
        height=_integer(obj, "height", file),
        fx=_number(obj, "fx", file, positive=True),
        fy=_number(obj, "fy", file, positive=True),
        cx=_number(obj, "cx", file),
        cy=_number(obj, "cy", file),
        depth_scale=_number(obj, "depth_scale", file, positive=True),
    )
    return intr, T, correction


def _read_png(path: Path) -> Image.Image:
    if not path.is_file():
        raise CaptureError(f"{path}: file missing")
    try:
        img = Image.open(path)
        img.load()
    except (OSError, ValueError) as e:
        raise CaptureError(f"{path}: not a readable PNG image ({e})") from e
    return img


def _read_png_u16(path: Path, what: str) -> np.ndarray:
    img = _read_png(path)
    if img.mode not in ("I;16", "I;16B", "I;16L", "I"):
        raise CaptureError(
            f"{path}: {what} must be a 16-bit single-channel PNG (uint16), got image mode "
            f"{img.mode!r}"
        )
    arr = np.array(img)
    if arr.dtype != np.uint16:
        if arr.min() < 0 or arr.max() > 65535:
            raise CaptureError(f"{path}: {what} values do not fit uint16")
        arr = arr.astype(np.uint16)
    return arr


def _check_size(arr: np.ndarray, width: int, height: int, path: Path, what: str) -> None:
    if arr.shape[:2] != (height, width):
        raise CaptureError(
            f"{path}: {what} is {arr.shape[1]}x{arr.shape[0]} but the intrinsics say "
            f"{width}x{height} (camera.json width/height)"
        )


def _read_color(path: Path, width: int, height: int) -> np.ndarray:
    img = _read_png(path)
    if img.mode not in ("RGB", "RGBA"):
        raise CaptureError(f"{path}: colour must be an RGB PNG, got image mode {img.mode!r}")
    arr = np.array(img.convert("RGB"), dtype=np.uint8)
    _check_size(arr, width, height, path, "colour image")
    return arr


def _xy(value: Any, field: str) -> tuple[float, float]:
    if (
        not isinstance(value, list)
        or len(value) != 2
        or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
        or not all(math.isfinite(v) for v in value)
    ):
        raise InputError(field, f"must be [x, y] (two finite numbers), got {value!r}")
    return float(value[0]), float(value[1])


def _region(value: Any, field: str) -> tuple[tuple[float, float], tuple[float, float]]:
    if not isinstance(value, dict) or "min" not in value or "max" not in value:
        raise InputError(field, f'must be {{"min": [x, y], "max": [x, y]}}, got {value!r}')
    lo = _xy(value["min"], f"{field}.min")
    hi = _xy(value["max"], f"{field}.max")
    if lo[0] > hi[0] or lo[1] > hi[1]:
        raise InputError(field, f"min {list(lo)} must be <= max {list(hi)} in x and y")
    return lo, hi


def _read_scene(folder: Path, depth_shape: tuple[int, int]) -> tuple[str | None, SceneTask]:
    path = folder / SCENE_FILE
    obj = _load_json(path)
    file = SCENE_FILE
    if not isinstance(obj, dict):
        raise InputError(file, f"{path}: must be a JSON object, got {type(obj).__name__}")
    name = obj.get("name")
    if name is not None and not isinstance(name, str):
        raise InputError(f"{file}.name", f"must be a string, got {name!r}")

    for key in ("pick", "place_region", "target"):
        if key not in obj:
            raise InputError(f"{file}.{key}", f"{path}: missing")
    pick_obj = obj["pick"]
    kinds = ("mask", "point", "region")
    if not isinstance(pick_obj, dict) or sum(k in pick_obj for k in kinds) != 1:
        raise InputError(
            f"{file}.pick",
            f'must be an object with exactly one of "mask", "point", "region", got {pick_obj!r}',
        )
    if "mask" in pick_obj:
        mask_name = pick_obj["mask"]
        if not isinstance(mask_name, str) or not mask_name or Path(mask_name).name != mask_name:
            raise InputError(
                f"{file}.pick.mask", f"must be a file name in the folder, got {mask_name!r}"
            )
        img = _read_png(folder / mask_name)
        mask = np.array(img.convert("L")) > 0
        if mask.shape != depth_shape:
            raise CaptureError(
                f"{folder / mask_name}: pick mask is {mask.shape[1]}x{mask.shape[0]} but the "
                f"depth image is {depth_shape[1]}x{depth_shape[0]} ({file}.pick.mask)"
            )
        if not mask.any():
            raise InputError(f"{file}.pick.mask", f"{folder / mask_name} selects no pixel")
        pick = PickSelector(mask=mask)
    elif "point" in pick_obj:
        p = pick_obj["point"]
        if (
            not isinstance(p, list)
            or len(p) != 3
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in p)
            or not all(math.isfinite(v) for v in p)
        ):
            raise InputError(f"{file}.pick.point", f"must be [x, y, z] (finite numbers), got {p!r}")
        pick = PickSelector(point=(float(p[0]), float(p[1]), float(p[2])))
    else:
        pick = PickSelector(region=_region(pick_obj["region"], f"{file}.pick.region"))

    lo, hi = _region(obj["place_region"], f"{file}.place_region")
    t = obj["target"]
    if (
        not isinstance(t, list)
        or len(t) != 3
        or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in t)
        or not all(math.isfinite(v) for v in t)
    ):
        raise InputError(f"{file}.target", f"must be [x, y, yaw] (finite numbers), got {t!r}")
    task = SceneTask(
        pick=pick,
        place_region=PlaceRegion(min=lo, max=hi),
        target=SE2(float(t[0]), float(t[1]), float(t[2])),
    )
    return name, task


def _check_recording_intrinsics(
    cam: CameraIntrinsics, rec: CameraIntrinsics, path: Path, config: CaptureIOConfig
) -> None:
    for key in ("width", "height"):
        if getattr(cam, key) != getattr(rec, key):
            raise InputError(
                f"{CAMERA_FILE}.{key}",
                f"{getattr(cam, key)} disagrees with the recording {path.name} "
                f"({getattr(rec, key)})",
            )
    for key in ("fx", "fy", "cx", "cy"):
        a, b = getattr(cam, key), getattr(rec, key)
        if abs(a - b) > config.intrinsics_tol_px:
            raise InputError(
                f"{CAMERA_FILE}.{key}",
                f"{a} disagrees with the recording {path.name} ({b})",
            )
    if abs(cam.depth_scale - rec.depth_scale) > config.depth_scale_rtol * rec.depth_scale:
        raise InputError(
            f"{CAMERA_FILE}.depth_scale",
            f"{cam.depth_scale} disagrees with the recording {path.name} ({rec.depth_scale})",
        )


def read_capture(path: Path, *, frame: int = -1, config: CaptureIOConfig | None = None) -> Capture:
    """Read a capture folder into a :class:`Capture`.

    The folder holds depth.png, or (when there is no depth.png) recording.db3 / recording.bag;
    ``frame`` selects the depth frame of a recording (Python indexing, -1 = last) and is
    ignored for depth.png. The capture's name is scene.json's "name", else the folder name.
    ``truth`` is returned as parsed JSON (lists, not arrays).

    Raises:
        CaptureError: missing folder/files, unreadable or unusable images or recordings.
        InputError: malformed fields in camera.json / scene.json (``field`` names them).
    """
    config = config or CaptureIOConfig()
    folder = Path(path)
    if not folder.is_dir():
        raise CaptureError(f"{folder}: capture folder missing (not a directory)")
    cam_path = folder / CAMERA_FILE
    if not cam_path.is_file():
        raise CaptureError(f"{cam_path}: camera.json missing from the capture folder")

    depth_path = folder / DEPTH_FILE
    recording = next((folder / f for f in RECORDING_FILES if (folder / f).is_file()), None)
    color: np.ndarray | None = None
    if depth_path.is_file() or recording is None:
        intr, T_world_camera, correction = read_camera_json(cam_path, config=config)
        assert intr is not None
        if not depth_path.is_file():
            raise CaptureError(
                f"{depth_path}: depth.png missing (and no {' / '.join(RECORDING_FILES)})"
            )
        depth = _read_png_u16(depth_path, "depth")
        _check_size(depth, intr.width, intr.height, depth_path, "depth image")
    else:
        from app.scenes.realsense import capture_from_recording

        cam_intr, T_world_camera, correction = read_camera_json(
            cam_path, require_intrinsics=False, config=config
        )
        rec = capture_from_recording(recording, T_world_camera, frame=frame, name=folder.name)
        if cam_intr is not None:
            _check_recording_intrinsics(cam_intr, rec.intrinsics, recording, config)
        intr, depth, color = rec.intrinsics, rec.depth, rec.color
    if not np.any(depth):
        raise CaptureError(f"{recording or depth_path}: depth is all zero (no valid pixel)")

    color_path = folder / COLOR_FILE
    if color_path.is_file():
        color = _read_color(color_path, intr.width, intr.height)

    name: str | None = None
    task: SceneTask | None = None
    if (folder / SCENE_FILE).is_file():
        name, task = _read_scene(folder, depth.shape)

    labels: np.ndarray | None = None
    labels_path = folder / LABELS_FILE
    if labels_path.is_file():
        labels = _read_png_u16(labels_path, "labels")
        _check_size(labels, intr.width, intr.height, labels_path, "labels image")

    truth: dict | None = None
    truth_path = folder / TRUTH_FILE
    if truth_path.is_file():
        truth = _load_json(truth_path)
        if not isinstance(truth, dict):
            raise InputError(TRUTH_FILE, f"{truth_path}: must be a JSON object")

    return Capture(
        depth=depth,
        intrinsics=intr,
        T_world_camera=T_world_camera,
        color=color,
        name=name if name is not None else folder.name,
        task=task,
        labels=labels,
        truth=truth,
        pose_correction=correction,
    )
