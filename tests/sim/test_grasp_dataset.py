"""Grasp dataset generator: candidates from the partial-view cloud, chunked resumable runs."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from app.errors import InputError
from app.objects.library import PRESETS, build_object
from app.planning.grasp_model import grasp_to_matrix
from app.sim.grasp_candidates import (
    CandidateConfig,
    random_camera,
    render_object_cloud,
    rest_poses,
    sample_candidates,
)
from app.sim.grasp_dataset import DatasetConfig, _sample_view, generate_dataset, load_dataset
from app.sim.grasp_trials import REASONS

TINY = DatasetConfig(
    objects=("cracker_box", "tomato_soup_can"),
    heldout_objects=("tomato_soup_can",),
    grasps_per_view=4,
    chunk_trials=4,
)


@pytest.fixture(scope="module")
def cracker_view():
    model = build_object(PRESETS["cracker_box"])
    T = np.eye(4)
    T[:2, 3] = (0.6, 0.05)
    visual = model.visual.copy()
    visual.apply_transform(T)
    rng = np.random.default_rng(0)
    T_cam = random_camera(np.asarray(visual.bounds).mean(axis=0), rng)
    return visual, render_object_cloud(visual, T_cam, rng)


def test_cloud_is_a_partial_view_of_the_object(cracker_view):
    visual, cloud = cracker_view
    assert cloud.shape[1] == 3 and len(cloud) > 200
    lo, hi = np.asarray(visual.bounds)
    assert np.all(cloud >= lo - 0.02) and np.all(cloud <= hi + 0.02)  # depth noise: mm
    # one view sees the top and at most two of the four side faces (a partial view)
    obj = cloud - np.array([0.6, 0.05, 0.0])
    assert obj[:, 2].min() > -0.01
    side = obj[obj[:, 2] < 0.19]  # below the top face's edges
    x, y = side[:, 0], side[:, 1]
    mid_x, mid_y = np.abs(y) < 0.02, np.abs(x) < 0.07  # away from the vertical edges
    faces = [(x > 0.075) & mid_x, (x < -0.075) & mid_x, (y > 0.025) & mid_y, (y < -0.025) & mid_y]
    seen = [int(f.sum()) > 20 for f in faces]
    assert 1 <= sum(seen) <= 2
    assert not (seen[0] and seen[1]) and not (seen[2] and seen[3])


def test_candidates_come_from_the_cloud(cracker_view):
    _, cloud = cracker_view
    c = sample_candidates(cloud, 64, np.random.default_rng(1))
    assert c.T_world_palm.shape == (64, 4, 4) and c.preshape.shape == (64,)
    assert set(np.unique(c.kind)) <= {0, 1}
    assert np.all((c.preshape >= 0.0) & (c.preshape <= np.pi / 2))
    # every aimed-at point is a cloud point; every palm lies near the cloud
    d_aim = np.linalg.norm(c.aim_world[:, None, :] - cloud[None, :, :], axis=2).min(axis=1)
    assert d_aim.max() < 1e-9
    d_palm = np.linalg.norm(c.T_world_palm[:, None, :3, 3] - cloud[None, :, :], axis=2).min(axis=1)
    cfg = CandidateConfig()
    assert d_palm.max() < cfg.standoff[1] + cfg.far_offset[1] + 0.01
    R = c.T_world_palm[:, :3, :3]
    assert np.allclose(R @ np.transpose(R, (0, 2, 1)), np.eye(3), atol=1e-9)
    # the candidates follow the cloud: shifting it on the table shifts them
    shift = np.array([0.2, -0.1, 0.0])
    c2 = sample_candidates(cloud + shift, 64, np.random.default_rng(1))
    assert np.allclose(c2.T_world_palm[:, :3, 3], c.T_world_palm[:, :3, 3] + shift, atol=1e-9)
    assert np.allclose(c2.T_world_palm[:, :3, :3], R, atol=1e-9)


def test_rest_poses_touch_the_table():
    model = build_object(PRESETS["cracker_box"])
    poses = rest_poses("box", model.visual)
    assert len(poses) == 5
    for T in poses:
        z = (np.asarray(model.visual.vertices) @ T[:3, :3].T + T[:3, 3])[:, 2]
        assert abs(z.min()) < 1e-9
    assert len(rest_poses("cylinder", model.visual)) == 1


def test_tiny_run_writes_a_valid_dataset_and_resumes(tmp_path):
    out = tmp_path / "grasps"
    s1 = generate_dataset(out, 8, workers=1, seed=3, config=TINY, progress=False)
    assert s1.n_trials == 8 and s1.chunks_total == 2 and s1.chunks_skipped == 0
    d = load_dataset(out)
    V, T = len(d["view_object"]), len(d["label"])
    assert T == 8 and V == 2
    assert d["voxels"].shape == (V, 32, 32, 32) and d["voxels"].dtype == np.uint8
    assert d["voxels"].reshape(V, -1).sum(axis=1).min() > 10
    assert d["dims"].shape == (V, 3) and d["theta"].shape == (T, 10)
    assert d["T_world_objframe"].shape == (V, 4, 4) and d["T_world_camera"].shape == (V, 4, 4)
    assert set(d["view_object"].tolist()) <= set(TINY.objects)
    assert d["heldout_objects"].tolist() == ["tomato_soup_can"]
    assert np.all((d["view_index"] >= 0) & (d["view_index"] < V))
    assert set(np.unique(d["label"])) <= {0, 1}
    assert np.all((d["reason"] == 0) == (d["label"] == 1))
    assert d["reasons"].tolist() == list(REASONS)
    # the release: run for the trials that held through the carry; a success was let go of
    assert d["release_ran"].dtype == bool and len(d["released"]) == T
    assert np.all(d["released"] <= d["release_ran"])
    assert np.all(d["released"][d["label"] == 1])
    assert np.all(np.isnan(d["release_rise_m"][~d["release_ran"]]))
    # each trial opened the hand as the robot would for that grasp on that view's cloud
    from app.planning.arm import open_flex_for

    for t in range(T):
        v = d["view_index"][t]
        cloud = torch.as_tensor(d["cloud_world"][v, : d["cloud_size"][v]], dtype=torch.float64)
        T_palm = torch.as_tensor(d["T_world_palm"][t : t + 1])
        pre = torch.as_tensor(d["preshape"][t : t + 1])
        assert d["open_flex"][t] == pytest.approx(float(open_flex_for(T_palm, pre, cloud)[0]))
    # theta is the palm pose in the view's object frame
    T_obj_palm = grasp_to_matrix(torch.as_tensor(d["theta"], dtype=torch.float64)).numpy()
    T_world_palm = d["T_world_objframe"][d["view_index"]] @ T_obj_palm
    assert np.allclose(T_world_palm, d["T_world_palm"], atol=1e-4)

    # interrupt: lose the second chunk; a rerun regenerates only it, identically
    chunk0, chunk1 = sorted((out / "chunks").glob("chunk_*.npz"))
    mtime0 = chunk0.stat().st_mtime_ns
    chunk1.unlink()
    s2 = generate_dataset(out, 8, workers=1, seed=3, config=TINY, progress=False)
    assert s2.chunks_skipped == 1 and s2.n_trials == 8
    assert chunk0.stat().st_mtime_ns == mtime0
    d2 = load_dataset(out)
    assert np.array_equal(d2["label"], d["label"])
    assert np.allclose(d2["T_world_palm"], d["T_world_palm"])
    assert np.array_equal(d2["view_object"], d["view_object"])

    # a rerun with other settings must not mix into this folder
    with pytest.raises(InputError):
        generate_dataset(out, 8, workers=1, seed=4, config=TINY, progress=False)


def test_size_jitter_varies_the_objects_and_leaves_older_runs_resumable():
    # at 0 the fingerprint is that of the runs made before the setting existed
    assert "size_jitter" not in TINY.fingerprint()
    varied = DatasetConfig(**{**TINY.__dict__, "size_jitter": 0.2})
    assert varied.fingerprint()["size_jitter"] == 0.2
    with pytest.raises(InputError, match="size_jitter"):
        DatasetConfig(size_jitter=0.5)
    # a varied view is of an object of another size than the preset (the trial gets that
    # object: the view's model is what the hand grasps); a plain view is of the preset
    preset_ext = build_object(PRESETS["cracker_box"]).visual.extents
    for config, same in ((TINY, True), (varied, False)):
        view = _sample_view("cracker_box", config, np.random.default_rng(5))
        ext = view["model"].visual.extents
        assert np.allclose(ext, preset_ext) == same
        if not same:
            assert np.all(np.abs(ext / preset_ext - 1.0) <= 0.2 + 1e-6)
    # a varied run does not resume into a plain run's folder (the resume compares these)
    assert varied.fingerprint() != TINY.fingerprint()


def test_a_random_shape_view_is_of_a_box_or_cylinder_of_its_own_size():
    from app.objects.library import RandomShapes

    config = DatasetConfig(objects=("random_box", "random_cylinder"), heldout_objects=())
    assert "size_jitter" not in config.fingerprint()
    r = RandomShapes()
    ext = []
    for seed in range(3):
        view = _sample_view("random_box", config, np.random.default_rng(seed))
        model = view["model"]
        assert model.shape == "box" and model.name == "random_box"
        assert r.box_side_m[0] <= min(model.spec.size[:2]) <= r.box_side_m[1]
        assert view["cloud"].shape[0] > 10  # the camera sees it
        ext.append(model.visual.extents)
    assert np.ptp(np.array(ext), axis=0).max() > 0.01  # another size each view
    view = _sample_view("random_cylinder", config, np.random.default_rng(0))
    assert view["model"].shape == "cylinder"
    with pytest.raises(InputError) as exc:
        DatasetConfig(objects=("cracker_box", "random_mug"), heldout_objects=())
    assert exc.value.field == "objects" and "random_mug" in exc.value.message


def test_the_open_hand_setting_keeps_straight_runs_resumable():
    # "straight" is what every run made before the setting was: its fingerprint leaves it out
    straight = DatasetConfig(**{**TINY.__dict__, "open_hand": "straight"})
    assert "open_hand" not in straight.fingerprint()
    assert TINY.fingerprint()["open_hand"] == "per_grasp"
    # the per-grasp hand's choice reads the unseen side: its reach is part of what the data is
    from app.planning.arm import OPEN_UNSEEN_DEPTH_M

    assert TINY.fingerprint()["open_unseen_depth_m"] == OPEN_UNSEEN_DEPTH_M > 0.0
    assert "open_unseen_depth_m" not in straight.fingerprint()
    with pytest.raises(InputError) as exc:
        DatasetConfig(open_hand="wide")
    assert exc.value.field == "open_hand"


def test_load_dataset_reports_missing_file(tmp_path):
    with pytest.raises(InputError, match="pnp grasp gen"):
        load_dataset(tmp_path)


def test_guided_trials_are_the_guides_best_grasps_of_the_view(tmp_path):
    import shutil

    from app.pipeline import default_grasp_model_path
    from app.sim.grasp_dataset import GuideConfig, _guide_model, _view_grasps, generate_chunk

    weights = str(default_grasp_model_path())
    guide = GuideConfig(weights, pool=30, prior_samples=20)
    config = DatasetConfig(**{**TINY.__dict__, "guide": guide})
    view = _sample_view("cracker_box", config, np.random.default_rng(2))
    rng = np.random.default_rng(9)
    T, pre, kind, flex, p = _view_grasps(view, 4, rng, config)
    assert T.shape == (4, 4, 4) and len(pre) == len(kind) == len(flex) == len(p) == 4
    # the pool again, from the same draws: the chosen grasps are its 4 best by the guide's F
    rng = np.random.default_rng(9)
    cands = sample_candidates(view["cloud"], 30, rng, config.candidates)
    scorer = _guide_model(weights).for_object(view["cloud"])
    with torch.no_grad():
        th = scorer.theta_from_world(
            torch.as_tensor(cands.T_world_palm), torch.as_tensor(cands.preshape)
        )
        th_p = scorer.sample(20, seed=int(rng.integers(1 << 31))).double()
        pool = scorer.success(torch.cat([th, th_p])).double().numpy()
        again = scorer.success(scorer.theta_from_world(torch.as_tensor(T), torch.as_tensor(pre)))
    assert np.allclose(np.sort(p)[::-1], np.sort(pool)[::-1][:4])
    assert np.allclose(again.double().numpy(), p, atol=1e-5)  # p is the F of what is tried
    assert np.all(np.diff(p) <= 0)

    # the guide is part of what the data is: another model's choices do not resume as these
    assert "guide" not in TINY.fingerprint()
    fp = config.fingerprint()["guide"]
    assert len(fp["sha256"]) == 64 and fp["pool"] == 30
    other = tmp_path / "other.pt"
    shutil.copy(weights, other)
    with open(other, "ab") as f:
        f.write(b"\0")
    other_config = DatasetConfig(**{**TINY.__dict__, "guide": GuideConfig(str(other), 30, 20)})
    assert other_config.fingerprint()["guide"]["sha256"] != fp["sha256"]
    with pytest.raises(InputError, match=r"guide\.pool"):
        GuideConfig(weights, pool=0)

    # a guided chunk stores the guide's F of every trial
    chunk = generate_chunk(0, 4, 3, config)
    assert len(chunk["p_grasp"]) == len(chunk["label"]) == 4
    assert np.all((chunk["p_grasp"] > 0.0) & (chunk["p_grasp"] < 1.0))


def test_a_guide_that_clears_the_table_ranks_only_what_the_planner_allows():
    from app.pipeline import default_grasp_model_path
    from app.robot.model import HAND_DRIVES
    from app.sim.grasp_dataset import GuideConfig, _view_grasps, clear_of_table

    down = np.eye(4)
    down[:3, :3] = [[1, 0, 0], [0, -1, 0], [0, 0, -1]]  # palm approach pointing down
    T = np.stack([down.copy() for _ in range(3)])
    T[:, :3, 3] = [[0.6, 0.0, 0.30], [0.6, 0.0, 0.02], [0.6, 0.0, 0.30]]
    flex = [HAND_DRIVES.proximal_open] * 3
    # high above the table: clear; its fingertips in the table: not; on a table 0.3 m up: not
    assert clear_of_table(T, np.zeros(3), flex, 0.0).tolist() == [True, False, True]
    assert not clear_of_table(T[:1], np.zeros(1), flex[:1], 0.3)[0]

    guide = GuideConfig(str(default_grasp_model_path()), pool=40, clear_table=True)
    config = DatasetConfig(objects=("duplo_2x4",), heldout_objects=(), guide=guide)
    assert config.fingerprint()["guide"]["clear_table"] is True
    view = _sample_view("duplo_2x4", config, np.random.default_rng(4))
    chosen = _view_grasps(view, 4, np.random.default_rng(1), config)
    T_c, pre, _, flex_c, _ = chosen
    assert clear_of_table(T_c, pre, flex_c, config.trial.table_height).all()
