"""RealSense recordings (``.bag`` ROS 1, ``.db3`` ROS 2 sqlite) through pyrealsense2.

This is the only module of the project that imports ``pyrealsense2``.

* :func:`record_db3` writes captures to a ``.db3`` file through a software device and
  ``rs.recorder`` (pyrealsense2 2.59 records only ``.db3``).
* :func:`read_recording` replays a ``.bag`` / ``.db3`` file with playback not in real time and
  collects every depth (z16) and colour frame, in file order.
* :func:`capture_from_recording` turns one depth frame of a recording into a
  :class:`~app.types.Capture`.

Warm-up frames: librealsense sometimes drops the first frame a software sensor sends to the
recorder. :func:`record_db3` therefore first sends a warm-up frame numbered 0 on every stream and
numbers the real frames from 1; the device is named :data:`SOFTWARE_DEVICE_NAME`, and for such
recordings :func:`read_recording` discards the frames numbered 0. Frames of other recordings are
all kept.

RealSense stores intrinsics and depth units as float32; they are read back as the shortest
decimal that rounds to the stored float32 (so 0.001 and 424.5 come back exactly).
"""

from __future__ import annotations

import gc
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyrealsense2 as rs

from app.errors import CaptureError, InputError
from app.types import CameraIntrinsics, Capture

__all__ = [
    "SOFTWARE_DEVICE_NAME",
    "RealSenseConfig",
    "Recording",
    "capture_from_recording",
    "read_recording",
    "record_db3",
]

#: camera_info.name of the software device written by :func:`record_db3`.
SOFTWARE_DEVICE_NAME = "pnp-workstation software capture"
_RECORDING_SUFFIXES = (".bag", ".db3")
#: colour formats read, with the channel order that turns them into RGB.
_COLOR_FORMATS = {
    rs.format.rgb8: (3, [0, 1, 2]),
    rs.format.bgr8: (3, [2, 1, 0]),
    rs.format.rgba8: (4, [0, 1, 2]),
    rs.format.bgra8: (4, [2, 1, 0]),
}


@dataclass(frozen=True)
class RealSenseConfig:
    """Settings of recording and replay.

    Attributes:
        fps: frame rate written into recorded stream profiles (frames are spaced 1/fps apart).
        playback_timeout_s: longest wait for a replay to reach the end of its file.
        log_severity: librealsense console log level while this module works ("none", "fatal",
            "error", "warn", "info", "debug"); its errors become CaptureErrors anyway.
    """

    fps: int = 30
    playback_timeout_s: float = 60.0
    log_severity: str = "none"


@dataclass(frozen=True)
class Recording:
    """Every depth and colour frame of a RealSense recording, in file order.

    Attributes:
        depth_frames: ``N`` arrays ``(H, W)`` uint16 in units of ``depth_intrinsics.depth_scale``.
        color_frames: ``M`` arrays ``(Hc, Wc, 3)`` uint8 RGB (M may be 0).
        depth_intrinsics: intrinsics of the depth stream; depth_scale from the depth sensor's
            depth units.
        color_intrinsics: intrinsics of the colour stream, None without one (depth_scale left
            at its default, meaningless for colour).
        timestamps: ``N`` depth frame timestamps, milliseconds.
        color_timestamps: ``M`` colour frame timestamps, milliseconds.
        depth_frame_numbers: ``N`` frame numbers of the depth frames.
        device_name: camera_info.name of the recorded device.
    """

    depth_frames: list[np.ndarray]
    color_frames: list[np.ndarray]
    depth_intrinsics: CameraIntrinsics
    color_intrinsics: CameraIntrinsics | None
    timestamps: list[float]
    color_timestamps: list[float]
    depth_frame_numbers: list[int]
    device_name: str = ""


def _quiet(config: RealSenseConfig) -> None:
    try:
        severity = rs.log_severity.__members__[config.log_severity]
    except KeyError as e:
        raise InputError(
            "RealSenseConfig.log_severity",
            f"{config.log_severity!r} is not one of {sorted(rs.log_severity.__members__)}",
        ) from e
    rs.log_to_console(severity)


def _f32(value: float) -> float:
    """The shortest decimal that rounds to ``float32(value)``."""
    return float(np.format_float_scientific(np.float32(value), unique=True))


def _intrinsics_from_rs(intr: rs.intrinsics, depth_scale: float) -> CameraIntrinsics:
    return CameraIntrinsics(
        width=int(intr.width),
        height=int(intr.height),
        fx=_f32(intr.fx),
        fy=_f32(intr.fy),
        cx=_f32(intr.ppx),
        cy=_f32(intr.ppy),
        depth_scale=_f32(depth_scale),
    )


def _intrinsics_to_rs(k: CameraIntrinsics) -> rs.intrinsics:
    intr = rs.intrinsics()
    intr.width, intr.height = int(k.width), int(k.height)
    intr.fx, intr.fy, intr.ppx, intr.ppy = float(k.fx), float(k.fy), float(k.cx), float(k.cy)
    intr.model = rs.distortion.none
    intr.coeffs = [0.0] * 5
    return intr


# --------------------------------------------------------------------------------------------
# Recording
# --------------------------------------------------------------------------------------------


def _check_captures(captures: Sequence[Capture]) -> tuple[CameraIntrinsics, bool]:
    if not captures:
        raise InputError("captures", "nothing to record: give at least one capture")
    k = captures[0].intrinsics
    if k.width <= 0 or k.height <= 0 or k.fx <= 0 or k.fy <= 0 or k.depth_scale <= 0:
        raise InputError("capture.intrinsics", f"invalid intrinsics {k}")
    has_color = captures[0].color is not None
    for i, c in enumerate(captures):
        if c.intrinsics != k:
            raise InputError(f"captures[{i}].intrinsics", "differ from those of captures[0]")
        depth = np.asarray(c.depth)
        if depth.dtype != np.uint16 or depth.shape != (k.height, k.width):
            raise InputError(
                f"captures[{i}].depth",
                f"must be ({k.height}, {k.width}) uint16, got {depth.dtype} {depth.shape}",
            )
        if (c.color is not None) != has_color:
            raise InputError(f"captures[{i}].color", "either every capture has colour or none")
        if c.color is not None:
            color = np.asarray(c.color)
            if color.dtype != np.uint8 or color.shape != (k.height, k.width, 3):
                raise InputError(
                    f"captures[{i}].color",
                    f"must be ({k.height}, {k.width}, 3) uint8 RGB, got {color.dtype} "
                    f"{color.shape}",
                )
    return k, has_color


def _video_stream(
    stream: rs.stream, uid: int, fmt: rs.format, bpp: int, k: CameraIntrinsics, fps: int
) -> rs.video_stream:
    vs = rs.video_stream()
    vs.type = stream
    vs.index = 0
    vs.uid = uid
    vs.width, vs.height = int(k.width), int(k.height)
    vs.fps = int(fps)
    vs.bpp = bpp
    vs.fmt = fmt
    vs.intrinsics = _intrinsics_to_rs(k)
    return vs


def _send(
    sensor: rs.software_sensor,
    profile: rs.stream_profile,
    pixels: np.ndarray,
    bpp: int,
    number: int,
    timestamp_ms: float,
    depth_units: float | None = None,
) -> None:
    frame = rs.software_video_frame()
    frame.pixels = np.ascontiguousarray(pixels).tobytes()
    frame.bpp = bpp
    frame.stride = bpp * pixels.shape[1]
    frame.timestamp = timestamp_ms
    frame.domain = rs.timestamp_domain.system_time
    frame.frame_number = number
    frame.profile = profile.as_video_stream_profile()
    if depth_units is not None:
        frame.depth_units = depth_units
    sensor.on_video_frame(frame)


def record_db3(
    capture: Capture | Sequence[Capture],
    out_file: Path,
    *,
    config: RealSenseConfig | None = None,
) -> Path:
    """Record one capture (or a sequence sharing intrinsics) as a RealSense ``.db3`` file.

    The software device has a depth sensor (z16, the capture's intrinsics, depth units option =
    ``depth_scale``) and, when the captures have colour, a colour sensor (rgb8, the same
    intrinsics: the colour is registered to the depth). An existing file is replaced.

    Args:
        capture: depth ``(H, W)`` uint16, colour ``(H, W, 3)`` uint8 RGB or None.
        out_file: the ``.db3`` path (its folder is created if missing).

    Returns:
        ``out_file``.
    """
    config = config or RealSenseConfig()
    _quiet(config)
    captures = [capture] if isinstance(capture, Capture) else list(capture)
    k, has_color = _check_captures(captures)
    out_file = Path(out_file)
    if out_file.suffix != ".db3":
        raise InputError(
            "out_file", f"{out_file}: pyrealsense2 records only .db3 files, name it *.db3"
        )
    out_file.parent.mkdir(parents=True, exist_ok=True)
    if out_file.exists():
        out_file.unlink()

    device = rs.software_device()
    device.register_info(rs.camera_info.name, SOFTWARE_DEVICE_NAME)
    depth_sensor = device.add_sensor("Depth")
    depth_profile = depth_sensor.add_video_stream(
        _video_stream(rs.stream.depth, 0, rs.format.z16, 2, k, config.fps), True
    )
    depth_sensor.add_read_only_option(rs.option.depth_units, float(k.depth_scale))
    color_sensor = color_profile = None
    if has_color:
        color_sensor = device.add_sensor("Color")
        color_profile = color_sensor.add_video_stream(
            _video_stream(rs.stream.color, 1, rs.format.rgb8, 3, k, config.fps), True
        )
    sensors = [(depth_sensor, depth_profile)]
    if color_sensor is not None:
        sensors.append((color_sensor, color_profile))

    recorder = rs.recorder(str(out_file), device)
    try:
        for sensor, profile in sensors:
            sensor.open(profile)
            sensor.start(lambda _frame: None)
        period_ms = 1000.0 / config.fps
        # Frame 0 is a warm-up frame (the recorder may drop it; the reader discards it).
        for number in range(len(captures) + 1):
            c = captures[max(number - 1, 0)]
            t_ms = 1000.0 + number * period_ms
            _send(depth_sensor, depth_profile, np.asarray(c.depth), 2, number, t_ms, k.depth_scale)
            if color_sensor is not None:
                _send(color_sensor, color_profile, np.asarray(c.color), 3, number, t_ms)
        for sensor, _ in sensors:
            sensor.stop()
            sensor.close()
    except RuntimeError as e:
        raise CaptureError(f"{out_file}: recording failed ({e})") from e
    finally:
        # The file is finalised when the recorder (and the device it wraps) are destroyed.
        del recorder, sensors, depth_sensor, color_sensor, device
        gc.collect()
    if not out_file.is_file() or out_file.stat().st_size == 0:
        raise CaptureError(f"{out_file}: the recorder wrote no file")
    return out_file


# --------------------------------------------------------------------------------------------
# Replay
# --------------------------------------------------------------------------------------------


def read_recording(path: Path, *, config: RealSenseConfig | None = None) -> Recording:
    """Replay a ``.bag`` / ``.db3`` recording and collect all its depth and colour frames.

    Playback is not in real time, so no frame is dropped; every sensor is started while the
    playback is paused, so no sensor misses frames at the start. Only z16 depth and
    rgb8/bgr8/rgba8/bgra8 colour streams are read (other streams are ignored).

    Raises:
        CaptureError: the file is missing, is not a RealSense recording, has no depth stream or
            no depth frame, or the replay does not finish within ``playback_timeout_s``.
    """
    config = config or RealSenseConfig()
    _quiet(config)
    path = Path(path)
    if not path.is_file():
        raise CaptureError(f"{path}: recording file missing")
    if path.suffix.lower() not in _RECORDING_SUFFIXES:
        raise CaptureError(f"{path}: not a RealSense recording (expected a .bag or .db3 file)")
    ctx = rs.context()
    try:
        device = ctx.load_device(str(path.resolve()))
    except RuntimeError as e:
        raise CaptureError(f"{path}: not a readable RealSense recording ({e})") from e
    try:
        return _replay(device, path, config)
    finally:
        del device
        try:
            ctx.unload_device(str(path.resolve()))
        except RuntimeError:
            pass


def _replay(device: rs.device, path: Path, config: RealSenseConfig) -> Recording:
    name = device.get_info(rs.camera_info.name) if device.supports(rs.camera_info.name) else ""
    playback = device.as_playback()
    playback.set_real_time(False)

    depth_sel: tuple[rs.sensor, rs.video_stream_profile] | None = None
    color_sel: tuple[rs.sensor, rs.video_stream_profile] | None = None
    depth_scale = 0.001
    for sensor in device.query_sensors():
        for profile in sensor.get_stream_profiles():
            if not profile.is_video_stream_profile():
                continue
            if (
                depth_sel is None
                and profile.stream_type() == rs.stream.depth
                and profile.format() == rs.format.z16
            ):
                depth_sel = (sensor, profile.as_video_stream_profile())
                if sensor.is_depth_sensor():
                    depth_scale = sensor.as_depth_sensor().get_depth_scale()
            elif (
                color_sel is None
                and profile.stream_type() == rs.stream.color
                and profile.format() in _COLOR_FORMATS
            ):
                color_sel = (sensor, profile.as_video_stream_profile())
    if depth_sel is None:
        raise CaptureError(f"{path}: the recording has no depth stream (z16)")

    lock = threading.Lock()
    depth: list[tuple[int, float, np.ndarray]] = []
    color: list[tuple[int, float, np.ndarray]] = []

    def on_frame(frame: rs.frame) -> None:
        profile = frame.get_profile()
        data = np.asanyarray(frame.get_data())
        item = (int(frame.get_frame_number()), float(frame.get_timestamp()))
        if profile.stream_type() == rs.stream.depth:
            with lock:
                depth.append((*item, data.astype(np.uint16, copy=True)))
        else:
            nch, order = _COLOR_FORMATS[profile.format()]
            vp = profile.as_video_stream_profile()
            rgb = data.reshape(vp.height(), vp.width(), nch)[:, :, order].copy()
            with lock:
                color.append((*item, rgb))

    finished = threading.Event()

    def on_status(status: rs.playback_status) -> None:
        if status == rs.playback_status.stopped:
            finished.set()

    # Group the selected profiles by sensor (depth and colour may share one in some devices).
    by_sensor: list[tuple[rs.sensor, list[rs.stream_profile]]] = []
    for sel in (depth_sel, color_sel):
        if sel is None:
            continue
        for s, profiles in by_sensor:
            if s.get_info(rs.camera_info.name) == sel[0].get_info(rs.camera_info.name):
                profiles.append(sel[1])
                break
        else:
            by_sensor.append((sel[0], [sel[1]]))

    started: list[rs.sensor] = []
    try:
        for sensor, profiles in by_sensor:
            sensor.open(profiles)
        playback.pause()
        playback.set_status_changed_callback(on_status)
        for sensor, _ in by_sensor:
            sensor.start(on_frame)
            started.append(sensor)
        finished.clear()
        playback.resume()
        if not finished.wait(config.playback_timeout_s):
            raise CaptureError(
                f"{path}: replay did not reach the end of the file within "
                f"{config.playback_timeout_s} s"
            )
    except RuntimeError as e:
        raise CaptureError(f"{path}: replay failed ({e})") from e
    finally:
        for sensor in started:
            sensor.stop()
        for sensor, _ in by_sensor:
            try:
                sensor.close()
            except RuntimeError:
                pass

    if name == SOFTWARE_DEVICE_NAME:  # drop the warm-up frames of record_db3
        depth = [d for d in depth if d[0] != 0]
        color = [c for c in color if c[0] != 0]
    if not depth:
        raise CaptureError(f"{path}: the recording's depth stream holds no frame")

    depth_intr = _intrinsics_from_rs(depth_sel[1].get_intrinsics(), depth_scale)
    color_intr = (
        _intrinsics_from_rs(color_sel[1].get_intrinsics(), 0.001) if color_sel is not None else None
    )
    return Recording(
        depth_frames=[d[2] for d in depth],
        color_frames=[c[2] for c in color],
        depth_intrinsics=depth_intr,
        color_intrinsics=color_intr,
        timestamps=[d[1] for d in depth],
        color_timestamps=[c[1] for c in color],
        depth_frame_numbers=[d[0] for d in depth],
        device_name=name,
    )


def _registered(depth: CameraIntrinsics, color: CameraIntrinsics | None) -> bool:
    """True when the colour stream has the depth stream's geometry (colour registered)."""
    if color is None:
        return False
    return (
        (color.width, color.height) == (depth.width, depth.height)
        and abs(color.fx - depth.fx) < 1e-3
        and abs(color.fy - depth.fy) < 1e-3
        and abs(color.cx - depth.cx) < 1e-3
        and abs(color.cy - depth.cy) < 1e-3
    )


def capture_from_recording(
    path: Path,
    T_world_camera: np.ndarray,
    *,
    frame: int = -1,
    name: str | None = None,
    config: RealSenseConfig | None = None,
) -> Capture:
    """One depth frame of a recording as a :class:`Capture`.

    Args:
        path: ``.bag`` / ``.db3`` file.
        T_world_camera: ``(4, 4)`` camera pose in the world (a recording does not know it).
        frame: index of the depth frame (Python indexing: -1 = the last one).
        name: the capture's name; default the file's stem.

    The capture gets colour (the colour frame nearest in time) only when the colour stream is
    registered to the depth stream (same size and intrinsics); a real camera's unaligned colour
    is left out, since :class:`Capture` requires colour registered to the depth.
    """
    rec = read_recording(path, config=config)
    n = len(rec.depth_frames)
    if not -n <= frame < n:
        raise InputError(
            "frame", f"{frame} is out of range: {path} holds {n} depth frame(s) (0..{n - 1})"
        )
    i = frame % n
    color = None
    if rec.color_frames and _registered(rec.depth_intrinsics, rec.color_intrinsics):
        t = rec.timestamps[i]
        j = int(np.argmin(np.abs(np.asarray(rec.color_timestamps) - t)))
        color = rec.color_frames[j]
    T = np.asarray(T_world_camera, dtype=np.float64)
    if T.shape != (4, 4):
        raise InputError("T_world_camera", f"must be (4, 4), got {T.shape}")
    return Capture(
        depth=rec.depth_frames[i],
        intrinsics=rec.depth_intrinsics,
        T_world_camera=T.copy(),
        color=color,
        name=name if name is not None else Path(path).stem,
    )
