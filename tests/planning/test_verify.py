"""Tests of app.planning.verify: planner results on shipped scenes pass; perturbed plans fail."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from app.pipeline import load_planning_inputs
from app.planning.arm import ArmKinematics, IKConfig, solve_ik
from app.planning.grasp_model import GraspModel
from app.planning.planner import JointPlanner, PlannerConfig, PlanRequest
from app.planning.verify import verify_plan

# Every object point in the planner's clearance term, so that its constraint is the same as the
# verifier's (which always checks the whole cloud).
CONFIG = PlannerConfig(n_starts=8, n_object_points=4096)


def _plan(scene_name: str):
    inputs = load_planning_inputs(scene_name)
    torch.manual_seed(0)  # the untrained model's weights: enough for the constraints
    planner = JointPlanner(GraspModel(), CONFIG)
    req = PlanRequest(inputs.task.target, 1.0, "joint")
    return inputs.planning_scene, planner.plan(inputs.planning_scene, req)


@pytest.fixture(scope="module")
def plans():
    return {name: _plan(name) for name in ("bricks-5-a", "clutter-4-a")}


def test_feasible_plans_of_shipped_scenes_pass_every_check(plans):
    n_feasible = 0
    for name, (scene, result) in plans.items():
        report = verify_plan(result, scene, CONFIG)
        assert set(report.checks) >= set(result.violations), name
        if result.feasible:
            n_feasible += 1
            assert report.ok, (name, {k: report.checks[k] for k in report.failed})
            assert np.allclose(report.x_p[:2], result.place.x_p[:2], atol=1e-6)
        else:
            assert not report.ok, name
    assert n_feasible >= 1


def _moved(result, dxy: np.ndarray, required: bool = True):
    """The plan with its placement translated by ``dxy`` (consistent: IK, palm, T_move, x_p);
    None when out of reach and not ``required``."""
    arm = ArmKinematics()
    T_shift = np.eye(4)
    T_shift[:2, 3] = dxy
    T_p = T_shift @ result.place.T_world_palm
    ik = solve_ik(
        arm,
        torch.as_tensor(T_p)[None],
        q_seed=torch.as_tensor(result.place.q)[None],
        config=IKConfig(iterations=200, restarts=8, limit_fraction=0.9),
    )
    if not bool(ik.success[0]) and not required:
        return None
    assert bool(ik.success[0]), "the shifted placement is out of reach: choose another shift"
    q_p = ik.q[0].numpy()
    T_p = arm.fk_palm(ik.q)[0].numpy()
    x_p = result.place.x_p.copy()
    x_p[:2] += dxy
    place = replace(result.place, q=q_p, T_world_palm=T_p, x_p=x_p)
    return replace(result, place=place, T_move=T_p @ np.linalg.inv(result.grasp.T_world_palm))


def _feasible(plans):
    for scene, result in plans.values():
        if result.feasible:
            return scene, result
    pytest.skip("no feasible plan to perturb")


def test_a_placement_outside_the_region_fails_place_region(plans):
    scene, result = _feasible(plans)
    reg = scene.place_region
    x, y = result.place.x_p[:2]
    # 4 cm beyond one of the region's edges (the first the arm reaches).
    shifts = [
        (reg.min[0] - 0.04 - x, 0.0),
        (0.0, reg.min[1] - 0.04 - y),
        (0.0, reg.max[1] + 0.04 - y),
        (reg.max[0] + 0.04 - x, 0.0),
    ]
    moved = next(
        m for d in shifts if (m := _moved(result, np.array(d), required=False)) is not None
    )
    report = verify_plan(moved, scene, CONFIG)
    assert "place_region" in report.failed
    assert report.checks["place_region"].value == pytest.approx(-0.04, abs=2e-3)
    assert report.checks["place_pose"].ok and report.checks["x_p"].ok


def test_a_placement_onto_another_object_fails_object_clearance(plans):
    scene, result = _feasible(plans)
    # The environment points nearest to the placement, above the table: put the object on the
    # nearest one the arm reaches.
    Z_E = scene.Z_E[scene.Z_E[:, 2] > scene.table_height + 0.03]
    order = np.argsort(np.linalg.norm(Z_E[:, :2] - result.place.x_p[:2], axis=1))
    moved = None
    for k in order[::25][:40]:
        moved = _moved(result, Z_E[k, :2] - result.place.x_p[:2], required=False)
        if moved is not None:
            break
    assert moved is not None, "no environment object within reach of the placement"
    report = verify_plan(moved, scene, CONFIG)
    assert "object_clearance" in report.failed
    assert report.checks["object_clearance"].value < 0.0


def test_inconsistent_joints_and_limits_are_caught(plans):
    scene, result = _feasible(plans)
    q_p = result.place.q.copy()
    q_p[3] += 0.2  # the joints no longer give the plan's palm pose
    report = verify_plan(replace(result, place=replace(result.place, q=q_p)), scene, CONFIG)
    assert "place_pose" in report.failed and "object_motion" in report.failed
    q_g = result.grasp.q.copy()
    q_g[0] = 0.95 * np.deg2rad(170.0)  # beyond 90 % of joint 1's range
    report = verify_plan(replace(result, grasp=replace(result.grasp, q=q_g)), scene, CONFIG)
    assert "joint_limits" in report.failed
    assert report.checks["joint_limits"].value > 0.0
    s = report.summary()
    assert s["ok"] is False and "joint_limits" in s["failed"]
