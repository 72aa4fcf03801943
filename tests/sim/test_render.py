"""Tests of scene rendering (app/sim/render.py) over the shipped scenes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from app.scenes.capture_io import read_capture, write_capture
from app.scenes.catalog import list_scenes
from app.scenes.spec import load_scene
from app.sim.render import render_scene, render_scene_full

SHIPPED = [e for e in list_scenes() if e.kind == "simulated"]


def test_render_is_deterministic_for_a_seed() -> None:
    spec = load_scene(next(e.path for e in SHIPPED if e.name == "clutter-4-a"))
    a = render_scene(spec, seed=7)
    b = render_scene(spec, seed=7)
    c = render_scene(spec, seed=8)
    assert np.array_equal(a.depth, b.depth)
    assert np.array_equal(a.color, b.color)
    assert np.array_equal(a.labels, b.labels)
    assert a.truth == b.truth
    assert not np.array_equal(a.depth, c.depth)
    assert np.array_equal(a.labels, c.labels)  # same settled scene, only the noise differs


@pytest.mark.parametrize("entry", SHIPPED, ids=lambda e: e.name)
def test_shipped_scene_renders_settled_and_every_object_visible(entry) -> None:
    spec = load_scene(entry.path)
    r = render_scene_full(spec, seed=0)
    cap = r.capture
    assert r.settle.ok, (r.settle.fell_off, r.settle.toppled)
    assert max(o.displacement_m for o in r.settle.objects) < 0.01

    K = cap.intrinsics
    assert (K.width, K.height, K.depth_scale) == (848, 480, 0.001)
    assert cap.depth.shape == cap.labels.shape == (480, 848)
    assert cap.depth.dtype == np.uint16 and cap.color.shape == (480, 848, 3)
    assert cap.name == spec.name

    truth = cap.truth
    assert [o["id"] for o in truth["objects"]] == list(spec.object_ids)
    for i, (obj, t) in enumerate(zip(spec.objects, truth["objects"], strict=True)):
        assert t["index"] == i + 1 and t["shape"] == obj.spec.shape
        T = np.array(t["T_world_obj"])
        assert T.shape == (4, 4)
        assert np.allclose(T[:2, 3], [obj.pose.x, obj.pose.y], atol=0.01)
        assert T[2, 3] == pytest.approx(spec.table.height, abs=0.003)
        # Visible: enough labelled pixels with valid depth for perception to find it.
        seen = int(((cap.labels == t["index"]) & (cap.depth > 0)).sum())
        assert seen >= 100, f"{obj.id} has only {seen} valid labelled pixels"

    # The pick mask is the pick object's labelled pixels; the task is the scene's.
    mask = cap.task.pick.mask
    assert mask.dtype == bool and mask.any()
    assert np.array_equal(mask, cap.labels == truth["pick_index"])
    assert truth["objects"][truth["pick_index"] - 1]["id"] == spec.pick
    assert cap.task.place_region == spec.place_region and cap.task.target == spec.target

    # Valid depth pixels of the pick object back-project near the object's settled position.
    v, u = np.nonzero(mask & (cap.depth > 0))
    z = cap.depth[v, u] * K.depth_scale
    p_cam = np.stack([(u - K.cx) / K.fx * z, (v - K.cy) / K.fy * z, z], axis=1)
    p_world = p_cam @ cap.T_world_camera[:3, :3].T + cap.T_world_camera[:3, 3]
    T_pick = np.array(truth["objects"][truth["pick_index"] - 1]["T_world_obj"])
    assert np.linalg.norm(np.median(p_world[:, :2], axis=0) - T_pick[:2, 3]) < 0.06


def test_render_round_trips_through_a_capture_folder(tmp_path: Path) -> None:
    spec = load_scene(next(e.path for e in SHIPPED if e.name == "clutter-4-a"))
    cap = render_scene(spec, seed=1)
    back = read_capture(write_capture(cap, tmp_path / "c"))
    assert np.array_equal(back.depth, cap.depth)
    assert np.allclose(back.T_world_camera, cap.T_world_camera)
    assert np.array_equal(back.task.pick.mask, cap.task.pick.mask)
    assert back.truth["objects"][0]["id"] == spec.objects[0].id


def test_scene_camera_size_overrides_the_default() -> None:
    import dataclasses

    spec = load_scene(next(e.path for e in SHIPPED if e.name == "clutter-4-a"))
    cam = dataclasses.replace(spec.camera, width=424, height=240)
    cap = render_scene(dataclasses.replace(spec, camera=cam), seed=0)
    assert cap.depth.shape == (240, 424)
    K = cap.intrinsics
    assert K.fx == pytest.approx(212.0) and K.cx == pytest.approx(211.5)
    assert all(((cap.labels == i + 1) & (cap.depth > 0)).sum() > 20 for i in range(4))
