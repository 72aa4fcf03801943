"""Tests of scene-file loading and validation (app/scenes/spec.py)."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest

from app.errors import InputError
from app.scenes.spec import load_scene, scene_from_dict

BASE = {
    "name": "t",
    "table": {"center": [0.6, 0.0], "size": [0.8, 1.1], "height": 0.0},
    "objects": [
        {
            "id": "can1",
            "shape": "cylinder",
            "radius": 0.033,
            "height": 0.101,
            "pose": [0.55, 0.25, 0.0],
        },
        {"id": "box1", "shape": "box", "size": [0.16, 0.06, 0.21], "pose": [0.65, -0.2, 0.6]},
        {"id": "mug1", "preset": "mug", "pose": [0.8, 0.1, 1.0]},
    ],
    "pick": "can1",
    "place_region": {"min": [0.45, 0.05], "max": [0.8, 0.45]},
    "target": [0.62, 0.2, 0.0],
    "camera": {"model": "d455", "position": [1.3, 0.0, 0.75], "look_at": [0.6, 0.1, 0.0]},
}


def _with(path: str, value, base=BASE) -> dict:
    """A copy of ``base`` with the dotted ``path`` (``a.b[1].c``) set, or deleted for ...."""
    d = copy.deepcopy(base)
    parts = path.replace("[", ".[").split(".")
    cur = d
    for p in parts[:-1]:
        cur = cur[int(p[1:-1])] if p.startswith("[") else cur[p]
    last = parts[-1]
    key = int(last[1:-1]) if last.startswith("[") else last
    if value is ...:
        del cur[key]
    else:
        cur[key] = value
    return d


def _field(d) -> str:
    with pytest.raises(InputError) as e:
        scene_from_dict(d)
    assert e.value.message  # a message a person can read
    return e.value.field


def test_valid_scene_parses() -> None:
    s = scene_from_dict(BASE, source="x.yaml")
    assert s.name == "t" and s.object_ids == ("can1", "box1", "mug1")
    assert s.table.center == (0.6, 0.0) and s.table.height == 0.0
    assert s.objects[1].spec.size == (0.16, 0.06, 0.21)
    assert s.objects[2].spec.radius == 0.04  # from the preset
    assert s.objects[1].pose.yaw == pytest.approx(0.6)
    assert s.camera.model == "d455" and s.camera.width is None
    assert s.source == Path("x.yaml")
    task = s.task()
    assert task.pick.point[:2] == (0.55, 0.25)
    assert task.place_region.min == (0.45, 0.05)
    assert task.target.x == pytest.approx(0.62)
    assert scene_from_dict(s.to_dict()) == scene_from_dict(BASE)


@pytest.mark.parametrize(
    ("path", "value", "field"),
    [
        ("name", ..., "name"),
        ("camera", ..., "camera"),
        ("table.size", ..., "table.size"),
        ("objects[0].pose", ..., "objects[0].pose"),
        ("objects[0].id", ..., "objects[0].id"),
        ("colour", "red", "colour"),
        ("table.colour", "red", "table.colour"),
        ("objects[1].colour", "red", "objects[1].colour"),
        ("camera.fov", 60, "camera.fov"),
        ("table.size", [0.8], "table.size"),
        ("table.size", [0.8, -1.0], "table.size[1]"),
        ("table.center", "middle", "table.center"),
        ("table.height", True, "table.height"),
        ("objects", [], "objects"),
        ("objects", {"a": 1}, "objects"),
        ("objects[0]", "can", "objects[0]"),
        ("objects[0].radius", -0.03, "objects[0].radius"),
        ("objects[0].radius", "big", "objects[0].radius"),
        ("objects[1].size", [0.16, 0.0, 0.21], "objects[1].size"),
        ("objects[0].shape", "sphere", "objects[0].shape"),
        ("objects[0].pose", [0.5, 0.2], "objects[0].pose"),
        ("objects[0].pose", [0.5, "a", 0.0], "objects[0].pose[1]"),
        ("objects[1].id", "can1", "objects[1].id"),
        ("objects[0].id", "", "objects[0].id"),
        ("pick", "nope", "pick"),
        ("pick", 3, "pick"),
        ("objects[0].pose", [1.2, 0.0, 0.0], "objects[0].pose"),  # off the table
        ("objects[0].pose", [0.6, 0.54, 0.0], "objects[0].pose"),  # hangs over the edge
        ("objects[0].pose", [0.66, -0.2, 0.0], "objects[1].pose"),  # box1 overlaps can1
        ("place_region.min", [0.9, 0.05], "place_region.min"),  # min >= max
        ("place_region.max", [1.2, 0.45], "place_region"),  # off the table
        ("place_region.max", ..., "place_region.max"),
        ("target", [0.3, 0.2, 0.0], "target"),  # outside the region
        ("target", [0.62, 0.2], "target"),
        ("camera.model", "kinect", "camera.model"),
        ("camera.position", [1.3, 0.0], "camera.position"),
        ("camera.look_at", [1.3, 0.0, 0.75], "camera.look_at"),
        ("camera.width", 0, "camera.width"),
        ("camera.height", 480.5, "camera.height"),
        ("description", 5, "description"),
    ],
)
def test_errors_name_their_field(path: str, value, field: str) -> None:
    assert _field(_with(path, value)) == field


def test_not_a_mapping() -> None:
    assert _field([1, 2]) == "scene"


def test_load_scene_file(tmp_path: Path) -> None:
    import yaml

    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(BASE))
    s = load_scene(p)
    assert s.source == p and s.pick == "can1"


def test_load_scene_missing_file(tmp_path: Path) -> None:
    with pytest.raises(InputError) as e:
        load_scene(tmp_path / "nope.yaml")
    assert e.value.field == "scene" and "does not exist" in e.value.message


def test_load_scene_yaml_syntax_error_gives_line(tmp_path: Path) -> None:
    p = tmp_path / "bad.yaml"
    p.write_text("name: x\ntable: {center: [0.6, 0.0], size: [0.8, 1.1]\nobjects: []\n")
    with pytest.raises(InputError) as e:
        load_scene(p)
    assert e.value.field == "scene"
    assert "line 3" in e.value.message


def test_load_scene_duplicate_key(tmp_path: Path) -> None:
    p = tmp_path / "dup.yaml"
    p.write_text("name: x\nname: y\n")
    with pytest.raises(InputError) as e:
        load_scene(p)
    assert e.value.field == "scene" and "duplicate key 'name'" in e.value.message
    assert "line 2" in e.value.message


def test_load_scene_empty_file(tmp_path: Path) -> None:
    p = tmp_path / "empty.yaml"
    p.write_text("")
    with pytest.raises(InputError) as e:
        load_scene(p)
    assert e.value.field == "scene"


def test_handle_overlap_is_caught() -> None:
    """A can clear of a mug's body but touching its handle (+x, to 0.066 m) is refused."""
    d = _with("objects[2].pose", [0.70, 0.0, 0.0])
    d = _with("objects[0].pose", [0.70 + 0.11, 0.0, 0.0], d)  # 11 mm clear of the handle
    scene_from_dict(d)
    d = _with("objects[0].pose", [0.70 + 0.095, 0.0, 0.0], d)  # body clear, hits the handle
    assert _field(d) == "objects[2].pose"


def test_mesh_object_path_resolves_next_to_the_scene(tmp_path: Path) -> None:
    import trimesh
    import yaml

    d = _with("objects[1]", {"id": "m", "shape": "mesh", "path": "m.stl", "pose": [0.4, 0, 0]})
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(d))
    with pytest.raises(InputError) as e:
        load_scene(p)
    assert e.value.field == "objects[1].path"
    trimesh.creation.box([0.05, 0.05, 0.05]).export(tmp_path / "m.stl")
    assert load_scene(p).objects[1].spec.path == "m.stl"
