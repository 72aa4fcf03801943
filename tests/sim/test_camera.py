"""Tests of the simulated D455 (app/sim/camera.py)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from app.errors import InputError
from app.sim.camera import D455Config, SceneMesh, look_at, render_depth


def _wall(z: float) -> SceneMesh:
    """A 6 m square wall facing the camera at depth ``z`` (camera at the origin, looking +z)."""
    wall = trimesh.creation.box([6.0, 6.0, 0.01])
    wall.apply_translation([0.0, 0.0, z + 0.005])
    return SceneMesh(wall, label=1)


@pytest.mark.parametrize("z", [1.0, 2.0])
def test_flat_wall_noise_matches_model(z: float) -> None:
    cfg = D455Config()
    frame = render_depth([_wall(z)], np.eye(4), cfg, np.random.default_rng(1))
    d = frame.depth.astype(np.float64) * cfg.depth_scale
    valid = d > 0
    assert valid.mean() > 0.9
    err = d[valid] - z
    rms = float(np.sqrt(np.mean(err**2)))
    model = float(cfg.depth_rms_m(z))
    assert model == pytest.approx(0.002 * z**2, rel=0.05)  # ~2 mm at 1 m, ~8 mm at 2 m
    assert rms == pytest.approx(model, rel=0.3)
    assert abs(float(np.mean(err))) < 0.3 * model


def test_left_band_is_invalid() -> None:
    cfg = D455Config(dropout_fraction=0.0)
    frame = render_depth([_wall(1.0)], np.eye(4), cfg, np.random.default_rng(0))
    band = cfg.intrinsics().fx * cfg.baseline_m / 1.0  # ~40 px at 1 m
    cols_valid = np.flatnonzero((frame.depth > 0).any(axis=0))
    assert cols_valid.min() == pytest.approx(band, abs=1.5)
    assert (frame.depth[:, : int(band) - 1] == 0).all()


def test_depth_edges_are_dropped() -> None:
    cfg = D455Config(dropout_fraction=0.0, stereo_shadow=False)
    box = trimesh.creation.box([0.3, 0.3, 0.3])
    box.apply_translation([0.0, 0.0, 1.0])  # front face at z = 0.85, wall at 2 m
    frame = render_depth([_wall(2.0), SceneMesh(box, label=2)], np.eye(4), cfg)
    lab = frame.labels
    assert (lab == 2).sum() > 1000
    # Pixels on either side of the box silhouette are dropped; the interiors are kept.
    row = lab[240]
    cols = np.flatnonzero(row == 2)
    left, right = cols.min(), cols.max()
    for c in (left - 1, left, right, right + 1):
        assert frame.depth[240, c] == 0
    assert frame.depth[240, (left + right) // 2] > 0
    assert frame.depth[240, right + 10] > 0
    # Without the edge filter these pixels are measured.
    frame2 = render_depth(
        [_wall(2.0), SceneMesh(box, label=2)], np.eye(4), D455Config(edge_window_px=1)
    )
    assert frame2.depth[240, right] > 0


def test_stereo_shadow_invalidates_hidden_wall() -> None:
    box = trimesh.creation.box([0.3, 0.3, 0.3])
    box.apply_translation([0.0, 0.0, 1.0])
    meshes = [_wall(2.0), SceneMesh(box, label=2)]
    on = render_depth(meshes, np.eye(4), D455Config(dropout_fraction=0.0))
    off = render_depth(meshes, np.eye(4), D455Config(dropout_fraction=0.0, stereo_shadow=False))
    # The right imager sits at +x: a band of wall left of the box (~27 px at 2 m) is hidden
    # from it, the wall right of the box is not.
    row = on.labels[240]
    cols = np.flatnonzero(row == 2)
    left, right = cols.min(), cols.max()
    assert (on.depth[240, left - 20 : left - 5] == 0).all()
    assert (off.depth[240, left - 20 : left - 5] > 0).all()
    assert (on.depth[240, left - 40 : left - 32] > 0).all()
    assert (on.depth[240, right + 5 : right + 15] > 0).all()


def test_render_is_deterministic_for_a_seed() -> None:
    a = render_depth([_wall(1.5)], np.eye(4), D455Config(seed=3))
    b = render_depth([_wall(1.5)], np.eye(4), D455Config(seed=3))
    c = render_depth([_wall(1.5)], np.eye(4), D455Config(seed=4))
    assert np.array_equal(a.depth, b.depth) and np.array_equal(a.color, b.color)
    assert not np.array_equal(a.depth, c.depth)
    assert a.depth.dtype == np.uint16 and a.labels.dtype == np.uint16
    assert a.color.shape == (480, 848, 3) and a.color.dtype == np.uint8


def test_look_at_frame() -> None:
    T = look_at([1.3, 0.0, 0.75], [0.6, 0.0, 0.0])
    R = T[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    fwd = np.array([-0.7, 0.0, -0.75]) / np.linalg.norm([-0.7, 0.0, -0.75])
    assert np.allclose(R[:, 2], fwd)
    assert R[2, 1] < 0  # image y points down in the world
    assert np.allclose(R[:, 0], [0.0, 1.0, 0.0])  # looking along -x, right is +y
    assert np.allclose(T[:3, 3], [1.3, 0.0, 0.75])
    with pytest.raises(InputError) as e:
        look_at([0.0, 0.0, 1.0], [0.0, 0.0, 0.0])
    assert e.value.field == "camera.look_at"


def test_table_scene_pixels_project_back() -> None:
    """A can's labelled depth pixels back-project onto the can's surface in the world."""
    T = look_at([1.3, 0.0, 0.75], [0.6, 0.0, 0.0])
    table = trimesh.creation.box([0.8, 1.1, 0.05])
    table.apply_translation([0.6, 0.0, -0.025])
    can = trimesh.creation.cylinder(radius=0.033, height=0.1)
    can.apply_translation([0.6, 0.0, 0.05])
    cfg = D455Config()
    f = render_depth([SceneMesh(table), SceneMesh(can, label=5, color=(0.8, 0.1, 0.1))], T, cfg)
    K = cfg.intrinsics()
    v, u = np.nonzero((f.labels == 5) & (f.depth > 0))
    assert u.size > 500
    z = f.depth[v, u] * cfg.depth_scale
    p_cam = np.stack([(u - K.cx) / K.fx * z, (v - K.cy) / K.fy * z, z], axis=1)
    p_world = p_cam @ T[:3, :3].T + T[:3, 3]
    r = np.linalg.norm(p_world[:, :2] - [0.6, 0.0], axis=1)
    assert np.median(np.abs(r - 0.033)) < 0.004
    assert p_world[:, 2].min() > -0.01 and p_world[:, 2].max() < 0.11
    # The can is red, the table is not.
    assert f.color[v, u, 0].mean() > 2 * f.color[v, u, 1].mean()
