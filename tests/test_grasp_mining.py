"""The planner's own grasps, tried (``app.grasp_mining``): distinct starts, one chunk per scene,
the perceived cloud as the view, resumable, trainable beside the sampled trials."""

from __future__ import annotations

import json

import numpy as np
import pytest

from app.errors import InputError
from app.grasp_mining import MiningConfig, distinct_starts, mine
from app.pipeline import default_grasp_model_path
from app.sim.grasp_dataset import concat_datasets, load_dataset
from app.sim.grasp_trials import REASONS


def _palm(x: float, yaw: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:2, :2] = [[c, -s], [s, c]]
    T[0, 3] = x
    return T


def test_distinct_starts_keep_the_best_of_each_grasp_and_skip_infeasible_ones():
    T = np.stack([_palm(0.0), _palm(0.002), _palm(0.05), _palm(0.0, 0.5), _palm(0.3)])
    preshape = np.array([0.0, 0.0, 0.0, 0.0, 0.0])
    score = np.array([0.5, 0.9, 0.4, 0.3, 0.95])
    feasible = np.array([True, True, True, True, False])
    chosen = distinct_starts(T, preshape, score, feasible, 8, 0.01, 10.0, 0.1)
    # 4 is infeasible; 0 is 2 mm from the better 1 (the same grasp); 2 is 5 cm away; 3 is
    # turned 29 deg
    assert chosen == [1, 2, 3]
    assert distinct_starts(T, preshape, score, feasible, 2, 0.01, 10.0, 0.1) == [1, 2]
    # the same palm with another preshape is another grasp
    preshape[0] = 0.5
    assert distinct_starts(T, preshape, score, feasible, 8, 0.01, 10.0, 0.1) == [1, 0, 2, 3]


@pytest.fixture(scope="module")
def mined(tmp_path_factory):
    out = tmp_path_factory.mktemp("mine")
    config = MiningConfig(scenes=2, seed=1, grasps_per_scene=3, workers=1)
    summary = mine(out, default_grasp_model_path(), config)
    return out, config, summary


def test_mining_tries_the_planners_grasps_on_the_perceived_view(mined):
    out, config, summary = mined
    data = load_dataset(out)
    assert summary.scenes == 2 and summary.trials == len(data["label"]) > 0
    assert len(list((out / "chunks").glob("chunk_*.npz"))) == 2
    # one view per planned scene: the perceived pick cloud, its object a library preset
    assert len(data["view_object"]) == summary.scenes - summary.skipped
    assert np.all(data["cloud_size"] > 50)
    # at most grasps_per_scene trials per view, each with the planner's F and a trial outcome
    assert np.bincount(data["view_index"]).max() <= config.grasps_per_scene
    assert np.all((data["p_grasp"] > 0) & (data["p_grasp"] <= 1))
    assert set(data["reason"].tolist()) <= set(range(len(REASONS)))
    np.testing.assert_array_equal(data["label"] == 1, data["reason"] == 0)
    assert np.all(data["released"][data["label"] == 1]) and len(data["release_ran"]) == len(
        data["label"]
    )
    # the view's cloud lies on the object at its true pose (within a few cm: it is its cloud)
    v = 0
    pts = data["cloud_world"][v, : data["cloud_size"][v]]
    assert np.linalg.norm(pts.mean(axis=0)[:2] - data["T_world_obj"][v, :2, 3]) < 0.06
    assert summary.successes == int(data["label"].sum())
    # each trial opened the hand as the plan's start would (straight or spread)
    from app.robot.model import HAND_DRIVES

    f = data["open_flex"]
    assert len(f) == len(data["label"])
    assert np.all(
        np.isclose(f, HAND_DRIVES.proximal_open) | np.isclose(f, HAND_DRIVES.proximal_spread)
    )


def test_a_mining_run_resumes_and_refuses_other_settings(mined):
    out, config, summary = mined
    chunks = sorted((out / "chunks").glob("chunk_*.npz"))
    stamps = [c.stat().st_mtime_ns for c in chunks]
    again = mine(out, default_grasp_model_path(), config)
    assert again.trials == summary.trials
    assert [c.stat().st_mtime_ns for c in chunks] == stamps  # nothing planned twice
    with pytest.raises(InputError) as e:
        mine(out, default_grasp_model_path(), MiningConfig(scenes=2, seed=2, workers=1))
    assert e.value.field == "out"
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["config"]["seed"] == 1
    with pytest.raises(InputError) as e:
        mine(out, out / "missing.pt", config)
    assert e.value.field == "weights"


def test_mined_trials_concatenate_with_another_dataset(mined):
    out, _, _ = mined
    a = load_dataset(out)
    both = concat_datasets([a, a])
    n_v, n_t = len(a["view_object"]), len(a["label"])
    assert len(both["view_object"]) == 2 * n_v and len(both["label"]) == 2 * n_t
    np.testing.assert_array_equal(both["view_index"][n_t:], a["view_index"] + n_v)
    np.testing.assert_array_equal(both["voxels"][n_v:], a["voxels"])
    # an array only one side has is dropped, not misaligned
    b = {k: v for k, v in a.items() if k != "p_grasp"}
    assert "p_grasp" not in concat_datasets([a, b])
    # a type one dataset holds out may not be another's training data
    trained = str(a["view_object"][0])
    c = {**a, "heldout_objects": np.array([trained])}
    with pytest.raises(InputError) as e:
        concat_datasets([a, c])
    assert e.value.field == "data" and trained in e.value.message
    # a dataset without the held-out types (random shapes, say) that holds out none joins
    # one that holds some out: together they hold out those
    held = a["heldout_objects"].tolist()
    assert held and not set(held) & set(a["view_object"].tolist())
    none_out = {**a, "heldout_objects": np.array([])}
    assert concat_datasets([none_out, a])["heldout_objects"].tolist() == held
    # older data has fewer reason codes (a prefix): the merged list is the newer one
    old = {**a, "reasons": a["reasons"][:-1]}
    assert concat_datasets([old, a])["reasons"].tolist() == a["reasons"].tolist()
    bad = {**a, "reasons": a["reasons"][::-1]}
    with pytest.raises(InputError):
        concat_datasets([a, bad])


def test_scenes_whose_pick_is_held_out_are_skipped(tmp_path):
    from app.objects.library import PRESETS

    config = MiningConfig(scenes=1, seed=1, workers=1, heldout_objects=tuple(PRESETS))
    summary = mine(tmp_path, default_grasp_model_path(), config)
    assert summary.scenes == 1 and summary.skipped == 1 and summary.trials == 0
    data = load_dataset(tmp_path)
    assert len(data["view_object"]) == 0 and len(data["label"]) == 0


def test_the_open_hand_setting_keeps_straight_mining_runs_resumable():
    assert "open_hand" not in MiningConfig(open_hand="straight").fingerprint()
    assert MiningConfig().fingerprint()["open_hand"] == "per_grasp"
    with pytest.raises(InputError) as exc:
        MiningConfig(open_hand="wide").validate()
    assert exc.value.field == "open_hand"


def test_mining_in_the_scene_tries_each_grasp_with_the_other_objects_on_the_table(tmp_path):
    import yaml

    config = MiningConfig(scenes=1, seed=1, grasps_per_scene=2, workers=1, in_scene=True)
    summary = mine(tmp_path, default_grasp_model_path(), config)
    data = load_dataset(tmp_path)
    assert summary.trials == len(data["label"]) > 0
    scene = yaml.safe_load(next((tmp_path / "scenes").glob("*.yaml")).read_text())
    # every object of the scene but the pick stood on the table in the trials
    assert data["view_neighbours"].tolist() == [len(scene["objects"]) - 1]
    # alone is what the runs before the setting were: their fingerprint leaves it out
    assert "in_scene" not in MiningConfig().fingerprint()
    assert config.fingerprint()["in_scene"] is True
