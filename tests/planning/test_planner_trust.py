"""What the operator relies on: near misses are restored, not refused; raising alpha never loses
the plan nor moves it away from the target; a refusal says why."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
import torch

from app.planning.grasp_model import GraspModel
from app.planning.placement import GaussianTargetLikelihood
from app.planning.planner import (
    JointPlanner,
    PlannerConfig,
    PlanningScene,
    PlanRequest,
    _Problem,
    alpha_ladder,
    near_misses,
    objective_scale,
)
from app.planning.verify import verify_plan
from app.types import SE2, PlaceRegion

#: Scenes of the alpha sweep: the issue's clutter-6-a and two shipped scenes that behaved;
#: gen-s0-019 of the benchmark's generated scenes (seed 0), which lost its plan at alpha 100
#: and 1000 before the continuation, and gen-s0-006, whose distance grew from alpha 1 to 10.
#: Their plans may trade yaw error for (x, y) distance as alpha rises (gen-s0-006, alpha 10 ->
#: 100: yaw error 0.47 -> 0.02 rad for 8 mm), which H, and so alpha, allows: their ||e|| falls.
#: gen-s0-003: a plan that could trade yaw error for (x, y) distance as alpha rose.
#: gen-s0-019's pick is a gelatin box lying flat, which the weights shipped since 2026-12-19
#: rate below 0.01 in every grasp: no feasible plan at alpha 1 or 10 (a near miss of 7 mm),
#: one from alpha 100 on. For it the sweep checks what a plan keeps where there is one.
#: gen-s0-006 with the weights shipped since 2026-12-25: a near miss at alpha 10 (its placement's
#: object clearance 3.1 mm short, as in the benchmark); the sweep checks what its plans keep
#: where there are some.
SWEEP_SCENES = (
    "clutter-6-a",
    "clutter-4-a",
    "clutter-7-a",
    "gen-s0-019",
    "gen-s0-006",
    "gen-s0-003",
)
ALPHAS = (1.0, 10.0, 100.0, 1000.0)
#: Sweep scenes with a feasible plan at every alpha (the others: see SWEEP_SCENES).
FEASIBLE_AT_EVERY_ALPHA = frozenset(SWEEP_SCENES) - {"gen-s0-019", "gen-s0-006"}


def _planning_scene(name: str, folder=None) -> tuple[PlanningScene, SE2]:
    """A shipped scene by name, or a generated one of the benchmark (``gen-s0-NNN``: the
    ``generate_scenes(20, 0)`` spec written to ``folder``), rendered and perceived."""
    from app.pipeline import load_planning_inputs

    if name.startswith("gen-"):
        import yaml

        from app.bench.scenes import generate_scenes

        spec = {s.name: s for s in generate_scenes(20, 0)}[name]
        path = folder / f"{name}.yaml"
        path.write_text(yaml.safe_dump(spec.to_dict(), sort_keys=False, default_flow_style=None))
        name = str(path)
    inputs = load_planning_inputs(name)
    return inputs.planning_scene, inputs.task.target


@pytest.fixture(scope="module")
def model() -> GraspModel:
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "app" / "planning" / "weights" / "grasp_model.pt"
    if path.exists():
        return GraspModel.load(path)
    torch.manual_seed(0)
    return GraspModel()


@pytest.fixture(scope="module")
def clutter_6a():
    return _planning_scene("clutter-6-a")


def _x(result) -> torch.Tensor:
    """The decision variables ``(1, 15)`` of a result."""
    x = np.concatenate([result.grasp.q, [result.grasp.preshape], result.place.q])
    return torch.as_tensor(x, dtype=torch.float64)[None]


def test_objective_scale_keeps_the_solver_problem_of_alpha_10_and_makes_h_alone_alpha_free():
    only = torch.tensor([True, False])
    assert objective_scale(10.0, 10.0, only).tolist() == [1.0, 1.0]
    assert objective_scale(1.0, 10.0, only).tolist() == [10.0, 1.0]  # -log H alone: x 10 / 1
    assert objective_scale(1000.0, 10.0, only).tolist() == pytest.approx([0.01, 0.01])
    # alpha * scale of a placement-only start is the same at every alpha: the same problem.
    for a in (0.5, 3.0, 10.0, 250.0):
        assert a * float(objective_scale(a, 10.0, only)[0]) == pytest.approx(10.0)


def test_alpha_ladder_goes_by_decades_from_the_solver_alpha_and_nests():
    assert alpha_ladder(10.0, 10.0, 3) == ()
    assert alpha_ladder(100.0, 10.0, 3) == (100.0,)
    assert alpha_ladder(1000.0, 10.0, 3) == (100.0, 1000.0)
    assert alpha_ladder(500.0, 10.0, 3) == (100.0, 500.0)
    assert alpha_ladder(1.0, 10.0, 3) == (1.0,)
    assert alpha_ladder(0.1, 10.0, 3) == pytest.approx((1.0, 0.1))
    assert alpha_ladder(20.0, 10.0, 3) == (20.0,)
    # Bounded: at most max_steps, the last one the request's alpha.
    assert alpha_ladder(1e6, 10.0, 3) == (100.0, 1000.0, 1e6)
    # The ladder of a decade is a prefix of every farther decade's: nested candidate sets.
    for a, b in ((100.0, 1000.0), (1000.0, 1e4), (1.0, 0.1), (0.1, 0.01)):
        la, lb = alpha_ladder(a, 10.0, 5), alpha_ladder(b, 10.0, 5)
        assert lb[: len(la)] == pytest.approx(la)


def _pushed_near_miss(planner, plan, scene, target):
    """``(problem, x)``: the plan's solution with the placement's wrist turned a few mrad
    (joints 6 and 5 at the placement), so the object tilts and sinks: a near miss."""
    prob = _Problem(
        scene,
        planner.model.for_object(scene.Z_O),
        GaussianTargetLikelihood(target, 10.0),
        planner.arm,
        planner.config,
    )
    x = _x(plan)
    x[0, 13] += 0.004  # joint 6 at the placement
    x[0, 12] -= 0.003
    return prob, x


def _restore(planner, prob, x) -> list:
    """The restoration step's stream on ``x`` (iterates, then the solved batch)."""
    t0 = time.perf_counter()
    last = planner._snapshot(prob, x, "joint", 0, t0)
    bounds = (prob.lo, prob.hi, torch.zeros(1, dtype=torch.bool))
    return list(planner._restore(prob, x, "joint", bounds, last, t0))


def test_a_nearly_feasible_solve_is_restored_to_a_plan_that_verify_accepts(clutter_6a, model):
    """A feasible plan, pushed a few mm / mrad off its constraints (the placement's wrist
    turned, so the object tilts and sinks), is a near miss; the restoration step brings it
    back to a feasible plan, and the independent re-check agrees."""
    scene, target = clutter_6a
    planner = JointPlanner(model)
    request = PlanRequest(target, 10.0, "joint")
    plan = planner.plan(scene, request)
    assert plan.feasible, plan.reason
    prob, x = _pushed_near_miss(planner, plan, scene, target)
    c = planner.config
    before = prob.violations(x)
    worst = max(float(v[0]) for v in before.values())
    assert bool(near_misses(before, c.feasibility_tol, c.restore_length, c.restore_angle)[0]), {
        k: float(v[0]) for k, v in before.items()
    }
    assert worst > c.feasibility_tol
    items = _restore(planner, prob, x)
    iterates, solved = items[:-1], items[-1]
    assert iterates and all(i.stage == "restore" for i in iterates)
    assert bool(solved.restored[0])
    result = planner._result(prob, request, solved, iterates[-1].iteration, {})
    assert result.feasible and result.restored and result.infeasibility is None
    # A projection: it stays where it was, up to the few mm it had to move.
    assert float((solved.x - x).abs().max()) < 0.05
    assert np.linalg.norm(result.place.x_p[:2] - plan.place.x_p[:2]) < 0.01
    report = verify_plan(result, scene, c)
    assert report.ok, report.failed


def test_a_near_miss_left_by_one_restoration_round_gets_another(clutter_6a, model):
    """The same near miss with a restoration round too short to finish it (two L-BFGS
    iterations): one round leaves it a near miss; with more rounds allowed, another round runs
    from where the first ended (its iterates streamed too), and the start ends no farther from
    feasibility than after one."""
    from dataclasses import replace

    scene, target = clutter_6a
    request = PlanRequest(target, 10.0, "joint")
    plan = JointPlanner(model).plan(scene, request)
    short = replace(
        PlannerConfig().restore_al,
        inner=replace(PlannerConfig().restore_al.inner, max_iterations=2),
    )
    out = {}
    for rounds in (1, 3):
        planner = JointPlanner(model, PlannerConfig(restore_al=short, restore_rounds=rounds))
        prob, x = _pushed_near_miss(planner, plan, scene, target)
        items = _restore(planner, prob, x)
        solved = items[-1]
        worst = max(float(v[0]) for v in prob.violations(solved.x).values())
        c = planner.config
        left = bool(
            near_misses(
                prob.violations(solved.x), c.feasibility_tol, c.restore_length, c.restore_angle
            )[0]
        )
        out[rounds] = (len(items) - 1, worst, left, [i.iteration for i in items[:-1]])
    (n_one, worst_one, left_one, _), (n_more, worst_more, _, its) = out[1], out[3]
    assert left_one  # one short round left it a near miss
    assert n_more > n_one  # so another round ran
    assert its == sorted(its)  # its iterates continue the numbering
    assert worst_more <= worst_one + 1e-12


def test_a_start_far_from_feasibility_is_not_a_near_miss():
    tol, length, angle = 2e-3, 5e-3, 0.05
    v = {
        "upright": torch.tensor([0.0, 0.04, 0.06, 0.0, 0.0]),
        "height": torch.tensor([0.001, 0.004, 0.0, 0.0, 0.006]),
        "object_clearance": torch.tensor([0.0, 0.0, 0.0, 0.003, 0.0]),
    }
    # feasible; near; upright too far; near; height too far
    assert near_misses(v, tol, length, angle).tolist() == [False, True, False, True, False]


@pytest.fixture(scope="module")
def sweeps(model, clutter_6a, tmp_path_factory):
    planner = JointPlanner(model)
    folder = tmp_path_factory.mktemp("generated")
    out = {}
    for name in SWEEP_SCENES:
        scene, target = clutter_6a if name == "clutter-6-a" else _planning_scene(name, folder)
        out[name] = (target, [planner.plan(scene, PlanRequest(target, a, "joint")) for a in ALPHAS])
    return out


def _log_joint(result, target: SE2, alpha: float) -> float:
    """``log F + log H`` of a plan at ``alpha`` (the plans' ranking)."""
    e = GaussianTargetLikelihood(target, alpha).error(torch.as_tensor(result.place.x_p)[None])
    return math.log(result.p_grasp) - 0.5 * alpha * float((e**2).sum())


def _error(result, target: SE2) -> float:
    """``||e||`` of the plan's placement (x, y in m, yaw in rad: what H weighs)."""
    e = GaussianTargetLikelihood(target, 1.0).error(torch.as_tensor(result.place.x_p)[None])
    return float(e.norm())


@pytest.mark.parametrize("name", SWEEP_SCENES)
def test_raising_alpha_keeps_the_plan_and_never_moves_it_away_from_the_target(sweeps, name):
    """alpha 1 -> 10 -> 100 -> 1000: a feasible plan stays feasible, and neither its
    placement error ``||e||`` (what H weighs) nor its (x, y) distance to the target ever grows.
    The continuation makes the candidates of each alpha contain those of the alpha nearer 10
    (nested): the plan at the farther alpha is at least as good there as the nearer alpha's
    plan."""
    target, results = sweeps[name]
    dist = [math.hypot(r.place.x_p[0] - target.x, r.place.x_p[1] - target.y) for r in results]
    err = [_error(r, target) for r in results]
    feasible = [r.feasible for r in results]
    if name in FEASIBLE_AT_EVERY_ALPHA:
        assert all(feasible), [
            (a, r.reason) for a, r in zip(ALPHAS, results, strict=True) if not r.feasible
        ]
    else:  # it still has a plan where alpha weighs the target most
        assert feasible[-1], results[-1].reason
    for k in range(1, len(ALPHAS)):
        # The pair (the alpha nearer 10, the farther one): alpha 1's contains alpha 10's,
        # alpha 100's alpha 10's, alpha 1000's alpha 100's (nested candidates).
        far, near = (k - 1, k) if ALPHAS[k] <= 10.0 else (k, k - 1)
        if not feasible[near]:
            continue  # no plan to keep
        assert feasible[far], (ALPHAS[far], results[far].reason)
        # Never farther from the target at the higher alpha.
        assert err[k] <= err[k - 1] + 1e-9, (ALPHAS[k], err)
        assert dist[k] <= dist[k - 1] + 1e-9, (ALPHAS[k], dist)
        a = ALPHAS[far]
        assert _log_joint(results[far], target, a) >= _log_joint(results[near], target, a) - 1e-6


def test_the_sequential_placement_does_not_depend_on_alpha(clutter_6a, model):
    """The sequential baseline's placement problem is -log H alone for a fixed grasp: its
    minimiser does not depend on alpha, and (normalised) neither does the solve."""
    scene, target = clutter_6a
    planner = JointPlanner(model)
    a, b = (planner.plan(scene, PlanRequest(target, al, "sequential")) for al in (1.0, 1000.0))
    assert a.feasible == b.feasible
    assert np.allclose(a.place.x_p, b.place.x_p, atol=1e-6)


def test_an_infeasible_request_names_its_binding_constraint_and_value(model):
    """A place region packed with obstacles: the result's typed ``infeasibility`` names the
    binding constraint of the best start, its value (the largest violation), where it binds
    and what the operator can change; the JSON summary carries it."""
    rng = np.random.default_rng(0)
    obj = np.column_stack(
        [rng.uniform(0.50, 0.56, 400), rng.uniform(-0.33, -0.27, 400), rng.uniform(0.0, 0.12, 400)]
    )
    gx, gy, gz = np.meshgrid(
        np.arange(0.45, 0.80, 0.01), np.arange(0.05, 0.45, 0.01), np.arange(0.01, 0.2, 0.02)
    )
    wall = np.column_stack([gx.ravel(), gy.ravel(), gz.ravel()])
    scene = PlanningScene.build(obj, wall, 0.0, PlaceRegion((0.5, 0.1), (0.75, 0.4)))
    cfg = PlannerConfig(n_starts=8, n_grasp_samples=256, n_place_grasps=2)
    result = JointPlanner(model, cfg).plan(scene, PlanRequest(SE2(0.6, 0.25, 0.0), 10.0, "joint"))
    assert not result.feasible
    why = result.infeasibility
    assert why is not None
    assert why.constraint == max(result.violations, key=result.violations.get)
    assert why.value == pytest.approx(result.violations[why.constraint])
    assert why.value > why.threshold == cfg.feasibility_tol
    # Pushed out of the obstacles or out of the region: a placement constraint either way.
    placement = ("place_region", "object_clearance", "gripper_clearance", "line_clearance")
    assert why.constraint in placement
    assert why.at == "placement" and why.unit == "m" and not why.near_miss
    assert why.remedies == ("target_elsewhere", "lower_alpha")
    assert why.constraint in why.message and "target elsewhere" in why.message
    assert why.constraint in result.reason
    s = result.summary()["infeasibility"]
    assert s["constraint"] == why.constraint and s["value"] == pytest.approx(why.value)
    assert s["remedies"] == ["target_elsewhere", "lower_alpha"]
    # A feasible plan has none.
    assert JointPlanner(model, cfg).plan(*_feasible_request()).infeasibility is None


def _feasible_request():
    rng = np.random.default_rng(1)
    obj = np.column_stack(
        [rng.uniform(0.50, 0.56, 400), rng.uniform(-0.33, -0.27, 400), rng.uniform(0.0, 0.12, 400)]
    )
    scene = PlanningScene.build(obj, np.zeros((0, 3)), 0.0, PlaceRegion((0.5, 0.1), (0.75, 0.4)))
    return scene, PlanRequest(SE2(0.6, 0.25, 0.0), 10.0, "joint")
