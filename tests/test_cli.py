"""The ``pnp scenes`` commands, end to end, and their error messages (exit code, no traceback)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from app.cli import main

REPO = Path(__file__).resolve().parents[1]


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "app.cli", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )


def _capture_folder(tmp: Path, depth: np.ndarray, camera: dict | None = None) -> Path:
    tmp.mkdir(parents=True, exist_ok=True)
    cam = {
        "model": "d455",
        "width": int(depth.shape[1]),
        "height": int(depth.shape[0]),
        "fx": 424.0,
        "fy": 424.0,
        "cx": depth.shape[1] / 2,
        "cy": depth.shape[0] / 2,
        "depth_scale": 0.001,
        "T_world_camera": np.eye(4).tolist(),
    }
    if camera is not None:
        cam.update(camera)
    (tmp / "camera.json").write_text(json.dumps(cam))
    Image.fromarray(depth.astype(np.uint16)).save(tmp / "depth.png")
    return tmp


def test_scenes_list_json_names_every_shipped_scene(capsys):
    assert main(["scenes", "list", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    names = {s["name"] for s in out["scenes"]}
    kinds = {s["kind"] for s in out["scenes"]}
    assert out["default"] in names
    assert len([s for s in out["scenes"] if s["kind"] == "simulated"]) >= 6
    assert kinds == {"simulated", "recorded"}


def test_scenes_show_json_has_the_contract_fields(capsys):
    assert main(["scenes", "show", "clutter-5-a", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out["objects"]) == 5
    for obj in [*out["objects"], out["pick"]]:
        assert len(obj["centroid"]) == 3 and len(obj["extent"]) == 3 and obj["n_points"] > 0
    assert set(out["table"]) >= {"height", "normal"}
    assert out["table"]["normal"][2] > 0.99


@pytest.mark.parametrize("name", ["recording-bricks-5-a", "capture-clutter-6-b"])
def test_shipped_recorded_captures_are_perceived(capsys, name):
    assert main(["scenes", "show", name, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["kind"] == "recorded" and out["pick"] is not None and len(out["objects"]) >= 4


def test_render_then_record_round_trip(tmp_path, capsys):
    from app.scenes.capture_io import read_capture
    from app.scenes.realsense import read_recording

    assert main(["scenes", "render", "clutter-4-a", "--out", str(tmp_path / "cap")]) == 0
    assert main(["scenes", "record", "clutter-4-a", "--out", str(tmp_path / "rec.db3")]) == 0
    rendered = read_capture(tmp_path / "cap")
    recording = read_recording(tmp_path / "rec.db3")
    assert len(recording.depth_frames) == 1
    assert np.array_equal(recording.depth_frames[0], rendered.depth)


def _assert_user_error(proc: subprocess.CompletedProcess, *needles: str) -> None:
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    line = proc.stderr.strip().splitlines()[-1]
    assert line.startswith("error:")
    for n in needles:
        assert n in line, line


def test_unknown_scene(tmp_path):
    _assert_user_error(_run("scenes", "show", "no-such-scene"), "no-such-scene")


def test_missing_camera_json(tmp_path):
    folder = tmp_path / "cap"
    folder.mkdir()
    Image.fromarray(np.full((48, 64), 800, np.uint16)).save(folder / "depth.png")
    _assert_user_error(_run("scenes", "show", str(folder)), "camera.json")


def test_malformed_camera_json(tmp_path):
    folder = _capture_folder(tmp_path / "cap", np.full((48, 64), 800, np.uint16))
    (folder / "camera.json").write_text("{not json")
    _assert_user_error(_run("scenes", "show", str(folder)), "camera.json")


def test_image_size_does_not_match_the_intrinsics(tmp_path):
    folder = _capture_folder(tmp_path / "cap", np.full((48, 64), 800, np.uint16), {"width": 640})
    _assert_user_error(_run("scenes", "show", str(folder)), "640")


def test_all_invalid_depth(tmp_path):
    folder = _capture_folder(tmp_path / "cap", np.zeros((48, 64), np.uint16))
    _assert_user_error(_run("scenes", "show", str(folder)), "invalid")


def test_no_table_found(tmp_path):
    # A camera looking along world x at a wall 1 m away: no horizontal plane anywhere.
    T = np.array([[0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 0.3], [0, 0, 0, 1]], dtype=float)
    folder = _capture_folder(
        tmp_path / "cap", np.full((120, 160), 1000, np.uint16), {"T_world_camera": T.tolist()}
    )
    _assert_user_error(_run("scenes", "show", str(folder)), "table")


def test_bad_scene_file_names_the_field(tmp_path):
    text = (REPO / "scenes" / "clutter-4-a.yaml").read_text()
    bad = tmp_path / "bad.yaml"
    corrupted = text.replace("preset: tomato_soup_can,", "preset: tomato_soup_can, radius: -0.033,")
    assert corrupted != text
    bad.write_text(corrupted)
    _assert_user_error(_run("scenes", "show", str(bad)), "objects[0].radius")


def test_record_refuses_a_non_db3_name(tmp_path):
    _assert_user_error(
        _run("scenes", "record", "clutter-4-a", "--out", str(tmp_path / "x.bag")), ".db3"
    )
