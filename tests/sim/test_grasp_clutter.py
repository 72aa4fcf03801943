"""Grasp trials in clutter (``app.sim.grasp_clutter`` and the cluttered views of the dataset):
neighbours a gap away, hiding the object from the camera, candidates clear of what is seen."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from app.errors import InputError
from app.objects.library import PRESETS, build_object
from app.sim.grasp_candidates import render_view_clouds
from app.sim.grasp_clutter import ClutterConfig, clear_of_points, footprint, place_neighbours
from app.sim.grasp_dataset import DatasetConfig, _sample_view, generate_chunk

CLUTTERED = DatasetConfig(
    objects=("cracker_box", "mug", "gelatin_box"),
    heldout_objects=("gelatin_box",),
    grasps_per_view=4,
    chunk_trials=4,
    clutter=ClutterConfig(share=1.0),
)


def _posed(name: str, x: float, y: float) -> trimesh.Trimesh:
    m = build_object(PRESETS[name]).visual.copy()
    m.apply_translation((x, y, 0.0))
    return m


def _footprint_gap(a: trimesh.Trimesh, b: trimesh.Trimesh) -> float:
    """Least horizontal distance between two posed meshes' surfaces (sampled densely)."""
    pa = a.sample(4000, seed=0)[:, :2]
    pb = b.sample(4000, seed=1)[:, :2]
    return float(cKDTree(pa).query(pb)[0].min())


def test_neighbours_stand_a_sampled_gap_from_the_object_and_apart_from_each_other():
    pick = _posed("cracker_box", 0.6, 0.0)
    config = ClutterConfig(share=1.0, gap_m=(0.03, 0.05))
    rng = np.random.default_rng(0)
    cands = []
    for name in ("mug", "mustard_bottle", "duplo_2x4"):
        model = build_object(PRESETS[name])
        cands.append((name, model, np.eye(4), (0.8, 0.7)))
    placed = place_neighbours(footprint(pick), cands, rng, config)
    assert 1 <= len(placed) <= 3
    meshes = []
    for n in placed:
        m = n.model.visual.copy()
        m.apply_transform(n.T_world_obj)
        meshes.append(m)
        # at least the least gap from the object (sampled surfaces: a little slack), and not
        # far beyond the most (the gap is measured along the direction it was placed in)
        gap = _footprint_gap(pick, m)
        assert 0.03 - 0.003 <= gap <= 0.05 + 0.03
        assert abs(n.T_world_obj[2, 3]) < 1e-9  # on the table, as it was given
    for i in range(len(meshes)):
        for j in range(i + 1, len(meshes)):
            assert _footprint_gap(meshes[i], meshes[j]) > 0.0


def test_a_neighbour_in_front_of_the_camera_hides_the_object():
    box = _posed("cracker_box", 0.6, 0.0)
    # a tall neighbour straight between the camera (on -x, low) and the box
    wall = trimesh.creation.box((0.04, 0.3, 0.4))
    wall.apply_translation((0.45, 0.0, 0.2))
    T_cam = np.eye(4)
    from app.sim.camera import look_at

    T_cam = look_at((0.0, 0.0, 0.35), (0.6, 0.0, 0.1))
    alone, none = render_view_clouds(box, T_cam, np.random.default_rng(0))
    assert len(none) == 0 and len(alone) > 200
    far = trimesh.creation.box((0.04, 0.04, 0.4))
    far.apply_translation((0.6, 0.4, 0.2))  # beside, not in front
    beside, far_pts = render_view_clouds(box, T_cam, np.random.default_rng(0), others_world=[far])
    assert len(far_pts) > 0 and abs(len(beside) - len(alone)) < 0.1 * len(alone)
    from app.errors import PerceptionError

    with pytest.raises(PerceptionError):
        render_view_clouds(box, T_cam, np.random.default_rng(0), others_world=[wall])
    # the neighbour's points are its own: on the wall, not on the box
    _, wall_pts = render_view_clouds(
        box,
        look_at((0.6, -0.9, 0.5), (0.6, 0.0, 0.1)),
        np.random.default_rng(0),
        others_world=[wall],
    )
    assert len(wall_pts) > 100 and np.all(np.abs(wall_pts[:, 0] - 0.45) < 0.03)


def test_a_candidate_whose_open_hand_sweeps_through_a_seen_point_is_not_clear():
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # palm facing down
    T[:3, 3] = (0.6, 0.0, 0.20)
    Ts = np.stack([T, T])
    config = ClutterConfig(share=1.0)
    # a point right under the palm, 5 cm above the grasp pose's palm: inside the approach's sweep
    inside = np.array([[0.6, 0.0, 0.25]])
    far = np.array([[0.9, 0.4, 0.05]])
    pre = np.array([0.0, 0.0])
    assert clear_of_points(Ts, pre, [0.0, 0.0], far, 0.10, config).all()
    assert not clear_of_points(Ts, pre, [0.0, 0.0], inside, 0.10, config).any()
    assert clear_of_points(Ts, pre, [0.0, 0.0], np.zeros((0, 3)), 0.10, config).all()
    # only the approach counts: a point 10 cm behind the pre-grasp palm (its back reaches 5) is
    # clear
    behind = np.array([[0.6, 0.0, 0.20 + 0.10 + 0.10]])
    assert clear_of_points(Ts[:1], pre[:1], [0.0], behind, 0.10, config).all()


def test_a_cluttered_view_has_neighbours_that_hide_and_its_trials_take_them():
    view = _sample_view("cracker_box", CLUTTERED, np.random.default_rng(2))
    assert view is not None and 1 <= len(view["neighbours"]) <= 3
    # neighbours are never held-out types (those stay out of training entirely)
    assert all(n.name in ("cracker_box", "mug") for n in view["neighbours"])
    chunk = generate_chunk(0, 8, 3, CLUTTERED)
    assert len(chunk["label"]) == 8
    assert np.all(chunk["view_neighbours"] >= 1)
    # alone (share 0) every view has none
    plain = generate_chunk(
        0, 4, 3, DatasetConfig(**{**CLUTTERED.__dict__, "clutter": ClutterConfig()})
    )
    assert np.all(plain["view_neighbours"] == 0)


def test_the_clutter_setting_keeps_runs_made_alone_resumable():
    assert "clutter" not in DatasetConfig().fingerprint()
    assert CLUTTERED.fingerprint()["clutter"]["share"] == 1.0
    with pytest.raises(InputError) as exc:
        ClutterConfig(share=1.5)
    assert exc.value.field == "clutter.share"
    with pytest.raises(InputError) as exc:
        ClutterConfig(neighbours=(3, 1))
    assert exc.value.field == "clutter.neighbours"
