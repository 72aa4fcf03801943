"""Tests of app.planning.motion on a small synthetic scene (no rendering, no learned model)."""

from __future__ import annotations

import copy
import itertools
from dataclasses import replace

import numpy as np
import pytest
import torch

from app.drivers.guard import LimitGuard
from app.planning.arm import ArmKinematics, IKConfig, solve_ik
from app.planning.motion import MotionConfig, build_motion, is_careful
from app.planning.planner import (
    Caution,
    GraspSolution,
    PlaceSolution,
    PlanningScene,
    PlanResult,
)
from app.planning.timing import palm_rates
from app.robot.model import CAREFUL_CARRY_LIMITS, CARRY_LIMITS, HAND_DRIVES
from app.types import MOTION_PHASES, SE2, PlaceRegion

CAN = np.array([0.55, -0.20])
#: An IK seed near the can's side of the workspace (see the ``planned`` fixture).
IK_SEED = [-0.35, 0.5, 0.0, -1.6, 0.0, 1.0, 1.57]
SHIFT = np.array([0.0, 0.30, 0.005])  # the object's move (pure translation)


def _cylinder(centre_xy, radius, height, n=600, seed=0):
    rng = np.random.default_rng(seed)
    a = rng.uniform(0, 2 * np.pi, n)
    z = rng.uniform(0.0, height, n)
    pts = np.stack([centre_xy[0] + radius * np.cos(a), centre_xy[1] + radius * np.sin(a), z], 1)
    top = rng.uniform(0, 1, (n // 4, 2))
    r = radius * np.sqrt(top[:, 0])
    ta = 2 * np.pi * top[:, 1]
    cap = np.stack(
        [centre_xy[0] + r * np.cos(ta), centre_xy[1] + r * np.sin(ta), np.full(len(r), height)], 1
    )
    return np.vstack([pts, cap])


def _box(lo, hi, n=800, seed=1):
    return np.random.default_rng(seed).uniform(lo, hi, (n, 3))


def _plan(
    Z_E: np.ndarray, shift: np.ndarray = SHIFT, restarts: int = 8, seed=None, Z_O=None
) -> tuple[PlanResult, PlanningScene]:
    """A top-down grasp of a soup can (or of ``Z_O``, centred on the can's axis) and its
    placement ``shift`` away (default 0.30 m further in +y), solved by IK (``restarts`` random
    seeds besides one near the ready pose)."""
    Z_O = _cylinder(CAN, 0.033, 0.10) if Z_O is None else Z_O
    scene = PlanningScene.build(Z_O, Z_E, 0.0, PlaceRegion((0.40, -0.05), (0.75, 0.30)))
    arm = ArmKinematics()
    T_g = np.eye(4)
    T_g[:3, :3] = [[1, 0, 0], [0, -1, 0], [0, 0, -1]]  # palm z (approach) pointing down
    T_g[:3, 3] = [CAN[0], CAN[1], 0.11]
    T_move = np.eye(4)
    T_move[:3, 3] = shift
    T_p = T_move @ T_g
    seed = torch.tensor([seed or list(MotionConfig().q_home)], dtype=torch.float64)
    cfg = IKConfig(iterations=200, restarts=restarts)
    ik_g = solve_ik(arm, torch.as_tensor(T_g)[None], q_seed=seed, config=cfg)
    ik_p = solve_ik(arm, torch.as_tensor(T_p)[None], q_seed=ik_g.q, config=cfg)
    assert bool(ik_g.success[0]) and bool(ik_p.success[0])
    q_g, q_p = ik_g.q[0].numpy(), ik_p.q[0].numpy()
    T_g = arm.fk_palm(ik_g.q)[0].numpy()
    T_p = arm.fk_palm(ik_p.q)[0].numpy()
    centroid = Z_O.mean(0) + shift
    result = PlanResult(
        method="joint",
        feasible=True,
        reason="",
        grasp=GraspSolution(q_g, 0.0, T_g),
        place=PlaceSolution(q_p, np.array([centroid[0], centroid[1], 0.0]), T_p),
        p_grasp=0.9,
        p_place=0.9,
        p_joint=0.81,
        violations={},
        constraint_ok={},
        iterations=0,
        timings={},
        T_move=T_p @ np.linalg.inv(T_g),
        start_feasible=np.array([True]),
        n_starts=1,
        target=SE2(centroid[0], centroid[1], 0.0),
        alpha=1.0,
    )
    return result, scene


@pytest.fixture(scope="module")
def planned():
    Z_E = _box([0.70, -0.45, 0.0], [0.76, -0.39, 0.15])  # a box well away from the motion
    # IK seeded near the can's side of the workspace: from the ready pose the 200 iterations
    # end in a wrist-flipped solution whose direct path to the pre-grasp collides near its end, and
    # which one they end in depends on the last digits of the machine's arithmetic
    result, scene = _plan(Z_E, seed=IK_SEED)
    return result, scene, build_motion(result, scene, MotionConfig())


def test_motion_has_every_phase_in_order_and_joins_exactly(planned):
    result, _, out = planned
    assert out.success, out.reason
    segs = out.motion.segments
    assert tuple(s.phase for s in segs) == MOTION_PHASES
    for a, b in itertools.pairwise(segs):
        assert np.array_equal(a.trajectory.q[-1], b.trajectory.q[0]), (a.phase, b.phase)
    assert np.allclose(segs[0].trajectory.q[0], MotionConfig().q_home)
    assert np.array_equal(out.motion.phase("approach").trajectory.q[-1], result.grasp.q)
    assert np.array_equal(out.motion.phase("descend").trajectory.q[-1], result.place.q)
    grippers = [s.gripper for s in segs]
    assert grippers == ["open", "open", "close", "hold", "hold", "hold", "open", "open"]
    # The hand closes and squeezes at the grasp exactly as long as in the grasp trials.
    assert out.motion.phase("close").trajectory.duration == pytest.approx(HAND_DRIVES.grip_s)
    assert set(out.timings) >= {"approach", "pre_grasp", "transfer", "total"}


def _open_flex_by_phase(motion) -> dict[str, float]:
    return {s.phase: s.open_flex for s in motion.segments}


def test_segments_open_the_grasps_hand_until_the_release_and_the_releases_from_it(planned):
    from dataclasses import replace

    result, scene, out = planned
    release = {"open", "retreat"}
    flex = _open_flex_by_phase(out.motion)
    assert result.grasp.open_flex == HAND_DRIVES.proximal_open
    assert {flex[p] for p in MOTION_PHASES if p not in release} == {result.grasp.open_flex}
    assert {flex[p] for p in release} == {HAND_DRIVES.proximal_release}
    # A grasp that opens spread keeps it from the pre-grasp on.
    spread = replace(result, grasp=replace(result.grasp, open_flex=HAND_DRIVES.proximal_spread))
    out_spread = build_motion(spread, scene, MotionConfig())
    assert out_spread.success, out_spread.reason
    flex = _open_flex_by_phase(out_spread.motion)
    assert {flex[p] for p in MOTION_PHASES if p not in release} == {HAND_DRIVES.proximal_spread}
    assert {flex[p] for p in release} == {HAND_DRIVES.proximal_release}


def test_every_segment_passes_the_driver_limit_guard(planned):
    _, _, out = planned
    guard = LimitGuard()
    q_now = np.asarray(MotionConfig().q_home)
    for seg in out.motion.segments:
        guard.check(seg.trajectory, q_current=q_now, field=seg.phase)
        q_now = seg.trajectory.q[-1]


def test_straight_line_phases_move_the_palm_as_specified(planned):
    _, _, out = planned
    arm = ArmKinematics()

    def palm(q):
        return arm.fk_palm(torch.as_tensor(q))[:, :3, 3].numpy()

    approach = palm(out.motion.phase("approach").trajectory.q)
    # Along the approach axis (down): starts the standoff above the grasp, stays on the line.
    standoff = MotionConfig().pregrasp_standoff
    assert approach[0] - approach[-1] == pytest.approx([0, 0, standoff], abs=2e-3)
    assert np.abs(approach[:, :2] - approach[-1, :2]).max() < 3e-3
    lift = palm(out.motion.phase("lift").trajectory.q)
    assert lift[-1] - lift[0] == pytest.approx([0, 0, 0.15], abs=2e-3)
    # Straight down into the placement from above the tallest objects.
    descend = palm(out.motion.phase("descend").trajectory.q)
    assert descend[0] - descend[-1] == pytest.approx([0, 0, 0.25], abs=2e-3)
    assert np.abs(descend[:, :2] - descend[-1, :2]).max() < 3e-3
    retreat = palm(out.motion.phase("retreat").trajectory.q)
    assert retreat[-1] - retreat[0] == pytest.approx([0, 0, 0.10], abs=2e-3)
    # Orientation is kept along the lines.
    R = arm.fk_palm(torch.as_tensor(out.motion.phase("lift").trajectory.q))[:, :3, :3].numpy()
    assert np.abs(R - R[0]).max() < 1e-2


def test_a_plan_with_a_low_grasp_confidence_caution_is_carried_at_half_speed(planned):
    result, scene, out = planned
    assert not out.careful and not is_careful(result)
    low = replace(result, cautions=(Caution("low_grasp_confidence", 0.03, 0.1),))
    assert is_careful(low)
    careful = build_motion(low, scene, MotionConfig())
    assert careful.success and careful.careful, careful.reason
    assert CAREFUL_CARRY_LIMITS == CARRY_LIMITS.scaled(0.5)
    _check_carry_limits(careful, CAREFUL_CARRY_LIMITS)
    for phase in ("approach", "lift", "descend", "retreat"):
        a, b = out.motion.phase(phase).trajectory, careful.motion.phase(phase).trajectory
        # The same line, twice as long (its speed and acceleration halved and quartered).
        assert np.allclose(a.q[[0, -1]], b.q[[0, -1]], atol=1e-6), phase
        assert b.duration == pytest.approx(2.0 * a.duration, rel=0.1), phase
    slow, fast = careful.motion.phase("transfer"), out.motion.phase("transfer")
    assert np.allclose(slow.trajectory.q[-1], fast.trajectory.q[-1], atol=1e-6)
    assert slow.trajectory.duration > 1.3 * fast.trajectory.duration
    # The free-space paths and the hand keep their timing.
    for phase in ("pre_grasp", "close", "open"):
        a, b = out.motion.phase(phase).trajectory, careful.motion.phase(phase).trajectory
        assert b.duration == pytest.approx(a.duration), phase


def _check_carry_limits(out, lim) -> None:
    arm = ArmKinematics()

    def rates(phase):
        tr = out.motion.phase(phase).trajectory
        return palm_rates(arm.fk_palm(torch.as_tensor(tr.q)).numpy(), tr.t)

    for phase in ("approach", "lift", "descend", "retreat"):
        r = rates(phase)
        # The straight lines follow the line profile: they reach its speed, never exceed it.
        assert 0.8 * lim.line_speed < r.speed <= 1.02 * lim.line_speed, (phase, r)
        assert r.accel <= 1.1 * lim.line_accel, (phase, r)
    r = rates("transfer")
    assert r.speed <= 1.02 * lim.speed and r.accel <= 1.1 * lim.accel, r
    assert r.angular_speed <= 1.02 * lim.angular_speed, r
    assert r.angular_accel <= 1.1 * lim.angular_accel, r


def test_the_palm_moves_within_the_carrying_limits_while_it_holds_the_object(planned):
    _, _, out = planned
    _check_carry_limits(out, CARRY_LIMITS)


def test_held_object_stays_clear_of_the_table_and_objects_in_transfer(planned):
    result, scene, out = planned
    arm = ArmKinematics()
    T = arm.fk_palm(torch.as_tensor(out.motion.phase("transfer").trajectory.q)).numpy()
    T_palm_obj = np.linalg.inv(result.grasp.T_world_palm)
    pts = (
        np.einsum("bij,pj->bpi", (T @ T_palm_obj)[:, :3, :3], scene.Z_O)
        + (T @ T_palm_obj)[:, None, :3, 3]
    )
    d = scene.sdf.query(torch.as_tensor(pts), include_table=True)
    # The trajectory interpolates the checked path: allow a few mm below the 1 cm margin.
    assert float(d.min()) > 0.0


def test_an_obstacle_over_the_object_blocks_the_motion_with_a_reason():
    # A slab right above the can: the lift (or the approach from above) must fail.
    Z_E = _box([0.45, -0.32, 0.17], [0.65, -0.08, 0.19], n=3000)
    result, scene = _plan(Z_E)
    out = build_motion(result, scene, MotionConfig())
    assert not out.success and out.motion is None
    assert out.failed_phase in ("approach", "pre_grasp", "lift")
    assert out.reason.startswith(out.failed_phase + ":")


def test_an_object_standing_against_a_neighbour_is_lifted_along_it_not_into_it():
    from app.planning.motion import phase_checkers

    # A box standing 1 mm from the can's +x side, between the fingers (they close along y): the
    # can's points start inside the box's zero level (its voxels reach past its face), as an
    # object standing against a neighbour or at a camera shadow's edge does.
    wall = CAN[0] + 0.033 + 0.001
    Z_E = _box([wall, CAN[1] - 0.01, 0.0], [wall + 0.04, CAN[1] + 0.01, 0.06], n=2000)
    result, scene = _plan(Z_E, seed=IK_SEED)
    config = MotionConfig()
    start = float(scene.sdf.query(torch.as_tensor(scene.Z_O), include_table=False).min())
    assert start < 0.0
    lift = phase_checkers(result, scene, config)["lift"]
    assert lift.object_margin == pytest.approx(start - config.lift_slack)
    assert phase_checkers(result, scene, config)["descend"].object_margin == 0.0
    out = build_motion(result, scene, config)
    assert out.success, out.reason
    q = out.motion.phase("lift").trajectory.q
    assert bool(lift.check(q).all())
    # Pushed 5 mm further into the box than it stood, the held object fails the lift's check.
    deeper = copy.copy(lift)
    deeper.obj = lift.obj + _palm_frame_shift(result, np.array([0.005, 0.0, 0.0]))
    assert not bool(deeper.check(q[:1]).any())
    assert "held object" in deeper.describe(q[0])


def test_a_transfer_that_starts_near_a_tall_neighbour_keeps_its_clearance_not_the_margin():
    from app.planning.motion import _transfer_checker, phase_checkers

    # A long box held across its 5 cm side (its ends 3 cm and more past the hand) and a wall
    # off its -y end, taller than the box's bottom at the top of the lift: the lifted box is as
    # close to the wall there as at the grasp, inside the transfer's margin, and the hand is
    # well clear of it.
    config = MotionConfig()
    end = CAN[1] - 0.09
    Z_E = _box([CAN[0] - 0.01, end - 0.03, 0.0], [CAN[0] + 0.01, end, 0.18], n=3000)

    def with_box(reach: float):
        """The box reaching ``reach`` from the can's axis towards the wall (its observed
        surface: the top, the two long sides and that end)."""
        x0, x1, y0, y1 = CAN[0] - 0.025, CAN[0] + 0.025, CAN[1] - reach, CAN[1] + 0.07
        box = np.concatenate(
            [
                _box([x0, y0, 0.10], [x1, y1, 0.10], 400, seed=2),
                _box([x0, y0, 0.0], [x0, y1, 0.10], 400, seed=3),
                _box([x1, y0, 0.0], [x1, y1, 0.10], 400, seed=4),
                _box([x0, y0, 0.0], [x1, y0, 0.10], 200, seed=5),
            ]
        )
        result, scene = _plan(Z_E, seed=IK_SEED, Z_O=box)
        return result, scene, build_motion(result, scene, config)

    result, scene, out = with_box(0.0765)
    assert out.success, out.reason
    transfer = phase_checkers(result, scene, config)["transfer"]
    q_top = out.motion.phase("lift").trajectory.q[-1]
    q_end = out.motion.phase("descend").trajectory.q[0]
    clear = float(transfer.terms(torch.as_tensor(q_top[None]))["object"].min())
    clear += config.object_margin
    # The lift's top is inside the margin (the check without the relaxation refuses it) ...
    assert config.object_margin - config.transfer_end_slack < clear < config.object_margin
    assert not bool(transfer.check(q_top[None])[0])
    relaxed = _transfer_checker(transfer, np.stack([q_top, q_end]), config)
    assert relaxed.object_margin == pytest.approx(clear - config.lift_slack)
    # ... and the transfer keeps to that clearance all the way.
    assert bool(relaxed.check(out.motion.phase("transfer").trajectory.q).all())
    assert transfer.object_margin == config.object_margin  # the phase's own check is unchanged

    # Much closer than the slack allows, the transfer is refused at its start, with the numbers.
    _, _, near = with_box(0.0825)
    assert not near.success
    assert near.failed_phase == "transfer"
    assert "the start configuration: the held object is" in near.reason


def _palm_frame_shift(result: PlanResult, d_world: np.ndarray) -> torch.Tensor:
    """A world-frame shift ``(3,)`` of the held object at the grasp, in the palm frame."""
    R = np.asarray(result.grasp.T_world_palm, dtype=np.float64)[:3, :3]
    return torch.as_tensor(R.T @ d_world)


def test_the_transfer_checks_the_held_objects_unseen_side():
    from app.planning.motion import phase_checkers

    result, scene = _plan(_box([0.70, -0.45, 0.0], [0.76, -0.39, 0.15]), seed=IK_SEED)
    camera = np.array([1.3, -0.2, 0.9])
    seen = PlanningScene.build(scene.Z_O, scene.Z_E, 0.0, scene.place_region, camera)
    checkers = phase_checkers(result, seen)
    lift, transfer = checkers["lift"].obj, checkers["transfer"].obj
    n = lift.shape[0]
    assert transfer.shape[0] > n and torch.equal(transfer[:n], lift)
    # The added points lie behind the observed ones, seen from the camera.
    T = torch.as_tensor(result.grasp.T_world_palm)
    world = transfer @ T[:3, :3].T + T[:3, 3]
    far = torch.linalg.vector_norm(world - torch.as_tensor(camera), dim=1)
    assert float(far[n:].mean()) > float(far[:n].mean()) + 0.01
    # Without a camera (no shadows) or with no hidden depth: the observed points only.
    assert phase_checkers(result, scene)["transfer"].obj.shape[0] == n
    flat = phase_checkers(result, seen, MotionConfig(hidden_depth_m=0.0))["transfer"].obj
    assert flat.shape[0] == n


def test_an_infeasible_plan_gets_no_motion(planned):
    result, scene, _ = planned
    from dataclasses import replace

    bad = replace(result, feasible=False, reason="no feasible plan: upright violated by 0.1")
    out = build_motion(bad, scene)
    assert not out.success and "infeasible" in out.reason and "upright" in out.reason


def test_a_jump_between_waypoints_is_refused(planned):
    result, scene, _ = planned
    out = build_motion(result, scene, MotionConfig(max_joint_step=1e-4))
    assert not out.success and out.failed_phase == "approach"
    assert "jumps" in out.reason and "rad" in out.reason


def test_a_free_direct_path_is_taken_without_sampling_and_the_timings_add_up(planned):
    _, _, out = planned
    assert out.success
    assert out.path_methods == {"pre_grasp": "direct", "transfer": "direct"}
    for phase in ("pre_grasp", "transfer"):
        assert "sampling" not in out.path_timings[phase]
    steps = {k: v for k, v in out.timings.items() if k != "total"}
    assert set(steps) >= {
        "setup",
        "approach",
        "lift",
        "descend",
        "retreat",
        "pre_grasp",
        "transfer",
        "time_parameterize",
        "other",
    }
    assert all(v >= 0.0 for v in steps.values())
    assert sum(steps.values()) == pytest.approx(out.timings["total"], rel=1e-9)


def _post_scene():
    """A post 0.25 m high halfway between the can and its placement 0.40 m further in +y: the
    held can (lifted to 0.15 m) hits it on the direct joint segment, and so does the open hand
    on the way from the ready pose to the pre-grasp. IK from the ready pose only, so that the
    direct segments stay short and low."""
    Z_E = _box([0.53, -0.02, 0.0], [0.57, 0.02, 0.25], n=3000, seed=2)
    return _plan(Z_E, np.array([0.0, 0.40, 0.005]), restarts=0)


def _dense_valid(checker, path: np.ndarray) -> bool:
    from app.planning.transfer import densify

    return all(checker.check_one(q) for q in densify(path, 0.02))


@pytest.mark.parametrize("vias", [True, False])
def test_a_blocked_direct_path_goes_over_the_post_via_or_through_rrtconnect(vias):
    from app.planning.motion import phase_checkers
    from app.planning.transfer import TransferConfig

    result, scene = _post_scene()
    config = MotionConfig(transfer=TransferConfig(vias=vias))
    out = build_motion(result, scene, config)
    assert out.success, out.reason
    checkers = phase_checkers(result, scene, config)
    for phase in ("pre_grasp", "transfer"):
        assert out.path_methods[phase] == ("via" if vias else "rrtconnect"), phase
        assert "direct" in out.path_timings[phase]  # tried first
        assert ("sampling" in out.path_timings[phase]) == (not vias)
        q = out.motion.phase(phase).trajectory.q
        # The direct segment is blocked (by the one-configuration reference check) ...
        assert not _dense_valid(checkers[phase], np.stack([q[0], q[-1]])), phase
        # ... and the trajectory, which interpolates the checked path, is clear of the post.
        assert _dense_valid(checkers[phase], q), phase


def test_batched_validity_agrees_with_the_one_configuration_check():
    from app.planning.motion import phase_checkers

    result, scene = _post_scene()
    checkers = phase_checkers(result, scene)
    rng = np.random.default_rng(0)
    q_g, q_p = np.asarray(result.grasp.q), np.asarray(result.place.q)
    # Around the grasp, the placement and the line between: many in contact with the can, the
    # wall or the table, some free.
    base = q_g + rng.uniform(0, 1, (300, 1)) * (q_p - q_g)
    Q = base + rng.normal(0.0, 0.25, base.shape)
    for name in ("pre_grasp", "approach", "transfer", "retreat"):
        ch = checkers[name]
        batched = ch.check(Q)
        single = np.array([ch.check_one(q) for q in Q])
        assert np.array_equal(batched, single), name
        assert 0.1 < single.mean() < 0.9, (name, single.mean())


def test_sphere_clearance_has_the_sign_of_the_exact_distance():
    from app.planning.motion import OccupiedClearance

    _, scene = _post_scene()
    occ = OccupiedClearance(scene.sdf)
    rng = np.random.default_rng(1)
    # Points near the wall and the can (where the screen is ambiguous), and far ones, some
    # outside the grid box.
    pts = np.vstack(
        [
            rng.uniform([0.40, -0.10, 0.0], [0.70, 0.10, 0.40], (3000, 3)),
            rng.uniform([0.45, -0.30, 0.0], [0.65, -0.10, 0.20], (2000, 3)),
            rng.uniform([-0.5, -1.0, -0.1], [1.5, 1.0, 1.0], (2000, 3)),
        ]
    )
    need = torch.as_tensor(rng.uniform(0.0, 0.12, 1))
    fast = occ.clearance(torch.as_tensor(pts)[None], need)[0]
    settled = occ.exact_queries  # the points the screen could not decide
    exact = occ.exact(torch.as_tensor(pts)) - need
    free = exact >= 0
    assert torch.equal(fast >= 0, free)
    assert 0.2 < float(free.double().mean()) < 0.9
    assert 0 < settled < len(pts) // 4
    # A bound on the same side of zero, never beyond the exact value.
    tol = 1e-12
    assert bool((fast[free] <= exact[free] + tol).all())
    assert bool((fast[~free] >= exact[~free] - tol).all())


def test_a_plan_without_a_motion_falls_back_to_its_next_alternative():
    from app.planning.motion import build_motion_or_next

    # The best plan places the can under a slab (its descent from above runs into it); its
    # alternative places it where the `planned` fixture does, in the open.
    blocked = np.array([0.15, 0.12, 0.005])
    slab = _box([0.64, -0.14, 0.17], [0.76, -0.02, 0.19], n=3000, seed=3)
    Z_E = np.vstack([_box([0.70, -0.45, 0.0], [0.76, -0.39, 0.15]), slab])
    best, scene = _plan(Z_E, blocked, seed=IK_SEED)
    alt, _ = _plan(Z_E, seed=IK_SEED)
    alone = build_motion(best, scene, MotionConfig())
    assert not alone.success and alone.failed_phase in ("transfer", "descend")

    choice = build_motion_or_next(replace(best, alternatives=(alt,)), scene, MotionConfig())
    assert choice.success and choice.alternative == 1 and choice.plan is alt
    assert choice.motion.success and choice.tried == (alone.reason,)
    assert np.array_equal(choice.motion.motion.phase("descend").trajectory.q[-1], alt.place.q)
    assert "next feasible plan" in choice.reason and alone.reason in choice.reason
    # the failed build's time is part of the motion's, and the steps still add up to it
    steps = {k: v for k, v in choice.motion.timings.items() if k != "total"}
    assert steps["earlier_plans"] > 0.0
    assert sum(steps.values()) == pytest.approx(choice.motion.timings["total"], rel=1e-9)

    # a plan with a motion is its own; one without and no alternative keeps its reason
    ok = build_motion_or_next(alt, scene, MotionConfig())
    assert ok.alternative == 0 and ok.reason == "" and "earlier_plans" not in ok.motion.timings
    none = build_motion_or_next(best, scene, MotionConfig())
    assert not none.success and none.alternative is None and none.plan is best
    assert none.reason == alone.reason and none.tried == (alone.reason,)
    both = build_motion_or_next(replace(best, alternatives=(best,)), scene, MotionConfig())
    assert both.alternative is None and len(both.tried) == 2
    assert "none for its 1 alternative plans either" in both.reason
