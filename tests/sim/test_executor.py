"""Tests of app/sim/executor.py: pick-and-place motions run with the iiwa + Reflex in SAPIEN.

The plans are built here without the planner: a damped-least-squares IK on the arm's forward
kinematics (numpy, from app.robot.model's joint origins) gives joint trajectories that move the
palm along straight lines: a top grasp across the narrow side of a box, lift, a sideways
transfer, descend, open, retreat.
"""

from __future__ import annotations

import gzip
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from app.bench.failures import classify_failure, release_failure
from app.errors import InputError
from app.robot import model as m
from app.scenes.spec import SceneSpec, scene_from_dict
from app.sim.executor import (
    SETTLE_PHASE,
    ExecutionOutcome,
    ExecutorConfig,
    execute_motion,
    object_motion_from_palms,
    object_motion_from_se2,
)
from app.types import (
    MOTION_PHASES,
    SE2,
    JointTrajectory,
    MotionSegment,
    PickPlaceMotion,
    se2_to_matrix,
)

# --------------------------------------------------------------------------------------------
# Plans without the planner: numpy FK, DLS IK, straight palm lines
# --------------------------------------------------------------------------------------------

_ORIGINS = [j.origin_matrix() for j in m.ARM_JOINTS]
#: Palm normal straight down, palm +x along world -x: the fingers close along world x.
R_DOWN = np.diag([-1.0, 1.0, -1.0])
Q_SEED = np.array([0.0, 0.5, 0.0, -1.6, 0.0, 1.0, 0.0])


def _fk_palm(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(4, 4)`` T_world_palm and ``(6, 7)`` geometric Jacobian (linear; angular) at ``q``."""
    T = np.eye(4)
    axes, points = [], []
    for O, qi in zip(_ORIGINS, q, strict=True):
        T = T @ O
        axes.append(T[:3, 2].copy())
        points.append(T[:3, 3].copy())
        c, s = math.cos(qi), math.sin(qi)
        Rz = np.eye(4)
        Rz[:2, :2] = [[c, -s], [s, c]]
        T = T @ Rz
    T = T @ m.T_LINK7_PALM
    J = np.zeros((6, 7))
    for i, (z, p) in enumerate(zip(axes, points, strict=True)):
        J[:3, i] = np.cross(z, T[:3, 3] - p)
        J[3:, i] = z
    return T, J


def _ik(T_goal: np.ndarray, q0: np.ndarray, iters: int = 200) -> np.ndarray:
    """Damped least squares from ``q0``, with a null-space pull back toward ``q0``."""
    q = np.array(q0, dtype=np.float64)
    for _ in range(iters):
        T, J = _fk_palm(q)
        E = T_goal[:3, :3] @ T[:3, :3].T
        rot = 0.5 * np.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]])
        err = np.concatenate([T_goal[:3, 3] - T[:3, 3], rot])
        if np.linalg.norm(err) < 1e-7:
            break
        dq = J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(6), err)
        dq += (np.eye(7) - np.linalg.pinv(J) @ J) @ (0.05 * (q0 - q))
        q = np.clip(q + dq, 0.95 * m.ARM_Q_MIN, 0.95 * m.ARM_Q_MAX)
    T, _ = _fk_palm(q)
    assert np.linalg.norm(T[:3, 3] - T_goal[:3, 3]) < 1e-4, "test IK did not converge"
    return q


def _palm(x: float, y: float, z: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R_DOWN
    T[:3, 3] = [x, y, z]
    return T


def _timed(qs: np.ndarray, t: np.ndarray) -> JointTrajectory:
    qd = np.gradient(qs, t, axis=0)
    qd[0] = qd[-1] = 0.0
    return JointTrajectory(t=t, q=qs, qd=qd, qdd=np.gradient(qd, t, axis=0))


def _line(T_a: np.ndarray, T_b: np.ndarray, q_a: np.ndarray, duration: float) -> JointTrajectory:
    """The palm on a straight line from ``T_a`` to ``T_b`` (same orientation), smoothstep timing."""
    t = np.linspace(0.0, duration, int(np.ceil(duration / 0.02)) + 1)
    s = t / duration
    s = 3 * s**2 - 2 * s**3
    qs, q = [], q_a
    for v in s:
        T = T_a.copy()
        T[:3, 3] = (1 - v) * T_a[:3, 3] + v * T_b[:3, 3]
        q = _ik(T, q)
        qs.append(q)
    return _timed(np.array(qs), t)


def _top_pick_place(
    grasp_xy: tuple[float, float],
    place_xy: tuple[float, float],
    palm_z: float,
    lift: float,
    close_z: float | None = None,
) -> tuple[PickPlaceMotion, np.ndarray, np.ndarray]:
    """A top pick at ``grasp_xy`` (palm at ``palm_z``; closing at ``close_z`` if given), lift by
    ``lift``, transfer at that height to ``place_xy``, descend, open, retreat 0.10 m up.

    Returns the motion, T_world_palm at the grasp and at the place."""
    zg = palm_z if close_z is None else close_z
    T_g, T_pre = _palm(*grasp_xy, zg), _palm(*grasp_xy, zg + 0.10)
    T_lift, T_over = _palm(*grasp_xy, zg + lift), _palm(*place_xy, zg + lift)
    T_p, T_ret = _palm(*place_xy, palm_z), _palm(*place_xy, palm_z + 0.10)
    q_home = _ik(_palm(*grasp_xy, 0.40), Q_SEED)
    q_pre = _ik(T_pre, q_home)
    t = np.linspace(0.0, 1.5, 76)
    s = t / t[-1]
    s = 3 * s**2 - 2 * s**3
    segs = [
        MotionSegment("pre_grasp", _timed(q_home + s[:, None] * (q_pre - q_home), t), "open", 0)
    ]

    def add(phase: str, tr: JointTrajectory, gripper: str) -> np.ndarray:
        segs.append(MotionSegment(phase, tr, gripper, 0.0))
        return tr.q[-1]

    q = add("approach", _line(T_pre, T_g, q_pre, 1.0), "open")
    q = add("close", JointTrajectory.hold(q, 0.9), "close")
    q = add("lift", _line(T_g, T_lift, q, 1.0), "hold")
    q = add("transfer", _line(T_lift, T_over, q, 2.0), "hold")
    q = add("descend", _line(T_over, T_p, q, 1.0), "hold")
    q = add("open", JointTrajectory.hold(q, 0.5), "open")
    add("retreat", _line(T_p, T_ret, q, 1.0), "open")
    return PickPlaceMotion(segs), T_g, T_p


# --------------------------------------------------------------------------------------------
# The scene: a box to pick (narrow side 6 cm along x), a tall tower beside it
# --------------------------------------------------------------------------------------------

BOX_XY = (0.55, 0.0)
PALM_Z = 0.155  # 5 mm above the 0.15 m box
GOOD_PLACE = (0.55, -0.18)  # 18 cm sideways, away from the tower
BAD_PLACE = (0.55, 0.30)  # beyond the tower: the fingers on the -x side sweep through it


def _scene() -> SceneSpec:
    return scene_from_dict(
        {
            "name": "executor-test",
            "table": {"center": [0.6, 0.0], "size": [0.8, 1.1], "height": 0.0},
            "objects": [
                {"id": "box", "shape": "box", "size": [0.06, 0.09, 0.15], "pose": [*BOX_XY, 0.0]},
                # its +x face at x = 0.51: clear of the box (x >= 0.52), not of the fingers
                # that close on the box's -x face (x 0.504 - 0.52)
                {
                    "id": "tower",
                    "shape": "box",
                    "size": [0.06, 0.06, 0.25],
                    "pose": [0.48, 0.17, 0],
                },
            ],
            "pick": "box",
            "place_region": {"min": [0.3, -0.45], "max": [0.9, 0.45]},
            "target": [*GOOD_PLACE, 0.0],
            "camera": {"model": "d455", "position": [1.3, 0.0, 0.75], "look_at": [0.6, 0, 0]},
        }
    )


@pytest.fixture(scope="module")
def scene() -> SceneSpec:
    return _scene()


@pytest.fixture(scope="module")
def good_plan() -> tuple[PickPlaceMotion, np.ndarray]:
    motion, T_g, T_p = _top_pick_place(BOX_XY, GOOD_PLACE, PALM_Z, lift=0.12)
    return motion, object_motion_from_palms(T_g, T_p)


@pytest.fixture(scope="module")
def good_outcome(scene, good_plan) -> ExecutionOutcome:
    motion, A = good_plan
    return execute_motion(scene, motion, "box", A, record=True, seed=3)


# --------------------------------------------------------------------------------------------
# Tests
# --------------------------------------------------------------------------------------------


def test_test_fk_matches_the_model_frames() -> None:
    # the helper's palm pose at q = 0: straight up, palm 0.36 + 0.42 + 0.40 + 0.126 + 0.05 high
    T, _ = _fk_palm(np.zeros(7))
    assert np.allclose(T[:3, 3], [0.0, 0.0, 1.356], atol=1e-9)
    q = _ik(_palm(0.55, 0.0, PALM_Z), Q_SEED)
    assert np.allclose(_fk_palm(q)[0], _palm(0.55, 0.0, PALM_Z), atol=1e-6)


def test_known_good_plan_grasps_and_places(good_outcome: ExecutionOutcome) -> None:
    out = good_outcome
    assert out.success, out.reason
    assert out.reason == "success"
    assert out.grasp_success and out.place_success
    assert out.collision_free and out.others_undisturbed
    assert out.lift_m > 0.10  # the palm rose 0.12 m
    assert out.position_error_m < 0.01
    assert abs(out.yaw_error_deg) < 3.0
    assert out.tilt_deg < 3.0
    assert out.max_other_displacement_m < 0.005
    # the typed facts the failure kind is made of
    assert out.lifted and out.held_after_lift and out.dropped_phase is None
    assert out.on_target and out.upright and out.first_collision is None
    assert classify_failure(out) == "none"
    # the release: on target when the hand began to open, every finger opened, barely moved
    assert out.on_target_at_open and out.upright_at_open and out.fingers_blocked == ()
    assert out.release_shift_m < 0.01 and abs(out.release_turn_deg) < 3.0
    assert set(out.T_world_others_start) == {"tower"}
    # the tower's settled pose where the motion began: on the table where the scene puts it
    assert np.allclose(out.T_world_others_start["tower"][:3, 3], [0.48, 0.17, 0.0], atol=0.005)
    # the box really moved 18 cm sideways and rests on the table
    d = out.T_world_obj_final[:3, 3] - out.T_world_obj_pick[:3, 3]
    assert d[1] == pytest.approx(-0.18, abs=0.01) and abs(d[2]) < 0.005
    # the fingers held the box during transfer; nothing else was touched
    held = {c.link for c in out.contacts if c.phase == "transfer" and c.body == "box"}
    assert held and all(link.startswith("reflex_") for link in held)
    assert not any(c.body == "tower" for c in out.contacts)
    # phases in order, contiguous, then the final settle
    names = [p.phase for p in out.phases]
    assert names == [*MOTION_PHASES, SETTLE_PHASE]
    for a, b in zip(out.phases, out.phases[1:], strict=False):
        assert b.sim_start_s == pytest.approx(a.sim_end_s)
    assert out.sim_time_s == pytest.approx(out.phases[-1].sim_end_s)
    assert out.sim_time_s == pytest.approx(8.9 + 0.5, abs=1e-6)
    assert out.real_time_factor == pytest.approx(out.sim_time_s / out.wall_time_s)
    print(f"good plan: {out.sim_time_s:.1f} s simulated in {out.wall_time_s:.2f} s wall")


def test_the_hand_lets_go_with_every_finger_at_once(good_outcome: ExecutionOutcome) -> None:
    """The opening ramp starts where each finger is: no finger closes further while the hand
    opens (from the closed targets, the thumb flexed 0.29 rad more as the other fingers let go
    first, and shoved the box)."""
    r = good_outcome.recording
    assert r is not None
    opening = np.flatnonzero(np.array(r.phase) == "open")
    flex = [i for i, n in enumerate(m.HAND_JOINT_NAMES) if "preshape" not in n]
    q = r.hand_q[opening][:, flex]
    assert len(opening) > 5
    assert np.all(q.max(axis=0) - q[0] < 0.02), np.round(q.max(axis=0) - q[0], 3)
    assert np.all(np.abs(q[-1]) < 0.02)  # and it ends open


def test_a_spread_open_hand_opens_and_lets_go_to_its_flex(scene, good_plan) -> None:
    from dataclasses import replace

    motion, A = good_plan
    spread = m.HAND_DRIVES.proximal_spread
    wide = PickPlaceMotion([replace(s, open_flex=spread) for s in motion.segments])
    out = execute_motion(scene, wide, "box", A, record=True, seed=3)
    assert out.success, out.reason
    r = out.recording
    prox = [i for i, n in enumerate(m.HAND_JOINT_NAMES) if "proximal" in n]
    phase = np.array(r.phase)
    before = r.hand_q[phase == "approach"][:, prox]
    assert np.allclose(before, spread, atol=0.01)  # spread on the way in, held at its stop
    assert np.all(r.hand_q[:, prox] > spread - 0.005)
    assert np.allclose(r.hand_q[-1, prox], spread, atol=0.02)  # and open to it again at the end
    # A flex outside the hand's open range is refused, naming the segment.
    bad = PickPlaceMotion([replace(s, open_flex=-0.5) for s in motion.segments])
    with pytest.raises(InputError) as exc:
        execute_motion(scene, bad, "box", A)
    assert exc.value.field == "motion.segments[0].open_flex"


def test_recording_replays_the_run(good_outcome: ExecutionOutcome, good_plan) -> None:
    rec = good_outcome.recording
    assert rec is not None
    k = len(rec.t)
    assert k == pytest.approx(good_outcome.sim_time_s * 30, abs=2)
    assert rec.arm_q.shape == (k, 7) and rec.hand_q.shape == (k, 8)
    assert rec.T_world_obj.shape == (k, 2, 4, 4) and rec.object_ids == ("box", "tower")
    assert np.all(np.diff(rec.t) > 0) and len(rec.phase) == k
    # the arm tracked its plan: the recorded start is the plan's start, the end its end
    motion, _ = good_plan
    assert np.abs(rec.arm_q[0] - motion.segments[0].trajectory.q[0]).max() < 0.02
    assert np.abs(rec.arm_q[-1] - motion.segments[-1].trajectory.q[-1]).max() < 0.02
    # fingers flexed onto the box while lifting (the 6 cm box leaves them little travel),
    # open again at the end
    lift = np.array([p == "lift" for p in rec.phase])
    assert rec.hand_q[lift][-1, 2:].max() > 0.05 and np.abs(rec.hand_q[-1, 2:]).max() < 0.02
    box = rec.object_ids.index("box")
    assert np.allclose(rec.T_world_obj[-1, box], good_outcome.T_world_obj_final, atol=2e-3)
    assert rec.T_world_obj[lift][:, box, 2, 3].max() > 0.10


def test_same_seed_same_outcome(scene, good_plan, good_outcome) -> None:
    motion, A = good_plan
    again = execute_motion(scene, motion, "box", A, seed=3)
    assert np.array_equal(again.T_world_obj_final, good_outcome.T_world_obj_final)
    assert again.reason == good_outcome.reason
    # with pose jitter the seed decides where the objects start: a few mm off, still a success
    cfg = ExecutorConfig(pose_jitter_m=0.003, pose_jitter_yaw=0.02)
    jit = execute_motion(scene, motion, "box", A, config=cfg, seed=7)
    shift = np.linalg.norm(jit.T_world_obj_pick[:2, 3] - good_outcome.T_world_obj_pick[:2, 3])
    assert 1e-4 < shift < 0.015
    assert jit.success, jit.reason


def test_hand_through_a_neighbour_during_transfer_fails_naming_the_contact(scene) -> None:
    motion, T_g, T_p = _top_pick_place(BOX_XY, BAD_PLACE, PALM_Z, lift=0.08)
    out = execute_motion(scene, motion, "box", object_motion_from_palms(T_g, T_p))
    assert out.grasp_success  # the box itself was lifted fine
    assert not out.success and not out.collision_free
    hits = [c for c in out.collisions if c.phase == "transfer" and c.body == "tower"]
    assert hits, out.reason
    hand = set(m.HAND_LINK_NAMES)
    assert all(c.link in hand for c in hits)
    first = hits[0]
    assert (
        first.impulse > 0.0
        and first.t_first >= out.phases[MOTION_PHASES.index("transfer")].sim_start_s
    )
    assert f"{first.link} touched tower during transfer" in out.reason
    assert out.reason.startswith("collision: ")
    # and the tower was shoved out of place
    assert out.other_displacements_m["tower"] > 0.02 and not out.others_undisturbed
    assert "tower was moved" in out.reason
    assert out.first_collision is not None and out.first_collision.kind == "robot"
    assert out.first_collision.phase == "transfer"
    assert classify_failure(out) == "arm_collision"


def test_closing_above_the_object_is_a_failed_grasp(scene) -> None:
    # the fingertips (0.126 m below the palm) end above the 0.15 m box top
    motion, T_g, T_p = _top_pick_place(BOX_XY, GOOD_PLACE, PALM_Z, lift=0.12, close_z=0.30)
    out = execute_motion(scene, motion, "box", object_motion_from_palms(T_g, T_p))
    assert not out.grasp_success and not out.place_success and not out.success
    assert abs(out.lift_m) < 0.01
    assert "grasp failed: box rose" in out.reason and "needs > 5.0 cm" in out.reason
    assert not out.lifted and out.dropped_phase is None
    assert classify_failure(out) == "not_lifted"


def test_wrong_planned_yaw_fails_the_place(scene, good_plan) -> None:
    motion, _ = good_plan
    # the plan claims a 30 deg turn about the box's vertical that the motion does not make
    A = object_motion_from_se2(SE2(*BOX_XY, 0.0), SE2(*GOOD_PLACE, math.radians(30.0)))
    out = execute_motion(scene, motion, "box", A)
    assert out.grasp_success and not out.place_success
    assert out.yaw_error_deg == pytest.approx(-30.0, abs=3.0)
    assert out.position_error_m < 0.01  # turned about its centre: the position still agrees
    assert "yaw off by" in out.reason
    assert out.lifted and out.held_after_lift and out.upright and not out.on_target
    assert classify_failure(out) == "placed_off_target"
    # off by the plan's yaw before the hand opened: the carry's failure, not the release's
    assert out.on_target_at_open is False and out.upright_at_open and out.fingers_blocked == ()
    assert not release_failure(classify_failure(out), out.on_target_at_open, out.upright_at_open)


def test_a_turn_that_leaves_the_box_looking_the_same_is_no_yaw_error(scene, good_plan) -> None:
    """The box (6 x 9 cm) looks the same turned by 180 deg: a plan that claims that turn, which
    the motion does not make, places it; the yaw error is taken to the nearest equivalent yaw."""
    motion, _ = good_plan
    A = object_motion_from_se2(SE2(*BOX_XY, 0.0), SE2(*GOOD_PLACE, math.radians(180.0)))
    out = execute_motion(scene, motion, "box", A)
    assert out.place_success and out.on_target, out.reason
    assert abs(out.yaw_error_deg) < 3.0


def test_object_motion_helpers() -> None:
    T_g = se2_to_matrix(0.5, 0.1, 0.3, 0.2) @ np.diag([1.0, -1.0, -1.0, 1.0])
    T_p = se2_to_matrix(0.6, -0.1, 1.0, 0.25) @ np.diag([1.0, -1.0, -1.0, 1.0])
    A = object_motion_from_palms(T_g, T_p)
    assert np.allclose(A @ T_g, T_p)
    # an object held rigidly in the palm follows it
    T_palm_obj = se2_to_matrix(0.01, 0.0, 0.2, -0.05)
    assert np.allclose(A @ (T_g @ T_palm_obj), T_p @ T_palm_obj)
    # SE(2): the pick point goes to the place point, turned by the yaw change
    A2 = object_motion_from_se2(SE2(0.5, 0.1, 0.2), SE2(0.7, -0.2, 0.9))
    assert np.allclose(A2 @ [0.5, 0.1, 0.05, 1.0], [0.7, -0.2, 0.05, 1.0])
    assert math.atan2(A2[1, 0], A2[0, 0]) == pytest.approx(0.7)
    with pytest.raises(InputError, match="T_world_palm_grasp"):
        object_motion_from_palms(np.eye(3), T_p)


def test_bad_inputs_name_the_field(scene, good_plan) -> None:
    motion, A = good_plan
    with pytest.raises(InputError, match="pick_id") as e:
        execute_motion(scene, motion, "mug", A)
    assert "box, tower" in str(e.value)
    with pytest.raises(InputError, match="object_motion"):
        execute_motion(scene, motion, "box", np.eye(4) * 2.0)
    segs = list(motion.segments)
    with pytest.raises(InputError, match=r"segments\[1\].phase"):
        execute_motion(scene, PickPlaceMotion([segs[1], segs[0], *segs[2:]]), "box", A)
    with pytest.raises(InputError, match="lacks the phase"):
        execute_motion(scene, PickPlaceMotion(segs[:2]), "box", A)
    jumpy = MotionSegment(
        "transfer", JointTrajectory.hold(segs[4].trajectory.q[0] + 0.3, 1.0), "hold", 0
    )
    with pytest.raises(InputError, match=r"segments\[4\].trajectory.q"):
        execute_motion(scene, PickPlaceMotion([*segs[:4], jumpy, *segs[5:]]), "box", A)
    q_bad = segs[0].trajectory.q.copy()
    q_bad[10, 3] = 2.5  # joint 4 beyond 120 deg
    tr = JointTrajectory(segs[0].trajectory.t, q_bad, segs[0].trajectory.qd, segs[0].trajectory.qdd)
    with pytest.raises(InputError, match="lbr_iiwa_joint_4"):
        execute_motion(
            scene, PickPlaceMotion([MotionSegment("pre_grasp", tr, "open", 0), *segs[1:]]), "box", A
        )
    bad_grip = MotionSegment("close", segs[2].trajectory, "squeeze", 0.0)
    with pytest.raises(InputError, match=r"segments\[2\].gripper"):
        execute_motion(scene, PickPlaceMotion([*segs[:2], bad_grip, *segs[3:]]), "box", A)
    with pytest.raises(InputError, match=r"truth.objects\[0\].id"):
        execute_motion(
            scene, motion, "box", A, truth={"objects": [{"id": "mug", "T_world_obj": np.eye(4)}]}
        )
    with pytest.raises(InputError, match="no ground-truth pose"):
        execute_motion(
            scene, motion, "box", A, truth={"objects": [{"id": "box", "T_world_obj": np.eye(4)}]}
        )


def test_truth_poses_place_the_world(scene, good_plan) -> None:
    # a rendered capture's truth: the box 8 mm further in +y than the scene file says, the
    # tower turned; the executor's world starts from these poses
    motion, A = good_plan
    T_box = se2_to_matrix(BOX_XY[0], BOX_XY[1] + 0.008, 0.0)
    T_tower = se2_to_matrix(0.48, 0.17, 0.4)
    truth = {
        "objects": [
            {"id": "box", "T_world_obj": T_box.tolist()},
            {"id": "tower", "T_world_obj": T_tower.tolist()},
        ]
    }
    cfg = ExecutorConfig(settle_before_s=0.1)
    out = execute_motion(scene, motion, "box", A, truth=truth, config=cfg)
    assert np.allclose(out.T_world_obj_pick[:3, 3], T_box[:3, 3], atol=2e-3)
    assert np.allclose(out.T_world_obj_predicted, A @ out.T_world_obj_pick)
    assert out.success, out.reason
    assert out.T_world_obj_final[1, 3] == pytest.approx(GOOD_PLACE[1] + 0.008, abs=0.01)


# --------------------------------------------------------------------------------------------
# A sequence in one world
# --------------------------------------------------------------------------------------------


def _chained(motion: PickPlaceMotion, q_from: np.ndarray) -> PickPlaceMotion:
    """``motion`` with its pre_grasp replaced by a smooth joint move from ``q_from``."""
    q_pre = motion.segments[0].trajectory.q[-1]
    t = np.linspace(0.0, 2.0, 101)
    s = t / t[-1]
    s = 3 * s**2 - 2 * s**3
    pre = MotionSegment("pre_grasp", _timed(q_from + s[:, None] * (q_pre - q_from), t), "open", 0)
    return PickPlaceMotion([pre, *motion.segments[1:]])


def test_a_sequence_runs_task_after_task_in_one_world(scene, good_plan) -> None:
    from app.sim.executor import SequenceStep, execute_sequence

    motion1, A1 = good_plan
    back, T_g, T_p = _top_pick_place(GOOD_PLACE, BOX_XY, PALM_Z, lift=0.12)
    end1 = motion1.segments[-1].trajectory.q[-1]
    steps = [
        SequenceStep(motion1, "box", A1),
        SequenceStep(_chained(back, end1), "box", object_motion_from_palms(T_g, T_p)),
    ]
    out = execute_sequence(scene, steps, seed=3)
    assert out.success, out.reason
    assert len(out.tasks) == 2 and all(t.success for t in out.tasks)
    # The second task started where the first left the box: 18 cm sideways, and brought it back.
    assert out.tasks[1].T_world_obj_pick[1, 3] == pytest.approx(-0.18, abs=0.01)
    assert out.tasks[1].T_world_obj_final[:2, 3] == pytest.approx(list(BOX_XY), abs=0.01)
    assert out.untouched_undisturbed and set(out.untouched_displacements_m) == {"tower"}
    assert out.max_untouched_displacement_m < 0.005
    # Motions that do not chain are refused before anything runs, naming the step.
    with pytest.raises(InputError) as exc:
        execute_sequence(scene, [steps[0], SequenceStep(back, "box", A1)])
    assert exc.value.field == "steps[1].motion" and "chain" in str(exc.value)
    with pytest.raises(InputError) as exc:
        execute_sequence(scene, [steps[0], SequenceStep(motion1, "nothing", A1)])
    assert exc.value.field == "steps[1].pick_id"


def test_an_object_the_hand_does_not_let_go_of_is_not_placed(scene, good_plan) -> None:
    """The x/y and yaw of an object carried off by the retreat can still be on target: the
    object must end at the planned height (released), or the place fails."""
    import dataclasses

    motion, A = good_plan
    kept = [
        dataclasses.replace(seg, gripper="hold") if seg.gripper == "open" and i > 2 else seg
        for i, seg in enumerate(motion.segments)
    ]
    assert kept != list(motion.segments)
    out = execute_motion(scene, dataclasses.replace(motion, segments=tuple(kept)), "box", A)
    assert out.grasp_success and not out.place_success
    assert not out.released and out.height_error_m > 0.05
    assert "the open hand did not let go of it" in out.reason
    assert not out.on_target and classify_failure(out) == "placed_off_target"
    # put down on target, then carried off by a hand that never opened: the release's failure
    assert out.on_target_at_open and out.fingers_blocked  # the closed fingers stayed shut
    assert release_failure(classify_failure(out), out.on_target_at_open, out.upright_at_open)


def test_a_placed_object_is_released_at_its_planned_height(good_outcome) -> None:
    assert good_outcome.released and abs(good_outcome.height_error_m) < 0.02


RELEASE_FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "release_blocked"


def test_a_finger_the_object_stops_at_the_release_backs_off_and_opens_again(tmp_path) -> None:
    """The brick of gen-s0-057, picked from the top (``tests/fixtures/release_blocked``, made
    by ``scripts/make_release_fixture.py``): when the hand opens at the placement, finger 1
    lies across the brick's top and the brick stops it. The retreat holds the fingers, backs the
    palm off and opens again, and the brick stays where it was put; opened in place, the finger
    drags it off in the retreat."""
    from app.plan_file import read_plan
    from app.scenes.spec import load_scene

    spec = load_scene(RELEASE_FIXTURE / "scene.yaml")
    (tmp_path / "plan.json").write_bytes(
        gzip.decompress((RELEASE_FIXTURE / "plan.json.gz").read_bytes())
    )
    plan = read_plan(tmp_path / "plan.json")
    retreat = plan.motion.phase("retreat")
    assert retreat.backoff_t is not None and 0.0 < retreat.backoff_t < retreat.trajectory.duration
    truth = json.loads((RELEASE_FIXTURE / "truth.json").read_text())
    args = (spec, plan.motion, plan.pick_id, plan.T_move)
    out = execute_motion(*args, truth=truth)
    assert out.grasp_success and out.fingers_blocked and out.release_backoff
    assert out.place_success and out.success, out.reason
    config = ExecutorConfig(hand=replace(m.HAND_DRIVES, release_backoff_m=0.0))
    opened_in_place = execute_motion(*args, truth=truth, config=config)
    assert opened_in_place.fingers_blocked and not opened_in_place.release_backoff
    assert not opened_in_place.place_success and opened_in_place.on_target_at_open
    assert release_failure(
        classify_failure(opened_in_place),
        opened_in_place.on_target_at_open,
        opened_in_place.upright_at_open,
    )
