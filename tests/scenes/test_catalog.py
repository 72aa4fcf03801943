"""Tests of the scene catalogue (app/scenes/catalog.py) and of the shipped scene files."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from app.errors import InputError
from app.scenes.catalog import DEFAULT_SCENE, SCENES_DIR, list_scenes, resolve_scene
from app.scenes.spec import _polygon_gap, footprint_xy, load_scene

SHIPPED = [e for e in list_scenes() if e.kind == "simulated"]


def test_shipped_scenes_are_listed() -> None:
    names = [e.name for e in SHIPPED]
    assert len(names) >= 6 and names == sorted(names)
    assert DEFAULT_SCENE in names
    assert all(e.path.parent == SCENES_DIR and e.path.suffix == ".yaml" for e in SHIPPED)


@pytest.mark.parametrize("entry", SHIPPED, ids=lambda e: e.name)
def test_shipped_scene_is_valid_and_reachable(entry) -> None:
    spec = load_scene(entry.path)
    assert spec.name == entry.name  # file stem = scene name
    assert 4 <= len(spec.objects) <= 7
    fps = [footprint_xy(o.spec, o.pose) for o in spec.objects]
    for j in range(len(fps)):
        for i in range(j):
            # SAT gap is a lower bound of the distance: every pair at least 3 cm apart.
            assert _polygon_gap(fps[i], fps[j]) >= 0.03 - 1e-9, (spec.objects[i].id, j)
    xy = np.concatenate(fps)
    assert xy[:, 0].min() >= 0.35 and xy[:, 0].max() <= 0.85
    assert np.abs(xy[:, 1]).max() < 0.5
    # The target is a free spot: the pick object placed there clears its neighbours.
    pick = spec.object(spec.pick)
    at_target = footprint_xy(pick.spec, spec.target)
    for o, fp in zip(spec.objects, fps, strict=True):
        if o.id != spec.pick:
            assert _polygon_gap(at_target, fp) > 0.02, o.id


def test_shipped_scenes_use_varied_presets() -> None:
    specs = [load_scene(e.path) for e in SHIPPED]
    assert any(len(s.objects) == 7 for s in specs)
    presets = {o.spec.name for s in specs for o in s.objects}
    assert len(presets) >= 8
    assert len({s.object(s.pick).spec.name for s in specs}) >= 5


def test_resolve_by_name_and_path(tmp_path: Path) -> None:
    e = resolve_scene(DEFAULT_SCENE)
    assert e.name == DEFAULT_SCENE and e.kind == "simulated"
    by_path = resolve_scene(str(e.path))
    assert by_path == e
    copy = tmp_path / "mine.yaml"
    shutil.copy(e.path, copy)
    assert resolve_scene(str(copy)).kind == "simulated"
    assert resolve_scene(str(copy)).name == "mine"


def test_unknown_names_and_traversal_are_refused(tmp_path: Path) -> None:
    with pytest.raises(InputError) as err:
        resolve_scene("no-such-scene")
    assert err.value.field == "scene" and DEFAULT_SCENE in err.value.message
    for bad in ("../../etc/passwd", "..", "../scenes/clutter-5-a", "a/b", "..\\x", ""):
        with pytest.raises(InputError) as err:
            resolve_scene(bad)
        assert err.value.field == "scene"
    # An existing path that is no scene is refused too.
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(InputError):
        resolve_scene(str(tmp_path / "notes.txt"))
    with pytest.raises(InputError):
        resolve_scene(str(tmp_path))  # a folder without camera.json
    # Shipped names only when paths are not allowed (requests from the network).
    with pytest.raises(InputError):
        resolve_scene(str(resolve_scene(DEFAULT_SCENE).path), allow_paths=False)
    assert resolve_scene(DEFAULT_SCENE, allow_paths=False).name == DEFAULT_SCENE


def test_custom_root_lists_yaml_and_capture_folders(tmp_path: Path) -> None:
    shutil.copy(resolve_scene("clutter-4-a").path, tmp_path / "b.yaml")
    cap_dir = tmp_path / "a-recorded"
    cap_dir.mkdir()
    (cap_dir / "camera.json").write_text("{}")
    (tmp_path / "empty-folder").mkdir()
    (tmp_path / "readme.md").write_text("x")
    entries = list_scenes(tmp_path)
    assert [(e.name, e.kind) for e in entries] == [("a-recorded", "recorded"), ("b", "simulated")]
    assert resolve_scene("a-recorded", tmp_path).kind == "recorded"
    assert list_scenes(tmp_path / "missing") == []


def test_the_catalogue_imports_nothing_above_it() -> None:
    """The catalogue names and resolves scenes; rendering one is the pipeline's job, so no
    import (module level or inside a function) reaches up into sim, server, drivers, planning
    or the pipeline."""
    import ast

    import app.scenes.catalog as catalog

    tree = ast.parse(Path(catalog.__file__).read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            imported.add(node.module)
        elif isinstance(node, ast.Import):
            imported.update(a.name for a in node.names)
    above = ("app.sim", "app.server", "app.drivers", "app.pipeline", "app.planning")
    assert not [m for m in imported if m.startswith(above)], sorted(imported)
