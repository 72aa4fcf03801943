"""The joint planner and its baselines on a shipped scene (perceived from its rendered capture)."""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from app.errors import InputError
from app.planning.arm import ArmKinematics, open_flex_for
from app.planning.grasp_model import GraspModel
from app.planning.optim import ALConfig, LBFGSConfig
from app.planning.placement import GaussianTargetLikelihood
from app.planning.planner import (
    Caution,
    GraspTry,
    JointPlanner,
    NoFeasiblePlan,
    PlanIterate,
    PlannerConfig,
    PlanningScene,
    PlanRequest,
    PlanResult,
    _Problem,
    choose_grasp_starts,
    plan_cautions,
)
from app.robot import model as m
from app.types import SE2, PlaceRegion

SMALL = PlannerConfig(
    n_starts=8,
    n_grasp_samples=256,
    n_place_grasps=2,
    al=ALConfig(outer_iterations=3, inner=LBFGSConfig(max_iterations=6), mu_initial=1e3),
)


@pytest.fixture(scope="module")
def scene_and_task():
    from app.perception import perceive
    from app.pipeline import load_capture
    from app.scenes.catalog import resolve_scene

    capture = load_capture(resolve_scene("clutter-5-a"))
    result = perceive(capture)
    task = capture.task
    scene = PlanningScene.build(
        result.Z_O,
        result.Z_E,
        result.table.height,
        task.place_region,
        capture.T_world_camera[:3, 3],
    )
    return scene, task


@pytest.fixture(scope="module")
def model() -> GraspModel:
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "app" / "planning" / "weights" / "grasp_model.pt"
    if path.exists():
        return GraspModel.load(path)
    torch.manual_seed(0)
    return GraspModel()


def _problem(scene, task, model, planner: JointPlanner) -> _Problem:
    """The planner's problem of ``scene`` for the task's target (alpha 10)."""
    return _Problem(
        scene,
        model.for_object(scene.Z_O),
        GaussianTargetLikelihood(task.target, 10.0),
        planner.arm,
        planner.config,
    )


def test_objective_and_constraint_gradients_match_finite_differences(scene_and_task, model):
    import copy

    scene, task = scene_and_task
    model64 = copy.deepcopy(model).double()  # finite differences need float64 throughout
    prob = _problem(scene, task, model64, JointPlanner(model64, SMALL))
    problem = prob.problem("joint", prob.lo, prob.hi)
    g = torch.Generator().manual_seed(1)
    x = prob.lo + (prob.hi - prob.lo) * (
        0.3 + 0.4 * torch.rand(2, 15, generator=g, dtype=torch.float64)
    )

    def smooth_parts(z: torch.Tensor) -> torch.Tensor:
        f, c = problem.evaluate(z)[:2]
        # The SDF is trilinear (piecewise smooth): check its gradient separately below, here the
        # objective, the equalities, the region and the arm-above-table values.
        t = prob.terms(z)
        return torch.cat([f[:, None], c, t["place_region"], t["arm_above_table_g"]], 1)

    assert torch.autograd.gradcheck(smooth_parts, (x.clone().requires_grad_(True),), atol=1e-5)
    # The SDF terms: central differences along a random direction agree with the gradient.
    xg = x.clone().requires_grad_(True)
    gi = problem.evaluate(xg)[2]
    direction = torch.randn(2, 15, generator=g, dtype=torch.float64)
    weights = torch.randn(gi.shape, generator=g, dtype=torch.float64)
    (grad,) = torch.autograd.grad((gi * weights).sum(), xg)
    eps = 1e-6
    with torch.no_grad():
        fp = (problem.evaluate(x + eps * direction)[2] * weights).sum()
        fm = (problem.evaluate(x - eps * direction)[2] * weights).sum()
    assert float((fp - fm) / (2 * eps)) == pytest.approx(
        float((grad * direction).sum()), rel=1e-3, abs=1e-6
    )


def test_joint_plan_streams_iterates_then_a_result_that_honours_the_constraints(
    scene_and_task, model
):
    scene, task = scene_and_task
    planner = JointPlanner(model, SMALL)
    items = list(planner.iterate(scene, PlanRequest(task.target, 10.0, "joint")))
    iterates = [i for i in items if isinstance(i, PlanIterate)]
    result = items[-1]
    assert isinstance(result, PlanResult) and len(iterates) >= 5
    assert [i.iteration for i in iterates] == sorted(i.iteration for i in iterates)
    # The grasp stage streams its candidates and iterates, then the joint solve its starts.
    stages = [i.stage for i in iterates]
    assert stages[0] == "starts" and "grasp" in stages and "joint" in stages
    # The joint solve last, or its restoration step after it.
    assert stages[-1] in ("joint", "restore")
    assert all(s == "restore" for s in stages[stages.index("joint") :] if s != "joint")
    joint = [i for i in iterates if i.stage == "joint"]
    assert joint and all(i.cost.shape == (SMALL.n_starts,) for i in joint)
    assert all(i.F.shape == i.H.shape == i.cost.shape for i in iterates)
    # The streamed "feasible starts" use the result's tolerance.
    for i in iterates:
        np.testing.assert_array_equal(i.feasible, i.violation <= SMALL.feasibility_tol)
    assert result.feasible, result.reason
    assert all(result.constraint_ok.values())
    assert max(result.violations.values()) <= SMALL.feasibility_tol
    assert 0.0 < result.p_grasp <= 1.0 and 0.0 < result.p_place <= 1.0
    assert result.p_joint == pytest.approx(result.p_grasp * result.p_place)
    region = scene.place_region
    assert region.contains(result.place.x_p[0], result.place.x_p[1])
    # The object moves upright: T_move's rotation is a yaw only.
    assert abs(result.T_move[2, 2] - 1.0) < 1e-3
    # Every start's solution is kept; the chosen one is among them.
    st = result.starts
    B = SMALL.n_starts
    assert st.T_world_palm_grasp.shape == st.T_world_palm_place.shape == (B, 4, 4)
    assert st.preshape.shape == st.p_grasp.shape == st.p_place.shape == st.feasible.shape == (B,)
    np.testing.assert_array_equal(st.feasible, result.start_feasible)
    best = int(np.argmax(np.where(st.feasible, st.p_grasp * st.p_place, -1.0)))
    np.testing.assert_allclose(st.T_world_palm_grasp[best], result.grasp.T_world_palm)
    assert st.p_grasp[best] == pytest.approx(result.p_grasp)
    # The grasp opens the hand the object needs: spread where it does not fit between straight
    # fingers (and it is in the summary the plan file keeps).
    T_g = torch.as_tensor(result.grasp.T_world_palm)[None]
    pre = torch.tensor([result.grasp.preshape], dtype=torch.float64)
    want = float(open_flex_for(T_g, pre, torch.as_tensor(np.asarray(scene.Z_O)))[0])
    assert result.grasp.open_flex == want
    assert result.summary()["grasp"]["open_flex"] == want
    # The alternatives (what the motion falls back to): other feasible starts as plans of their
    # own, best first, none the same plan as the best or as each other.
    alts = result.alternatives
    assert 1 <= len(alts) <= SMALL.alternatives
    assert all(a.feasible and max(a.violations.values()) <= SMALL.feasibility_tol for a in alts)
    joints = [result.p_joint] + [a.p_joint for a in alts]
    assert joints == sorted(joints, reverse=True)
    palms = [(r.grasp.T_world_palm[:3, 3], r.place.T_world_palm[:3, 3]) for r in (result, *alts)]
    for (g1, p1), (g2, p2) in itertools.combinations(palms, 2):
        far = max(np.linalg.norm(g1 - g2), np.linalg.norm(p1 - p2))
        assert far >= SMALL.alternative_distinct_m
    for a in alts:  # each is one of the starts, whole: its T_move moves its grasp to its place
        i = int(np.argmin(np.abs(st.p_grasp - a.p_grasp) + np.abs(st.p_place - a.p_place)))
        np.testing.assert_allclose(st.T_world_palm_grasp[i], a.grasp.T_world_palm)
        np.testing.assert_allclose(a.T_move @ a.grasp.T_world_palm, a.place.T_world_palm, atol=1e-6)
        assert a.alternatives == () and a.starts is None


def test_the_open_hand_of_each_start_is_the_one_its_object_needs(scene_and_task, model):
    # Two top grasps of the pick object: the thumb over its centre (its straight column runs
    # through the object: spread) and 20 cm nearer the robot (straight). The approach clearance of
    # each is the one of its own open hand's fingertips along the approach; the retreat's, at a
    # placement with the fingertips down in a neighbour, is the release's hand's, whichever
    # hand the grasp opened.
    from app.planning.arm import IKConfig, hand_points_palm, solve_ik
    from app.planning.costs import transform_points
    from app.planning.planner import _distal_index

    scene, task = scene_and_task
    prob = _problem(scene, task, model, JointPlanner(model, SMALL))
    Z_O = np.asarray(scene.Z_O)
    c = Z_O.mean(0)
    T = torch.eye(4, dtype=torch.float64).repeat(2, 1, 1)
    T[:, :3, :3] = torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=torch.float64))
    # The second one low over the table: its open fingertips go 2.6 cm into it.
    for i, (dx, z) in enumerate(((m.HAND.finger_x, Z_O[:, 2].max() + 0.03), (-0.2, 0.10))):
        T[i, :3, 3] = torch.tensor([c[0] + dx, c[1], scene.table_height * (i == 1) + z])
    ik = solve_ik(prob.arm, T, config=IKConfig(restarts=16))
    assert bool(ik.success.all())
    Z_E = np.asarray(scene.Z_E)
    top = Z_E[np.argmax(Z_E[:, 2])]
    T_place = T.clone()
    T_place[:, :3, 3] = torch.tensor([top[0], top[1], top[2] + 0.03])
    ik_p = solve_ik(prob.arm, T_place, config=IKConfig(restarts=16))
    assert bool(ik_p.success.all())
    s = torch.full((2, 1), 0.3, dtype=torch.float64)
    x = torch.cat([ik.q, s, ik_p.q], 1)
    with torch.no_grad():
        t = prob.terms(x)
    d = m.HAND_DRIVES
    assert t["open_flex"].tolist() == [d.proximal_spread, d.proximal_open]
    L = prob.config.lines
    for i, flex in enumerate(t["open_flex"].tolist()):
        tips = hand_points_palm(
            s[i], proximal=flex, distal=0.0, points_per_link=L.sweep_points_per_link, palm_grid=2
        )[:, _distal_index(L.sweep_points_per_link)]
        at = transform_points(t["T_g"][i : i + 1], tips)
        z = t["T_g"][i, None, None, :3, 2]
        sweep = torch.cat([at - f * L.standoff * z for f in L.sweep_fractions], 1)
        # clear of the objects, and of the table too
        d_objects = prob.sdf.query(sweep, include_table=False)
        want = torch.minimum(d_objects, sweep[..., 2] - scene.table_height) - L.sweep_clearance
        torch.testing.assert_close(t["approach_clearance"][i : i + 1], want)
        if i == 1:
            assert float(t["approach_clearance"][i].min()) < -0.02
        # and at the placement, up the retreat, with the hand the release opens (every grasp's)
        release_tips = hand_points_palm(
            s[i],
            proximal=d.proximal_release,
            distal=0.0,
            points_per_link=L.sweep_points_per_link,
            palm_grid=2,
        )[:, _distal_index(L.sweep_points_per_link)]
        at_p = transform_points(t["T_p"][i : i + 1], release_tips)
        z_p = t["T_p"][i, None, None, :3, 2]
        sweep_p = torch.cat([at_p - f * L.retreat * z_p for f in L.sweep_fractions], 1)
        want_p = prob.sdf.query(sweep_p, include_table=False) - L.sweep_clearance
        torch.testing.assert_close(t["retreat_clearance"][i : i + 1], want_p)
        assert float(t["retreat_clearance"][i].min()) < 0.0  # the tips are in the neighbour
        if flex != d.proximal_release:  # not the grasp's own open hand
            at_own = transform_points(t["T_p"][i : i + 1], tips)
            own = torch.cat([at_own - f * L.retreat * z_p for f in L.sweep_fractions], 1)
            d_own = prob.sdf.query(own, include_table=False) - L.sweep_clearance
            assert not torch.allclose(t["retreat_clearance"][i : i + 1], d_own)


def test_verify_checks_the_open_fingers_as_the_planner_does(scene_and_task, model):
    # verify's line_clearance (reference FK) is the least of the planner's approach and retreat
    # clearances: row 0 clears the approach and puts the release's fingertips into a neighbour
    # (the retreat binds: the release's hand, not the grasp's straight one), row 1 has the open
    # fingertips below the table at the grasp and a free placement (the approach binds: the
    # table counts).
    from app.planning.arm import IKConfig, solve_ik
    from app.planning.kinematics import RobotKinematics
    from app.planning.verify import _line_clearance_check

    scene, task = scene_and_task
    prob = _problem(scene, task, model, JointPlanner(model, SMALL))
    Z_O, Z_E = np.asarray(scene.Z_O), np.asarray(scene.Z_E)
    c, top = Z_O.mean(0), Z_E[np.argmax(Z_E[:, 2])]
    h = scene.table_height
    high = [c[0] - 0.2, c[1], Z_O[:, 2].max() + 0.03]
    poses = [  # (grasp, placement) palm positions, palm facing down
        (high, [top[0], top[1], top[2] + 0.03]),
        ([c[0] - 0.2, c[1], h + 0.10], high),
    ]
    T = torch.eye(4, dtype=torch.float64).repeat(4, 1, 1)
    T[:, :3, :3] = torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=torch.float64))
    for i, (g, p) in enumerate(poses):
        T[i, :3, 3], T[2 + i, :3, 3] = torch.tensor(g), torch.tensor(p)
    ik = solve_ik(prob.arm, T, config=IKConfig(restarts=16))
    assert bool(ik.success.all())
    s = torch.full((2, 1), 0.3, dtype=torch.float64)
    x = torch.cat([ik.q[:2], s, ik.q[2:]], 1)
    with torch.no_grad():
        t = prob.terms(x)
    d = m.HAND_DRIVES
    assert t["open_flex"].tolist() == [d.proximal_open, d.proximal_open]
    approach = t["approach_clearance"].amin(1)
    retreat = t["retreat_clearance"].amin(1)
    assert retreat[0] < approach[0] and approach[1] < retreat[1]
    kin = RobotKinematics()
    L = SMALL.lines
    for i in range(2):
        check = _line_clearance_check(
            kin,
            torch.stack([x[i, :7], x[i, 8:]]),
            0.3,
            float(t["open_flex"][i]),
            t["T_g"][i].numpy(),
            t["T_p"][i].numpy(),
            prob.sdf,
            SMALL,
        )
        want = float(min(approach[i], retreat[i])) + L.sweep_clearance
        assert check.value == pytest.approx(want, abs=1e-6), i


def test_iteration_can_be_cancelled_midway(scene_and_task, model):
    scene, task = scene_and_task
    planner = JointPlanner(model, SMALL)
    gen = planner.iterate(scene, PlanRequest(task.target, 10.0, "joint"))
    first = next(gen)
    assert isinstance(first, PlanIterate)
    gen.close()  # the caller stops consuming: no more work is done
    with pytest.raises(StopIteration):
        next(gen)


@pytest.mark.parametrize("method", ["sequential", "sampling"])
def test_baselines_run_on_the_same_harness(scene_and_task, model, method):
    scene, task = scene_and_task
    result = JointPlanner(model, SMALL).plan(scene, PlanRequest(task.target, 10.0, method))
    assert result.method == method
    assert set(result.violations) == set(result.constraint_ok)
    if not result.feasible:
        assert result.reason.startswith("no feasible plan:")


def test_the_joint_search_contains_the_sequential_plan(scene_and_task, model):
    """The joint batch holds the sequential baseline's placement stage for the same best grasp
    (same grasp stage, same starts, grasp fixed): those starts follow the sequential solve
    exactly, and the joint plan is never worse (up to the float32 rounding of the classifier,
    whose products depend on the batch size)."""
    scene, task = scene_and_task
    planner = JointPlanner(model, SMALL)

    def run(method: str) -> tuple[list[PlanIterate], PlanResult]:
        items = list(planner.iterate(scene, PlanRequest(task.target, 10.0, method)))
        return [i for i in items if isinstance(i, PlanIterate)], items[-1]

    seq_its, seq = run("sequential")
    joint_its, joint = run("joint")
    assert seq.feasible and joint.feasible
    assert joint.p_joint >= seq.p_joint - 1e-6
    K = SMALL.grasp_first_rows
    place = [i for i in seq_its if i.stage == "place"]
    both = [i for i in joint_its if i.stage == "joint"]
    assert 0 < len(place) <= len(both)
    # Every sequential iterate is a joint iterate's first K rows, in order. The joint stream
    # can have more: an inner loop ends once every start of its batch has converged, and while
    # the joint batch's other starts go on, the K grasp-fixed rows stay where they converged.
    j = 0
    for a in place:
        while j < len(both) and not (
            np.allclose(a.H, both[j].H[:K], rtol=0, atol=1e-9)
            and np.array_equal(a.feasible, both[j].feasible[:K])
        ):
            j += 1
        assert j < len(both), f"sequential iterate {a.iteration} not in the joint stream"
        j += 1
    assert np.allclose(place[-1].H, both[-1].H[:K], rtol=0, atol=1e-9)


@pytest.mark.parametrize(
    ("request_", "field"),
    [
        (PlanRequest(SE2(5.0, 0.0, 0.0), 10.0, "joint"), "target"),
        (PlanRequest(SE2(0.62, 0.24, 0.0), 0.0, "joint"), "alpha"),
        (PlanRequest(SE2(0.62, 0.24, 0.0), -1.0, "joint"), "alpha"),
        (PlanRequest(SE2(0.62, 0.24, math.nan), 10.0, "joint"), "target"),
        (PlanRequest(SE2(0.62, 0.24, 0.0), 10.0, "teleport"), "method"),
    ],
)
def test_bad_requests_name_the_field(scene_and_task, model, request_, field):
    scene, _ = scene_and_task
    with pytest.raises(InputError) as err:
        next(JointPlanner(model, SMALL).iterate(scene, request_))
    assert err.value.field == field


def test_a_full_place_region_gives_an_infeasible_plan_with_a_reason(model):
    """A region packed with obstacles: nothing can be placed; the result says which constraint."""
    rng = np.random.default_rng(0)
    obj = np.column_stack(
        [rng.uniform(0.50, 0.56, 400), rng.uniform(-0.33, -0.27, 400), rng.uniform(0.0, 0.12, 400)]
    )
    # A wall of points covering the whole place region, 20 cm tall.
    gx, gy, gz = np.meshgrid(
        np.arange(0.45, 0.80, 0.01), np.arange(0.05, 0.45, 0.01), np.arange(0.01, 0.2, 0.02)
    )
    wall = np.column_stack([gx.ravel(), gy.ravel(), gz.ravel()])
    scene = PlanningScene.build(obj, wall, 0.0, PlaceRegion((0.5, 0.1), (0.75, 0.4)))
    result = JointPlanner(model, SMALL).plan(scene, PlanRequest(SE2(0.6, 0.25, 0.0), 10.0, "joint"))
    assert not result.feasible
    assert "object_clearance" in result.reason or "gripper_clearance" in result.reason


def test_joint_finds_a_plan_where_the_sequential_best_grasp_collides_at_the_target(
    scene_and_task, model
):
    """The issue's scenario: the scene is built against the sequential baseline's best grasp.

    The sequential method fixes its grasp before it looks at the placement, so obstacles at the
    target (far from the pick object) do not change that grasp. We put obstacles exactly where
    the hand of that grasp would be when the object sits at the target, clear of the object
    itself. The sequential plan then collides at the target (infeasible, or placed elsewhere with
    a lower H); the joint planner, which chooses the grasp with the placement in view, finds a
    feasible plan at least as good.
    """
    from scipy.spatial import cKDTree

    from app.planning.arm import hand_points_palm

    scene, task = scene_and_task
    cfg = replace(SMALL, n_starts=12)
    planner = JointPlanner(model, cfg)
    seq = planner.plan(scene, PlanRequest(task.target, 10.0, "sequential"))
    # Where the object and the sequential grasp's hand would be with the object at the target.
    prob = _Problem(
        scene,
        model.for_object(scene.Z_O),
        GaussianTargetLikelihood(task.target, 10.0),
        planner.arm,
        cfg,
    )
    t = task.target
    dyaw = t.yaw - prob.yaw_pick
    c, s = math.cos(dyaw), math.sin(dyaw)
    T_move = np.eye(4)
    T_move[:2, :2] = [[c, -s], [s, c]]
    centre = prob.centroid_np
    T_move[:2, 3] = [t.x, t.y] - T_move[:2, :2] @ centre[:2]
    T_move[2, 3] = cfg.place_lift
    obj_at_target = scene.Z_O @ T_move[:3, :3].T + T_move[:3, 3]
    hand = hand_points_palm(torch.tensor([seq.grasp.preshape], dtype=torch.float64))[0].numpy()
    T_palm = T_move @ seq.grasp.T_world_palm
    hand_at_target = hand @ T_palm[:3, :3].T + T_palm[:3, 3]
    clear_of_object = cKDTree(obj_at_target).query(hand_at_target)[0] > 0.03
    blockers = hand_at_target[clear_of_object & (hand_at_target[:, 2] > scene.table_height + 0.01)]
    assert len(blockers) > 10, "the sequential grasp's hand must reach beyond the object"
    # Solid columns under those hand points, as a depth camera would see boxes standing there.
    cols = [
        np.column_stack([np.repeat(b[None, :2], 6, 0), np.linspace(0.01, b[2], 6)])
        for b in blockers
    ]
    obstacles = np.vstack(cols)
    blocked = PlanningScene.build(
        scene.Z_O,
        np.vstack([scene.Z_E, obstacles]),
        scene.table_height,
        scene.place_region,
        scene.camera_origin,
    )
    seq_b = planner.plan(blocked, PlanRequest(task.target, 10.0, "sequential"))
    joint_b = planner.plan(blocked, PlanRequest(task.target, 10.0, "joint"))
    # The sequential baseline kept its grasp (its first stage does not see the target) ...
    assert np.allclose(seq_b.grasp.q, seq.grasp.q, atol=1e-6)
    # ... so at the target it collides: it is infeasible or had to move away from the target.
    assert (not seq_b.feasible) or seq_b.p_place < seq.p_place - 0.05
    # The joint planner finds a feasible plan there, at least as good as the sequential one.
    assert joint_b.feasible, joint_b.reason
    if seq_b.feasible:
        assert joint_b.p_joint >= seq_b.p_joint


def test_line_reach_predicts_whether_the_lifted_palm_has_inverse_kinematics(scene_and_task, model):
    """The reach terms (wrist centre of a line's far end inside the shoulder distance range)
    against IK itself: lifted palm poses the terms call reachable have an IK solution, those
    they call out of reach have none."""
    from app.planning.arm import IKConfig, solve_ik

    scene, task = scene_and_task
    planner = JointPlanner(model, SMALL)
    prob = _problem(scene, task, model, planner)
    g = torch.Generator().manual_seed(3)
    q = prob.q_lo + (prob.q_hi - prob.q_lo) * torch.rand(256, 7, generator=g, dtype=torch.float64)
    q[:, 3] = q[:, 3].clamp(-0.6, 0.6)  # many near the straight arm, where reach runs out
    x = torch.cat([q, torch.zeros(256, 1, dtype=torch.float64), q], 1)
    with torch.no_grad():
        reach = prob.terms(x, place=False)["reach_g"]
    lift_hi = reach[:, 3]  # r_hi - r at the lift's end
    T = planner.arm.fk_palm(q)
    T[:, 2, 3] += SMALL.lines.lift
    ik = solve_ik(planner.arm, T, q_seed=q, config=IKConfig(iterations=150, restarts=2))
    inside = lift_hi > 0.0
    # Beyond the straight arm itself by more than IK's 1 mm position tolerance.
    outside = lift_hi < -SMALL.lines.reach_margin - 0.002
    assert inside.sum() > 20 and outside.sum() > 20
    assert float(ik.success[outside].float().mean()) == 0.0
    assert float(ik.success[inside].float().mean()) > 0.9


class _ProductChainArm(ArmKinematics):
    """The arm with the plain chain product for the solver's frames and spheres too (autograd
    through every product): the kinematics the solver ran on before the fused chain."""

    def frames_and_spheres(self, q: torch.Tensor, spheres):
        frames = self.link_frames(q)
        return frames, self.spheres_from_frames(frames)[:, spheres.indices]


def test_the_fused_kinematics_leave_the_plan_unchanged(scene_and_task, model):
    """The full planner (32 starts) on the shipped scene with the fused chain and with the
    plain chain product: the same feasibility, F * H to 1e-4 and placement to 1 mm (the two
    differ in the last digits only, which the solver may carry a little way)."""
    scene, task = scene_and_task
    request = PlanRequest(task.target, 10.0, "joint")
    fused = JointPlanner(model).plan(scene, request)
    planner = JointPlanner(model)
    planner.arm = _ProductChainArm()
    product = planner.plan(scene, request)
    assert fused.feasible and product.feasible
    assert fused.p_joint == pytest.approx(product.p_joint, abs=1e-4)
    assert np.allclose(fused.place.x_p, product.place.x_p, atol=1e-3)
    assert np.allclose(fused.grasp.q, product.grasp.q, atol=1e-3)


def test_pinned_rows_reuse_their_grasp_terms_with_the_same_values(scene_and_task, model):
    """``terms(x, pinned=K)`` (the first K rows' grasp held by the bounds, its grasp side
    computed once) gives every term of ``terms(x)``, and the same gradient with respect to
    every variable but the pinned grasps; the grasp side is recomputed when those change. (The
    classifier runs in float32, whose sums differ in the last digits with the batch size.)"""
    scene, task = scene_and_task
    prob = _problem(scene, task, model, JointPlanner(model, SMALL))
    g = torch.Generator().manual_seed(5)
    x = prob.lo + (prob.hi - prob.lo) * (
        0.3 + 0.4 * torch.rand(6, 15, generator=g, dtype=torch.float64)
    )
    weights = {}

    def total(t: dict, keys) -> torch.Tensor:
        out = 0.0
        for k in keys:
            w = weights.setdefault(k, torch.randn(t[k].shape, generator=g, dtype=torch.float64))
            out = out + (t[k] * w).sum()
        return out

    for place in (True, False):
        xa = x.clone().requires_grad_(True)
        xb = x.clone().requires_grad_(True)
        full = prob.terms(xa, place=place)
        part = prob.terms(xb, place=place, pinned=4)
        assert set(part) == set(full)
        for k, v in full.items():
            assert torch.allclose(part[k], v, rtol=1e-5, atol=1e-9), k
        keys = [k for k, v in full.items() if v.dtype.is_floating_point and k != "open_flex"]
        (ga,) = torch.autograd.grad(total(full, keys), xa)
        (gb,) = torch.autograd.grad(total(part, keys), xb)
        assert torch.allclose(gb[4:], ga[4:], rtol=1e-5, atol=1e-8)
        if place:
            assert torch.allclose(gb[:4, 8:], ga[:4, 8:], rtol=1e-5, atol=1e-8)
        assert torch.all(gb[:4, :7] == 0)  # the pinned arm joints take no gradient
        weights.clear()
    # New grasp values in the pinned rows: their terms follow them.
    x2 = x.clone()
    x2[:4, :7] += 0.05
    with torch.no_grad():
        assert torch.allclose(
            prob.terms(x2, pinned=4)["log_F"], prob.terms(x2)["log_F"], rtol=1e-5, atol=1e-9
        )


def test_a_feasible_plan_rated_below_the_caution_level_carries_a_low_grasp_caution():
    c = PlannerConfig(caution_p_grasp=0.1)
    (low,) = plan_cautions(True, 0.03, c)
    assert low == Caution("low_grasp_confidence", 0.03, 0.1)
    d = low.to_dict()
    assert d["kind"] == "low_grasp_confidence" and d["value"] == pytest.approx(0.03)
    assert "F = 0.030" in d["message"] and "below 0.1" in d["message"]
    assert plan_cautions(True, 0.1, c) == ()  # at the level: no caution
    assert plan_cautions(True, 0.8, c) == ()
    assert plan_cautions(False, 0.03, c) == ()  # infeasible: its infeasibility says why
    assert plan_cautions(True, 0.3, PlannerConfig(caution_p_grasp=0.5))[0].threshold == 0.5


def _tried(log_f, clear, reached) -> GraspTry:
    n = len(log_f)
    return GraspTry(
        q=torch.arange(n, dtype=torch.float64)[:, None].repeat(1, 7),
        s=torch.zeros(n, dtype=torch.float64),
        log_F=torch.tensor(log_f, dtype=torch.float64),
        clear=torch.tensor(clear),
        reached=torch.tensor(reached),
    )


def test_grasp_starts_come_from_the_best_rated_samples_when_any_of_them_is_clear() -> None:
    first = _tried([-0.1, -0.2, -0.3], [False, True, True], [True, True, True])

    def rest() -> GraspTry:
        raise AssertionError("the other samples are tried only when no best-rated one is clear")

    tried, idx = choose_grasp_starts(first, rest, 1)
    assert tried is first and idx.tolist() == [1]  # the clear one rated best, not the unclear


def test_grasp_starts_try_the_other_samples_when_no_best_rated_one_is_clear() -> None:
    first = _tried([-0.1, -0.2], [False, False], [True, True])
    rest = _tried([-1.0, -0.5, -2.0], [True, True, False], [True, True, True])
    tried, idx = choose_grasp_starts(first, lambda: rest, 4)
    assert tried is rest and idx.tolist() == [1, 0]  # clear only, best F first
    # none of the others clear either: the reached best-rated ones (the solver may free them)
    unclear = _tried([-1.0], [False], [True])
    tried, idx = choose_grasp_starts(first, lambda: unclear, 4)
    assert tried is first and idx.tolist() == [0, 1]
    # no best-rated one reached at all: the others' reached ones
    unreached = _tried([-0.1, -0.2], [False, False], [False, False])
    tried, idx = choose_grasp_starts(unreached, lambda: unclear, 4)
    assert tried is unclear and idx.tolist() == [0]


def test_no_reachable_grasp_sample_is_no_feasible_plan() -> None:
    none = _tried([-0.1], [False], [False])
    with pytest.raises(NoFeasiblePlan, match="no grasp sampled from the grasp prior is reachable"):
        choose_grasp_starts(none, lambda: none, 4)
    with pytest.raises(NoFeasiblePlan):
        choose_grasp_starts(none, None, 4)
