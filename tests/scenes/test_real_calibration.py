"""Real calibrations: a capture whose camera pose is orthonormal only to a few significant digits.

The capture is a real RealSense frame (``shared/data/real/tabletop-cheezit``, see its README)
written as a capture folder with its camera pose set from the table
(:func:`app.perception.table_frame_from_capture`); its ``camera.json`` is then perturbed the way
a calibration stored with few digits is: the rotation off orthonormal by 5e-5 loads (the rotation
replaced by the nearest one, the correction reported in the scene info), off by 0.05 is refused
with the measured value.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from app.cli import main
from app.errors import InputError
from app.perception import perceive, table_frame_from_capture
from app.scenes.capture_io import read_capture, write_capture
from app.types import (
    SE2,
    CameraIntrinsics,
    Capture,
    PickSelector,
    PlaceRegion,
    SceneTask,
    nearest_rotation,
    orthonormality_error,
)


def _real_dir() -> Path:
    env = os.environ.get("PNP_SHARED_DIR")
    shared = Path(env) if env else Path(__file__).resolve().parents[2].parent / "shared"
    return shared / "data" / "real" / "tabletop-cheezit"


@pytest.fixture(scope="module")
def real_folder(tmp_path_factory) -> Path:
    """The real Cheez-It capture as a capture folder (camera.json, depth, colour, scene.json)."""
    src = _real_dir()
    if not src.is_dir():
        pytest.skip(f"real capture {src} is absent (set PNP_SHARED_DIR to the shared dir)")
    meta = json.loads((src / "intrinsics.json").read_text())
    intrinsics = CameraIntrinsics(
        width=meta["width"],
        height=meta["height"],
        fx=meta["fx"],
        fy=meta["fy"],
        cx=meta["cx"],
        cy=meta["cy"],
        depth_scale=meta["depth_scale"],
    )
    mask = np.asarray(Image.open(src / "object_mask.png")) > 127
    capture = Capture(
        depth=np.asarray(Image.open(src / "depth.png")),
        intrinsics=intrinsics,
        T_world_camera=np.eye(4),
        color=np.asarray(Image.open(src / "color.png").convert("RGB")),
        name="tabletop-cheezit",
        task=SceneTask(
            PickSelector(mask=mask), PlaceRegion((0.4, -0.3), (0.8, 0.3)), SE2(0.6, 0.2, 0.0)
        ),
    )
    capture.T_world_camera = table_frame_from_capture(capture, object_distance=0.6)
    return write_capture(capture, tmp_path_factory.mktemp("real") / "tabletop-cheezit")


def _perturbed(folder: Path, out: Path, error: float) -> tuple[Path, np.ndarray]:
    """A copy of ``folder`` whose camera.json rotation is ``R (I + E)``, E symmetric, scaled so
    that ``max |R^T R - I|`` is ``error``; returns the copy and the original pose."""
    import shutil

    shutil.copytree(folder, out)
    cam = json.loads((folder / "camera.json").read_text())
    T = np.array(cam["T_world_camera"])
    E = np.array([[0.2, 0.5, -0.3], [0.5, -0.4, 0.1], [-0.3, 0.1, 0.6]])
    R = T[:3, :3]

    def err_of(scale: float) -> float:
        return orthonormality_error(R @ (np.eye(3) + scale * E))

    lo, hi = 0.0, 1.0  # bisection for the scale that gives exactly `error`
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if err_of(mid) < error else (lo, mid)
    bad = T.copy()
    bad[:3, :3] = R @ (np.eye(3) + hi * E)
    cam["T_world_camera"] = bad.tolist()
    (out / "camera.json").write_text(json.dumps(cam))
    return out, T


def test_the_written_pose_is_used_as_given(real_folder):
    capture = read_capture(real_folder)
    assert capture.pose_correction is None
    assert orthonormality_error(capture.T_world_camera[:3, :3]) < 1e-12


def test_a_pose_off_by_5e5_loads_and_says_so(real_folder, tmp_path, capsys):
    folder, T0 = _perturbed(real_folder, tmp_path / "off-5e-5", 5e-5)
    given = np.array(json.loads((folder / "camera.json").read_text())["T_world_camera"])
    assert orthonormality_error(given[:3, :3]) == pytest.approx(5e-5, rel=1e-6)

    capture = read_capture(folder)
    corr = capture.pose_correction
    assert corr is not None
    assert corr.field == "camera.json.T_world_camera"
    assert corr.orthonormality_error == pytest.approx(5e-5, rel=1e-6)
    assert corr.tolerance == 1e-3
    R = capture.T_world_camera[:3, :3]
    # The nearest rotation: orthonormal, det +1, the translation kept, and close to the
    # calibration before it was perturbed.
    assert orthonormality_error(R) < 1e-12 and np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R, nearest_rotation(given[:3, :3]), atol=1e-12)
    np.testing.assert_array_equal(capture.T_world_camera[:3, 3], given[:3, 3])
    assert 0 < corr.max_change < 1e-4
    np.testing.assert_allclose(R, T0[:3, :3], atol=1e-4)
    assert "5e-05" in corr.describe() and "nearest rotation" in corr.describe()

    # Perception and the scene info run on it, and the scene info reports the correction.
    result = perceive(capture)
    assert len(result.objects) == 1 and result.pick_index == 0
    assert main(["scenes", "show", str(folder), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["camera_pose_correction"]["orthonormality_error"] == pytest.approx(5e-5, rel=1e-6)
    assert "nearest rotation" in doc["camera_pose_correction"]["message"]
    assert main(["scenes", "show", str(folder)]) == 0
    assert "camera pose corrected" in capsys.readouterr().out


def test_the_server_scene_info_reports_the_correction(real_folder, tmp_path):
    from app.pipeline import load_planning_inputs
    from app.server.session import SceneState

    folder, _ = _perturbed(real_folder, tmp_path / "off-5e-5", 5e-5)
    inputs = load_planning_inputs(str(folder))
    state = SceneState("tabletop-cheezit", "recorded", inputs, (0.3, -0.4), (0.9, 0.4), 0.0)
    info = state.to_dict()["camera_pose_correction"]
    assert info["field"] == "camera.json.T_world_camera"
    assert info["orthonormality_error"] == pytest.approx(5e-5, rel=1e-6)
    plain = SceneState("x", "recorded", load_planning_inputs(str(real_folder)), (0, 0), (1, 1), 0)
    assert plain.to_dict()["camera_pose_correction"] is None


def test_a_pose_off_by_0_05_is_refused_naming_the_value(real_folder, tmp_path, capsys):
    folder, _ = _perturbed(real_folder, tmp_path / "off-0.05", 0.05)
    with pytest.raises(InputError) as e:
        read_capture(folder)
    assert e.value.field == "camera.json.T_world_camera"
    assert "0.05" in str(e.value) and "1e-03" not in str(e.value)
    assert "at most 0.001 is corrected" in str(e.value)
    rc = main(["scenes", "show", str(folder)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("error:") and "0.05" in err and len(err.splitlines()) == 1


def test_a_reflection_is_refused_however_orthonormal(real_folder, tmp_path):
    import shutil

    folder = tmp_path / "mirrored"
    shutil.copytree(real_folder, folder)
    cam = json.loads((folder / "camera.json").read_text())
    T = np.array(cam["T_world_camera"])
    T[:3, 0] *= -1.0
    cam["T_world_camera"] = T.tolist()
    (folder / "camera.json").write_text(json.dumps(cam))
    with pytest.raises(InputError, match="reflection"):
        read_capture(folder)
