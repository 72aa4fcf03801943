"""Tests of app.pipeline: scene -> planning inputs, grasp model loading, capture digest."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from app.errors import InputError, PnpError
from app.pipeline import (
    capture_digest,
    default_grasp_model_path,
    load_capture,
    load_grasp_model,
    load_planning_inputs,
    pick_id,
    plan_scene,
)
from app.planning.grasp_model import GraspModel
from app.planning.optim import ALConfig, LBFGSConfig
from app.planning.planner import JointPlanner, PlannerConfig, PlanRequest
from app.scenes.catalog import resolve_scene


@pytest.fixture(scope="module")
def inputs():
    return load_planning_inputs("bricks-5-a", seed=0)


def test_inputs_of_a_simulated_scene(inputs):
    assert inputs.entry.name == "bricks-5-a" and inputs.entry.kind == "simulated"
    assert inputs.spec is not None and inputs.spec.name == "bricks-5-a"
    assert pick_id(inputs) == inputs.spec.pick
    scene = inputs.planning_scene
    assert scene.sdf is not None and scene.Z_O.shape[1] == 3 and len(scene.Z_O) >= 10
    assert scene.place_region == inputs.task.place_region
    assert abs(scene.table_height - inputs.spec.table.height) < 0.01
    # The pick cloud sits where the scene file puts the pick object.
    pose = inputs.spec.object(inputs.spec.pick).pose
    assert np.linalg.norm(scene.Z_O.mean(0)[:2] - np.array([pose.x, pose.y])) < 0.05


def test_capture_digest_is_stable_and_sensitive(inputs):
    cap = inputs.capture
    d = capture_digest(cap)
    assert len(d) == 64 and d == capture_digest(cap)
    depth = cap.depth.copy()
    depth[10, 10] += 1
    from dataclasses import replace

    assert capture_digest(replace(cap, depth=depth)) != d
    T = cap.T_world_camera.copy()
    T[0, 3] += 1e-6
    assert capture_digest(replace(cap, T_world_camera=T)) != d


def test_plan_scene_runs_the_planner(inputs):
    torch.manual_seed(0)
    quick = PlannerConfig(
        n_starts=4,
        n_grasp_samples=128,
        al=ALConfig(outer_iterations=1, inner=LBFGSConfig(max_iterations=3)),
    )
    planner = JointPlanner(GraspModel(), quick)
    req = PlanRequest(inputs.task.target, 1.0, "joint")
    result = plan_scene(inputs, req, planner)
    assert result.method == "joint" and result.n_starts == 4
    assert result.target == inputs.task.target


def test_missing_weights_name_the_path_and_the_command(tmp_path):
    assert default_grasp_model_path().name == "grasp_model.pt"
    assert default_grasp_model_path().parent.name == "weights"
    missing = tmp_path / "none.pt"
    with pytest.raises(PnpError, match="pnp grasp train") as e:
        load_grasp_model(missing)
    assert str(missing) in str(e.value)


def test_saved_weights_load(tmp_path):
    path = tmp_path / "m.pt"
    GraspModel().save(path)
    assert isinstance(load_grasp_model(path), GraspModel)


def test_unknown_scene_is_an_input_error():
    with pytest.raises(InputError) as e:
        load_planning_inputs("no-such-scene")
    assert e.value.field == "scene"


def test_load_capture_renders_and_reads(tmp_path: Path) -> None:
    from app.scenes.capture_io import write_capture

    cap = load_capture(resolve_scene("clutter-4-a"), seed=2)
    assert cap.depth.shape == (480, 848) and cap.task is not None and cap.truth is not None
    write_capture(cap, tmp_path / "rec")
    entry = resolve_scene("rec", tmp_path)
    assert entry.kind == "recorded"
    back = load_capture(entry)
    assert np.array_equal(back.depth, cap.depth)
