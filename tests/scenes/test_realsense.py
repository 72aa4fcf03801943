"""RealSense recordings: replay of a genuine D435 .bag, .db3 record/replay round trips, errors."""

from __future__ import annotations

import os
import shutil
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from app.errors import CaptureError, InputError
from app.scenes.realsense import (
    SOFTWARE_DEVICE_NAME,
    capture_from_recording,
    read_recording,
    record_db3,
)
from app.types import CameraIntrinsics, Capture


def _shared_dir() -> Path:
    env = os.environ.get("PNP_SHARED_DIR")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2] / ".." / "shared"


REAL_BAG = _shared_dir() / "data" / "real" / "d435-office-640x480.bag"
needs_real = pytest.mark.skipif(
    not REAL_BAG.is_file(),
    reason=f"real RealSense data not found at {REAL_BAG} (set PNP_SHARED_DIR to the shared dir)",
)

K_848 = CameraIntrinsics(
    width=848, height=480, fx=424.5, fy=423.25, cx=421.1, cy=239.7, depth_scale=0.001
)


def synthetic_capture(k: CameraIntrinsics = K_848, seed: int = 0) -> Capture:
    """A tilted plane (ramp) in depth with invalid (zero) pixels, a textured colour image."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0 : k.height, 0 : k.width]
    depth_m = 0.6 + 0.0008 * v + 0.0002 * u  # 0.6 .. ~1.15 m
    depth = np.round(depth_m / k.depth_scale).astype(np.uint16)
    depth[rng.random(depth.shape) < 0.05] = 0  # scattered invalid pixels
    depth[:, :12] = 0  # invalid band at the left edge, as on a D4xx
    color = np.stack([(u * 255 // k.width), (v * 255 // k.height), (u + v) % 256], axis=-1)
    color = (color + rng.integers(0, 8, color.shape)).clip(0, 255).astype(np.uint8)
    T = np.eye(4)
    T[:3, 3] = [0.5, 0.0, 0.8]
    return Capture(depth=depth, intrinsics=k, T_world_camera=T, color=color, name="synthetic")


# --------------------------------------------------------------------------------------------
# Genuine D435 recording
# --------------------------------------------------------------------------------------------


@needs_real
def test_real_d435_bag_replays_every_frame():
    rec = read_recording(REAL_BAG)
    assert len(rec.depth_frames) == 2
    assert len(rec.color_frames) == 1
    assert rec.device_name == "Intel RealSense D435"
    k = rec.depth_intrinsics
    assert (k.width, k.height) == (640, 480)
    assert k.fx == pytest.approx(390.4, abs=0.1)
    assert k.depth_scale == pytest.approx(0.001, rel=1e-9)
    assert rec.color_intrinsics is not None
    assert rec.color_intrinsics.fx == pytest.approx(613.2, abs=0.1)
    for d in rec.depth_frames:
        assert d.dtype == np.uint16 and d.shape == (480, 640)
        assert 0.3 < np.count_nonzero(d) / d.size <= 1.0
    assert rec.color_frames[0].dtype == np.uint8 and rec.color_frames[0].shape == (480, 640, 3)
    assert rec.timestamps[0] < rec.timestamps[1]
    assert rec.depth_frame_numbers[0] < rec.depth_frame_numbers[1]
    # The two depth frames are separate exposures, not one frame read twice.
    assert not np.array_equal(rec.depth_frames[0], rec.depth_frames[1])


@needs_real
def test_real_d435_capture_from_recording():
    T = np.eye(4)
    T[2, 3] = 1.0
    first = capture_from_recording(REAL_BAG, T, frame=0)
    last = capture_from_recording(REAL_BAG, T, frame=-1, name="office")
    assert first.name == "d435-office-640x480" and last.name == "office"
    assert first.depth.shape == (480, 640)
    assert first.intrinsics.fx == pytest.approx(390.43, abs=0.01)
    np.testing.assert_array_equal(last.T_world_camera, T)
    # D435 colour is not registered to the depth (other intrinsics): left out of the Capture.
    assert first.color is None
    assert not np.array_equal(first.depth, last.depth)
    with pytest.raises(InputError, match="out of range") as e:
        capture_from_recording(REAL_BAG, T, frame=2)
    assert e.value.field == "frame"


# --------------------------------------------------------------------------------------------
# Synthetic .db3 round trips
# --------------------------------------------------------------------------------------------


def test_db3_round_trip_is_pixel_exact(tmp_path):
    """Acceptance: capture -> .db3 -> capture keeps depth, colour, intrinsics, depth scale."""
    cap = synthetic_capture()
    out = record_db3(cap, tmp_path / "rec.db3")
    assert out == tmp_path / "rec.db3" and out.stat().st_size > 0

    rec = read_recording(out)
    assert rec.device_name == SOFTWARE_DEVICE_NAME
    assert len(rec.depth_frames) == 1 and len(rec.color_frames) == 1
    np.testing.assert_array_equal(rec.depth_frames[0], cap.depth)
    np.testing.assert_array_equal(rec.color_frames[0], cap.color)
    assert rec.depth_frames[0].dtype == np.uint16 and rec.color_frames[0].dtype == np.uint8
    assert rec.depth_intrinsics == cap.intrinsics
    assert rec.color_intrinsics is not None
    assert (rec.color_intrinsics.fx, rec.color_intrinsics.cx) == (cap.intrinsics.fx, 421.1)

    back = capture_from_recording(out, cap.T_world_camera)
    np.testing.assert_array_equal(back.depth, cap.depth)
    np.testing.assert_array_equal(back.color, cap.color)
    assert back.intrinsics == cap.intrinsics
    np.testing.assert_array_equal(back.T_world_camera, cap.T_world_camera)


def test_db3_multi_frame_order_scale_and_warmup_dropped(tmp_path):
    k = CameraIntrinsics(width=320, height=240, fx=200.0, fy=201.0, cx=160.5, cy=119.5,
                         depth_scale=0.0001)  # fmt: skip
    caps = []
    for i in range(6):
        c = synthetic_capture(k, seed=i)
        c.depth[0, 0] = 1000 + i  # frame id in a pixel
        caps.append(c)
    out = record_db3(caps, tmp_path / "seq.db3")
    rec = read_recording(out)
    assert rec.depth_intrinsics == k  # depth_scale 0.0001 survives float32 storage
    assert rec.depth_frame_numbers == [1, 2, 3, 4, 5, 6]  # the warm-up frame 0 is gone
    assert [int(d[0, 0]) for d in rec.depth_frames] == [1000 + i for i in range(6)]
    assert np.all(np.diff(rec.timestamps) > 0) and len(rec.color_timestamps) == 6
    for c, d, col in zip(caps, rec.depth_frames, rec.color_frames, strict=True):
        np.testing.assert_array_equal(d, c.depth)
        np.testing.assert_array_equal(col, c.color)
    third = capture_from_recording(out, np.eye(4), frame=2)
    np.testing.assert_array_equal(third.depth, caps[2].depth)
    np.testing.assert_array_equal(third.color, caps[2].color)


def test_db3_depth_only(tmp_path):
    cap = synthetic_capture()
    cap.color = None
    rec = read_recording(record_db3(cap, tmp_path / "d.db3"))
    assert rec.color_frames == [] and rec.color_intrinsics is None
    np.testing.assert_array_equal(rec.depth_frames[0], cap.depth)
    assert capture_from_recording(tmp_path / "d.db3", np.eye(4)).color is None


def test_record_db3_replaces_existing_file(tmp_path):
    out = tmp_path / "sub" / "r.db3"
    record_db3(synthetic_capture(seed=1), out)
    cap = synthetic_capture(seed=2)
    record_db3(cap, out)
    rec = read_recording(out)
    assert len(rec.depth_frames) == 1
    np.testing.assert_array_equal(rec.depth_frames[0], cap.depth)


# --------------------------------------------------------------------------------------------
# Errors
# --------------------------------------------------------------------------------------------


def test_missing_file(tmp_path):
    with pytest.raises(CaptureError, match="missing"):
        read_recording(tmp_path / "nope.bag")


@pytest.mark.parametrize("name", ["junk.bag", "junk.db3"])
def test_not_a_recording(tmp_path, name):
    p = tmp_path / name
    p.write_bytes(b"this is not a RealSense recording\n" * 10)
    with pytest.raises(CaptureError, match="not a readable RealSense recording"):
        read_recording(p)


def test_wrong_suffix(tmp_path):
    p = tmp_path / "frames.mp4"
    p.write_bytes(b"\x00" * 64)
    with pytest.raises(CaptureError, match=r"\.bag or \.db3"):
        read_recording(p)


def test_recording_without_depth_stream(tmp_path):
    src = record_db3(synthetic_capture(), tmp_path / "full.db3")
    p = tmp_path / "colour_only.db3"
    shutil.copy(src, p)
    with sqlite3.connect(p) as db:  # strip the depth stream's topics from the ROS 2 bag
        ids = [r[0] for r in db.execute("SELECT id FROM topics WHERE name LIKE '%/Depth_0/%'")]
        assert ids
        marks = ",".join("?" * len(ids))
        db.execute(f"DELETE FROM messages WHERE topic_id IN ({marks})", ids)
        db.execute(f"DELETE FROM topics WHERE id IN ({marks})", ids)
    with pytest.raises(CaptureError, match="no depth stream"):
        read_recording(p)


def test_record_db3_bad_inputs(tmp_path):
    cap = synthetic_capture()
    with pytest.raises(InputError, match=r"\.db3") as e:
        record_db3(cap, tmp_path / "x.bag")
    assert e.value.field == "out_file"
    bad = Capture(depth=cap.depth.astype(np.float32), intrinsics=cap.intrinsics,
                  T_world_camera=np.eye(4))  # fmt: skip
    with pytest.raises(InputError, match="uint16"):
        record_db3(bad, tmp_path / "x.db3")
    small = Capture(depth=cap.depth[:100], intrinsics=cap.intrinsics, T_world_camera=np.eye(4))
    with pytest.raises(InputError, match=r"\(480, 848\)"):
        record_db3(small, tmp_path / "x.db3")
    with pytest.raises(InputError, match="at least one"):
        record_db3([], tmp_path / "x.db3")
    assert not (tmp_path / "x.db3").exists()
