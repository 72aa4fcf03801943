"""Capture folders: exact write/read round trips, recordings in folders, every bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from app.errors import CaptureError, InputError
from app.scenes.capture_io import is_capture_folder, read_capture, write_capture
from app.types import SE2, CameraIntrinsics, Capture, PickSelector, PlaceRegion, SceneTask

K = CameraIntrinsics(width=64, height=48, fx=52.5, fy=52.25, cx=31.7, cy=23.2, depth_scale=0.001)


def rigid(yaw: float = 0.3, t=(0.4, -0.1, 0.9)) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]) @ np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = t
    return T


def make_capture(task: SceneTask | None = None, seed: int = 0) -> Capture:
    rng = np.random.default_rng(seed)
    depth = rng.integers(0, 65535, (K.height, K.width), dtype=np.uint16)  # full uint16 range
    depth[:5] = 0
    depth[5, 5] = 65535
    color = rng.integers(0, 256, (K.height, K.width, 3), dtype=np.uint8)
    labels = np.zeros((K.height, K.width), np.uint16)
    labels[10:20, 10:30] = 3
    labels[30:40, 40:50] = 700
    truth = {
        "objects": [{"id": "mug", "index": 3, "shape": "mug", "T_world_obj": rigid().tolist()}],
        "seed": 7,
    }
    return Capture(depth=depth, intrinsics=K, T_world_camera=rigid(), color=color, name="scn",
                   task=task, labels=labels, truth=truth)  # fmt: skip


def task_with(pick: PickSelector) -> SceneTask:
    return SceneTask(pick=pick, place_region=PlaceRegion(min=(0.2, -0.4), max=(0.7, 0.35)),
                     target=SE2(0.5, 0.1, -1.25))  # fmt: skip


def mask() -> np.ndarray:
    m = np.zeros((K.height, K.width), bool)
    m[12:22, 8:30] = True
    return m


def assert_same(a: Capture, b: Capture) -> None:
    np.testing.assert_array_equal(a.depth, b.depth)
    assert a.depth.dtype == b.depth.dtype == np.uint16
    assert a.intrinsics == b.intrinsics
    np.testing.assert_array_equal(a.T_world_camera, b.T_world_camera)
    for x, y in ((a.color, b.color), (a.labels, b.labels)):
        assert (x is None) == (y is None)
        if x is not None:
            np.testing.assert_array_equal(x, y)
            assert x.dtype == y.dtype
    assert a.truth == b.truth
    assert a.name == b.name


@pytest.mark.parametrize(
    "pick",
    [
        PickSelector(mask=mask()),
        PickSelector(point=(0.55, -0.05, 0.04)),
        PickSelector(region=((0.4, -0.2), (0.6, 0.1))),
    ],
    ids=["mask", "point", "region"],
)
def test_round_trip_exact(tmp_path, pick):
    cap = make_capture(task_with(pick))
    out = write_capture(cap, tmp_path / "cap")
    assert out == tmp_path / "cap" and is_capture_folder(out)
    names = {p.name for p in out.iterdir()}
    assert {
        "camera.json",
        "depth.png",
        "color.png",
        "scene.json",
        "labels.png",
        "truth.json",
    } <= names
    assert ("pick_mask.png" in names) == (pick.mask is not None)
    with Image.open(out / "depth.png") as im:
        assert im.mode.startswith("I;16")

    back = read_capture(out)
    assert_same(cap, back)
    assert back.task is not None
    assert back.task.place_region == cap.task.place_region
    assert back.task.target == cap.task.target
    if pick.mask is not None:
        np.testing.assert_array_equal(back.task.pick.mask, pick.mask)
        assert back.task.pick.point is None and back.task.pick.region is None
    else:
        assert back.task.pick.mask is None
        assert back.task.pick.point == pick.point
        assert back.task.pick.region == pick.region
    cam = json.loads((out / "camera.json").read_text())
    assert cam["model"] == "d455" and cam["fx"] == 52.5 and len(cam["T_world_camera"]) == 4


def test_round_trip_minimal(tmp_path):
    cap = make_capture()
    cap = Capture(depth=cap.depth, intrinsics=K, T_world_camera=cap.T_world_camera, name="bare")
    out = write_capture(cap, tmp_path / "bare")
    assert sorted(p.name for p in out.iterdir()) == ["camera.json", "depth.png"]
    back = read_capture(out)
    assert_same(cap, back)  # no scene.json: the name is the folder's
    assert back.task is None and back.color is None and back.labels is None and back.truth is None


def test_recording_folder(tmp_path):
    """A folder with recording.db3: intrinsics from the recording, T_world_camera from JSON."""
    from app.scenes.realsense import record_db3

    cap = make_capture(task_with(PickSelector(mask=mask())))
    folder = write_capture(cap, tmp_path / "rec")
    (folder / "depth.png").unlink()
    (folder / "color.png").unlink()
    record_db3(cap, folder / "recording.db3")
    cam = json.loads((folder / "camera.json").read_text())
    (folder / "camera.json").write_text(json.dumps({"T_world_camera": cam["T_world_camera"]}))
    back = read_capture(folder)
    assert_same(cap, back)
    np.testing.assert_array_equal(back.task.pick.mask, mask())

    cam_full = dict(cam)  # intrinsics in camera.json must agree with the recording
    (folder / "camera.json").write_text(json.dumps(cam_full))
    assert read_capture(folder).intrinsics == K
    (folder / "camera.json").write_text(json.dumps({**cam, "fx": 60.0}))
    with pytest.raises(InputError, match="disagrees with the recording") as e:
        read_capture(folder)
    assert e.value.field == "camera.json.fx"


# --------------------------------------------------------------------------------------------
# Errors
# --------------------------------------------------------------------------------------------


@pytest.fixture
def folder(tmp_path) -> Path:
    return write_capture(make_capture(task_with(PickSelector(mask=mask()))), tmp_path / "c")


def edit_json(path: Path, **changes) -> None:
    obj = json.loads(path.read_text())
    for k, v in changes.items():
        if v is None:
            obj.pop(k)
        else:
            obj[k] = v
    path.write_text(json.dumps(obj))


def test_folder_missing(tmp_path):
    with pytest.raises(CaptureError, match="capture folder missing"):
        read_capture(tmp_path / "nowhere")


def test_camera_json_missing(folder):
    (folder / "camera.json").unlink()
    with pytest.raises(CaptureError, match=r"camera\.json missing"):
        read_capture(folder)


def test_camera_json_malformed(folder):
    (folder / "camera.json").write_text('{"fx": 1.0,')
    with pytest.raises(CaptureError, match=r"camera\.json: malformed JSON"):
        read_capture(folder)


@pytest.mark.parametrize(
    ("changes", "field", "msg"),
    [
        ({"fx": 0.0}, "camera.json.fx", "> 0"),
        ({"fy": -3.0}, "camera.json.fy", "> 0"),
        ({"fx": "52"}, "camera.json.fx", "finite number"),
        ({"cx": None}, "camera.json.cx", "missing"),
        ({"width": 64.5}, "camera.json.width", "positive integer"),
        ({"depth_scale": 0}, "camera.json.depth_scale", "> 0"),
        ({"T_world_camera": None}, "camera.json.T_world_camera", "missing"),
        ({"T_world_camera": np.eye(3).tolist()}, "camera.json.T_world_camera", "4x4"),
        ({"T_world_camera": np.diag([2.0, 2, 2, 1]).tolist()}, "camera.json.T_world_camera",
         "rigid"),
        ({"T_world_camera": np.diag([1, 1, -1, 1.0]).tolist()}, "camera.json.T_world_camera",
         "rigid"),
        ({"T_world_camera": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]]},
         "camera.json.T_world_camera", "last row"),
    ],
)  # fmt: skip
def test_camera_json_bad_fields(folder, changes, field, msg):
    edit_json(folder / "camera.json", **changes)
    with pytest.raises(InputError, match=msg) as e:
        read_capture(folder)
    assert e.value.field == field


def test_depth_missing(folder):
    (folder / "depth.png").unlink()
    with pytest.raises(CaptureError, match=r"depth\.png missing"):
        read_capture(folder)


def test_depth_not_uint16(folder):
    Image.fromarray(np.full((K.height, K.width), 9, np.uint8)).save(folder / "depth.png")
    with pytest.raises(CaptureError, match=r"depth\.png: depth must be a 16-bit"):
        read_capture(folder)


def test_depth_not_an_image(folder):
    (folder / "depth.png").write_bytes(b"not a png")
    with pytest.raises(CaptureError, match="not a readable PNG"):
        read_capture(folder)


def test_depth_size_mismatch(folder):
    Image.fromarray(np.ones((K.height, K.width + 2), np.uint16)).save(folder / "depth.png")
    with pytest.raises(CaptureError, match="66x48 but the intrinsics say 64x48"):
        read_capture(folder)


def test_depth_all_zero(folder):
    Image.fromarray(np.zeros((K.height, K.width), np.uint16)).save(folder / "depth.png")
    with pytest.raises(CaptureError, match="all zero"):
        read_capture(folder)


def test_color_size_mismatch(folder):
    Image.fromarray(np.zeros((K.height - 1, K.width, 3), np.uint8)).save(folder / "color.png")
    with pytest.raises(CaptureError, match=r"color\.png: colour image is 64x47"):
        read_capture(folder)


def test_labels_size_mismatch(folder):
    Image.fromarray(np.zeros((10, 10), np.uint16)).save(folder / "labels.png")
    with pytest.raises(CaptureError, match=r"labels\.png: labels image is 10x10"):
        read_capture(folder)


def test_mask_size_mismatch(folder):
    Image.fromarray(np.full((10, 12), 255, np.uint8)).save(folder / "pick_mask.png")
    with pytest.raises(CaptureError, match=r"pick_mask\.png: pick mask is 12x10"):
        read_capture(folder)


def test_scene_json_malformed(folder):
    (folder / "scene.json").write_text("[1, 2")
    with pytest.raises(CaptureError, match=r"scene\.json: malformed JSON"):
        read_capture(folder)


@pytest.mark.parametrize(
    ("changes", "field", "msg"),
    [
        ({"pick": None}, "scene.json.pick", "missing"),
        ({"pick": {"mask": "pick_mask.png", "point": [0, 0, 0]}}, "scene.json.pick",
         "exactly one"),
        ({"pick": {"point": [0.1, 0.2]}}, "scene.json.pick.point", r"\[x, y, z\]"),
        ({"pick": {"region": {"min": [0, 0]}}}, "scene.json.pick.region", "min"),
        ({"pick": {"mask": "../escape.png"}}, "scene.json.pick.mask", "file name"),
        ({"place_region": {"min": [0.5, 0], "max": [0.2, 1]}}, "scene.json.place_region",
         "<= max"),
        ({"place_region": {"min": [0, "a"], "max": [1, 1]}}, "scene.json.place_region.min",
         "finite"),
        ({"target": [0.5, 0.1]}, "scene.json.target", r"\[x, y, yaw\]"),
        ({"target": None}, "scene.json.target", "missing"),
        ({"name": 5}, "scene.json.name", "string"),
    ],
)  # fmt: skip
def test_scene_json_bad_fields(folder, changes, field, msg):
    edit_json(folder / "scene.json", **changes)
    with pytest.raises(InputError, match=msg) as e:
        read_capture(folder)
    assert e.value.field == field


def test_mask_file_missing(folder):
    (folder / "pick_mask.png").unlink()
    with pytest.raises(CaptureError, match=r"pick_mask\.png: file missing"):
        read_capture(folder)


def test_write_rejects_inconsistent_capture(tmp_path):
    cap = make_capture()
    bad_shape = Capture(depth=cap.depth[:, :10], intrinsics=K, T_world_camera=np.eye(4))
    with pytest.raises(InputError, match="does not match the intrinsics") as e:
        write_capture(bad_shape, tmp_path / "a")
    assert e.value.field == "capture.depth"
    bad_color = Capture(depth=cap.depth, intrinsics=K, T_world_camera=np.eye(4),
                        color=cap.color[..., :2])  # fmt: skip
    with pytest.raises(InputError, match="uint8 RGB") as e:
        write_capture(bad_color, tmp_path / "b")
    assert e.value.field == "capture.color"
    bad_mask = Capture(depth=cap.depth, intrinsics=K, T_world_camera=np.eye(4),
                       task=task_with(PickSelector(mask=np.ones((3, 3), bool))))  # fmt: skip
    with pytest.raises(InputError, match="mask shape") as e:
        write_capture(bad_mask, tmp_path / "c")
    assert e.value.field == "task.pick.mask"


def _real_bag() -> Path:
    import os

    env = os.environ.get("PNP_SHARED_DIR")
    shared = Path(env) if env else Path(__file__).resolve().parents[2] / ".." / "shared"
    return shared / "data" / "real" / "d435-office-640x480.bag"


def test_real_bag_folder(tmp_path):
    bag = _real_bag()
    if not bag.is_file():
        pytest.skip(f"real RealSense data not found at {bag} (set PNP_SHARED_DIR)")
    folder = tmp_path / "office"
    folder.mkdir()
    (folder / "recording.bag").symlink_to(bag.resolve())
    T = rigid()
    (folder / "camera.json").write_text(json.dumps({"model": "d435", "T_world_camera": T.tolist()}))
    first, last = read_capture(folder, frame=0), read_capture(folder)
    assert first.depth.shape == (480, 640) and first.intrinsics.fx == pytest.approx(390.4, abs=0.1)
    assert first.intrinsics.depth_scale == pytest.approx(0.001)
    assert first.name == "office" and first.color is None  # D435 colour is not registered
    np.testing.assert_array_equal(first.T_world_camera, T)
    assert not np.array_equal(first.depth, last.depth)
    with pytest.raises(InputError, match="out of range"):
        read_capture(folder, frame=5)


def test_import_does_not_load_pyrealsense2():
    import subprocess
    import sys

    code = "import sys, app.scenes.capture_io; print('pyrealsense2' in sys.modules)"
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"
