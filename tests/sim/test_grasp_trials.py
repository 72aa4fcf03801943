"""Simulated Reflex grasp trials (SAPIEN, CPU PhysX): the named acceptance tests."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import trimesh

from app.errors import InputError
from app.robot.model import HAND, HAND_DRIVES
from app.sim.grasp_hand import HAND_JOINTS, PALM_LINK, FloatingHandConfig, floating_hand_urdf
from app.sim.grasp_trials import REASONS, TrialConfig, run_trial

BOX_SIZE = (0.06, 0.09, 0.15)  # narrow side along x


def _box() -> list[trimesh.Trimesh]:
    box = trimesh.creation.box(BOX_SIZE)
    box.apply_translation((0.0, 0.0, BOX_SIZE[2] / 2))  # object frame: bottom-face centre
    return [box]


def _object_pose() -> np.ndarray:
    T = np.eye(4)
    T[:2, 3] = (0.6, 0.0)
    return T


def _top_palm(x: float, y: float, z: float, yaw: float = 0.0) -> np.ndarray:
    """Palm pointing down (+z palm = -z world), palm x (thumb -> fingers) at ``yaw``."""
    T = np.eye(4)
    T[:3, 0] = (np.cos(yaw), np.sin(yaw), 0.0)
    T[:3, 2] = (0.0, 0.0, -1.0)
    T[:3, 1] = np.cross(T[:3, 2], T[:3, 0])
    T[:3, 3] = (x, y, z)
    return T


def test_top_grasp_across_narrow_side_of_box_succeeds():
    # fingers close along palm x = world x, across the 0.06 m side; palm 1 cm above the top
    r = run_trial(_box(), _object_pose(), _top_palm(0.6, 0.0, BOX_SIZE[2] + 0.01), 0.0)
    assert r.success, r
    assert r.reason == "success"
    assert r.rise_m > 0.12  # lifted with the hand (0.15 m)
    assert not r.pushed and not r.hit_table and r.held


def test_grasp_10cm_off_object_fails():
    r = run_trial(_box(), _object_pose(), _top_palm(0.7, 0.0, BOX_SIZE[2] + 0.01), 0.0)
    assert not r.success
    assert r.reason == "not_lifted"
    assert abs(r.rise_m) < 0.01


def test_side_approach_through_the_object_is_labelled_pushed():
    # The box turned so its 0.06 m side is along world y (the open fingers straddle it); a
    # side approach along +x aimed 4.5 cm past the near face (x = 0.555) shoves the box.
    T_obj = _object_pose()
    T_obj[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    T = np.eye(4)
    T[:3, 2] = (1.0, 0.0, 0.0)
    T[:3, 0] = (0.0, 1.0, 0.0)
    T[:3, 1] = np.cross(T[:3, 2], T[:3, 0])
    T[:3, 3] = (0.6, 0.0, 0.08)
    r = run_trial(_box(), T_obj, T, 0.0)
    assert not r.success
    assert r.reason == "pushed"
    assert r.pushed and r.push_m > TrialConfig().push_limit_m


def test_hand_overlapping_object_at_pregrasp_fails_fast():
    # fingers 1/2 and thumb straddle world y (palm x = y) across the 0.09 m side, palm pressed
    # 6 cm into the box top: at the pre-grasp pose the open fingers already cut into it
    r = run_trial(_box(), _object_pose(), _top_palm(0.6, 0.0, 0.05, np.pi / 4), 0.0)
    assert r.reason in ("pregrasp_collision", "pushed", "hit_table")
    assert not r.success


def test_reason_codes_and_input_errors():
    assert REASONS[0] == "success"
    with pytest.raises(InputError):
        run_trial(_box(), _object_pose(), _top_palm(0.6, 0.0, 0.16), 2.0)
    with pytest.raises(InputError):
        run_trial(_box(), _object_pose(), np.zeros((4, 4)), 0.0)


def test_floating_hand_urdf_has_reflex_joints_and_no_visuals():
    text = floating_hand_urdf()
    for j in HAND_JOINTS:
        assert f'joint name="{j}"' in text
    assert f'link name="{PALM_LINK}"' in text
    assert "<visual" not in text and "<mesh" not in text


def test_a_grasp_that_holds_through_the_carry_is_a_success_with_no_slip():
    r = run_trial(_box(), _object_pose(), _top_palm(0.6, 0.0, BOX_SIZE[2] + 0.01), 0.0)
    assert r.success and r.carried
    assert r.slip_m < TrialConfig().slip_tol_m and r.slip_deg < TrialConfig().slip_tol_deg
    # and from the planned grasp to the end it stayed where the placement expects it
    assert r.grasp_shift_m < TrialConfig().grasp_shift_tol_m
    assert r.grasp_shift_deg < TrialConfig().grasp_shift_tol_deg
    # the carry moved the object 0.3 m sideways after the 0.15 m lift
    moved = np.linalg.norm(r.T_world_obj_final[:2, 3] - _object_pose()[:2, 3])
    assert moved == pytest.approx(TrialConfig().carry_m, abs=0.02)


def test_a_grasp_that_lifts_but_slips_in_the_carry_is_a_failure_with_its_slip():
    # A heavy, slippery box: the grip lifts it, the carry's accelerations make it slide.
    r = run_trial(
        _box(),
        _object_pose(),
        _top_palm(0.6, 0.0, BOX_SIZE[2] + 0.01),
        0.0,
        object_density=6000.0,
        object_friction=(0.3, 0.25),
    )
    assert r.rise_m > TrialConfig().success_rise_m  # it was lifted
    assert r.carried and not r.success
    assert r.reason in ("slipped", "dropped_in_carry")
    assert r.slip_m > TrialConfig().slip_tol_m  # measured, not only labelled


def test_a_grasp_that_turns_the_object_in_the_fingers_is_labelled_shifted():
    # A slim box (3 cm across) and the palm turned 0.5 rad from its faces: the closing fingers
    # square it up, so it is lifted and carried without slip, but it now sits ~30 deg from the
    # pose the placement was planned with.
    slim = (0.03, 0.09, 0.15)
    box = trimesh.creation.box(slim)
    box.apply_translation((0.0, 0.0, slim[2] / 2))
    cfg = TrialConfig()
    r = run_trial([box], _object_pose(), _top_palm(0.6, 0.0, slim[2] + 0.01, 0.5), 0.0)
    assert r.rise_m > cfg.success_rise_m and r.carried and r.held
    assert r.slip_deg < cfg.slip_tol_deg  # it did not slip in the carry
    assert not r.success and r.reason == "shifted"
    assert r.grasp_shift_deg > 20.0  # measured, not only labelled
    # the same box grasped square to its faces is a success
    r = run_trial([box], _object_pose(), _top_palm(0.6, 0.0, slim[2] + 0.01), 0.0)
    assert r.success and r.grasp_shift_deg < cfg.grasp_shift_tol_deg


def test_a_hand_that_presses_on_a_neighbour_fails_the_trial():
    # A second box right where fingers 1 and 2 come down (world +x of the grasped box).
    T_n = _object_pose()
    T_n[0, 3] += 0.06
    r = run_trial(
        _box(),
        _object_pose(),
        _top_palm(0.6, 0.0, BOX_SIZE[2] + 0.01),
        0.0,
        neighbours=[(_box(), T_n)],
    )
    assert not r.success
    assert r.reason in ("hit_neighbour", "pregrasp_collision", "pushed")


def test_neighbours_stand_until_the_lift_and_the_carry_goes_without_them():
    # A heavy block 3 cm beyond the fingers, where the trial's straight carry (world +x, at the
    # lift's height) would sweep the held box into it (with it standing, the box slipped 1.8 cm
    # in the hand). The arm's transfer is planned around the scene, the trial's straight carry
    # is not: neighbours count up to the lift, and the carry goes without them.
    size = (0.2, 0.4, 0.5)
    block = trimesh.creation.box(size)
    block.apply_translation((0.0, 0.0, size[2] / 2))
    T_block = _object_pose()
    T_block[0, 3] += 0.05 + 0.03 + size[0] / 2
    palm = _top_palm(0.6, 0.0, BOX_SIZE[2] + 0.01)
    alone = run_trial(_box(), _object_pose(), palm, 0.0, carry_heading=0.0)
    beside = run_trial(
        _box(), _object_pose(), palm, 0.0, carry_heading=0.0, neighbours=[([block], T_block)]
    )
    assert alone.success, alone
    assert beside.success and not beside.hit_neighbour, beside
    assert beside.slip_m < 0.005


def _cylinder(diameter: float, height: float = 0.15) -> list[trimesh.Trimesh]:
    c = trimesh.creation.cylinder(radius=diameter / 2, height=height, sections=32)
    c.apply_translation((0.0, 0.0, height / 2))
    return [c]


def test_a_grasp_the_open_hand_cannot_let_go_of_is_labelled_not_released():
    # A light can 78 mm across, wider than the straight open hand's 74 mm: the fingers slide
    # down over it and hold it through the carry; a hand that released straight would still
    # press on it, and the retreat carries it off. A 66 mm can is let go of where it was put
    # down.
    cfg = TrialConfig(drives=replace(HAND_DRIVES, proximal_release=HAND_DRIVES.proximal_open))
    palm = _top_palm(0.6, 0.0, 0.15 + 0.03)
    wide = run_trial(_cylinder(0.078), _object_pose(), palm, 0.0, cfg, object_density=100.0)
    assert wide.carried and wide.release_ran and not wide.released and not wide.success
    assert wide.reason == "not_released"
    assert wide.release_rise_m > 0.05  # measured: it rose with the retreating hand
    slim = run_trial(_cylinder(0.066), _object_pose(), palm, 0.0, cfg, object_density=100.0)
    assert slim.success and slim.release_ran and slim.released
    assert abs(slim.release_rise_m) < cfg.release_height_tol_m
    # put down where the carry ended, on the table
    moved = np.linalg.norm(slim.T_world_obj_final[:2, 3] - _object_pose()[:2, 3])
    assert moved == pytest.approx(cfg.carry_m, abs=0.02)
    assert abs(slim.T_world_obj_final[2, 3]) < 0.01


def test_the_release_opens_spread_and_lets_go_of_the_wide_can():
    # The trial releases as the executor does, spread (HAND_DRIVES.proximal_release), whatever
    # the hand opened to before the grasp: the 78 mm can above, grasped with the straight hand,
    # stays where it was put down.
    cfg = TrialConfig()
    assert cfg.drives.proximal_release == HAND_DRIVES.proximal_spread
    palm = _top_palm(0.6, 0.0, 0.15 + 0.03)
    r = run_trial(_cylinder(0.078), _object_pose(), palm, 0.0, cfg, object_density=100.0)
    assert r.carried and r.release_ran and r.released and r.success
    assert abs(r.release_rise_m) < cfg.release_height_tol_m
    # and it stays where it was put down
    assert r.release_move_m < cfg.release_move_tol_m
    assert r.release_turn_deg < cfg.release_turn_tol_deg


def test_a_grasp_whose_release_flings_the_object_is_labelled_knocked():
    # A brick grasp of the benchmark (generated scene gen-s0-017, the joint plan of a model
    # trained on the per-grasp data): held through the carry; opening in place, the fingers
    # throw it off the table (1.4-2.7 m away in the runs made: CPU PhysX differs between
    # processes). The release's rise alone does not see it (the brick fell, it did not rise),
    # so this was a success before the release had to leave the object where it was put down.
    # A finger is stopped by the brick there: the release with its back-off lets go of it.
    from app.objects.library import build_object, preset

    model = build_object(preset("duplo_2x4"))
    T_obj = np.array(
        [
            [-0.301537, 0.953455, 0.0, 0.5071],
            [-0.953455, -0.301537, -0.000001, -0.2561],
            [-0.000001, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )
    T_palm = np.array(
        [
            [-0.79374, 0.606572, 0.045232, 0.511654],
            [0.607987, 0.788977, 0.088695, -0.249745],
            [0.018113, 0.097902, -0.995031, 0.134041],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )

    def trial(cfg: TrialConfig):
        return run_trial(
            model.collision,
            T_obj,
            T_palm,
            1.118434,
            cfg,
            object_density=model.density,
            carry_heading=1.592464,
            carry_turn_sign=1.0,
        )

    cfg = TrialConfig(drives=replace(HAND_DRIVES, release_backoff_m=0.0))
    r = trial(cfg)
    assert r.carried and r.release_ran and r.released  # let go of: it did not rise
    assert r.reason == "knocked" and not r.success
    assert r.release_move_m > cfg.release_move_tol_m
    assert r.release_move_m > 0.5  # thrown, not nudged
    assert r.release_backoff_m == 0.0
    r = trial(TrialConfig())
    assert r.release_backoff_m == HAND_DRIVES.release_backoff_m  # a finger was stopped
    assert r.success and r.release_move_m < 0.01


def test_the_trial_puts_down_where_the_planner_places_and_judges_as_the_executor():
    from app.planning.planner import PlannerConfig
    from app.sim.executor import ExecutorConfig

    cfg = TrialConfig()
    assert cfg.release_height_m == PlannerConfig().place_lift
    assert cfg.release_height_tol_m == ExecutorConfig().place_height_tol_m
    assert cfg.release_move_tol_m == ExecutorConfig().place_position_tol_m
    assert cfg.release_turn_tol_deg == ExecutorConfig().place_yaw_tol_deg
    # The executor's solver: a label is made with the contacts an executed carry has.
    px = ExecutorConfig().world.physx
    assert (cfg.timestep, cfg.position_iterations, cfg.velocity_iterations) == (
        px.timestep,
        px.position_iterations,
        px.velocity_iterations,
    )
    # codes of older data unchanged: the newer reasons come last
    assert REASONS.index("not_released") == 11 and REASONS[-1] == "knocked"


def test_a_spread_open_hand_lets_go_of_what_the_straight_hand_carries_off():
    # The 78 mm can of the test above, the hand opening its fingers to -0.2 rad (its open stop):
    # the fingers clear it at the release and it stays where it was put down.
    geometry = replace(HAND, proximal_range=(-0.2, HAND.proximal_range[1]))
    cfg = replace(
        TrialConfig(),
        hand=FloatingHandConfig(geometry=geometry),
        drives=replace(HAND_DRIVES, proximal_open=-0.2),
    )
    palm = _top_palm(0.6, 0.0, 0.15 + 0.03)
    r = run_trial(_cylinder(0.078), _object_pose(), palm, 0.0, cfg, object_density=100.0)
    assert r.carried and r.release_ran and r.released and r.success
    assert abs(r.release_rise_m) < cfg.release_height_tol_m
