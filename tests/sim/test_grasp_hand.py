"""The grasp trials' floating hand is the robot's hand: the same links, shapes, masses, joints,
limits, drives and friction, compared as PhysX built them, shape by shape."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from app.robot.model import HAND_DRIVES, HAND_JOINT_NAMES, HAND_LINK_NAMES, PALM_LINK, hand_q
from app.robot.urdf import default_urdf_path
from app.sim.executor import ExecutorConfig
from app.sim.grasp_hand import (
    CHAIN_JOINTS,
    chain_angles,
    finger_targets,
    grip_targets,
    set_hand_drives,
    write_floating_hand_urdf,
)
from app.sim.grasp_trials import TrialConfig
from app.sim.physx import PhysxConfig, PhysxWorld


def _world(friction: float) -> PhysxWorld:
    return PhysxWorld(PhysxConfig(static_friction=friction, dynamic_friction=friction))


@pytest.fixture(scope="module")
def hands():
    """The iiwa + Reflex as the executor builds it, and the trials' floating hand."""
    ex = ExecutorConfig()
    arm_world = _world(ex.world.physx.static_friction)
    robot = arm_world.load_robot(default_urdf_path(visuals=False))
    set_hand_drives(robot, ex.hand)
    tr = TrialConfig()
    hand_world = _world(tr.drives.link_friction)
    floating = hand_world.load_robot(write_floating_hand_urdf(tr.hand))
    set_hand_drives(floating, tr.drives)
    return robot, floating


def test_the_trial_hand_has_the_robots_links_and_shapes(hands):
    robot, floating = hands
    hand_links = [n for n in robot.link_names if n.startswith("reflex_")]
    assert sorted(hand_links) == sorted(HAND_LINK_NAMES)
    assert sorted(n for n in floating.link_names if n.startswith("reflex_")) == sorted(hand_links)
    n_shapes = 0
    for name in hand_links:
        a, b = robot.link_info(name), floating.link_info(name)
        assert a.mass == pytest.approx(b.mass, rel=1e-6), name
        assert np.allclose(a.com, b.com, atol=1e-7), name
        assert len(a.shapes) == len(b.shapes), name
        for sa, sb in zip(a.shapes, b.shapes, strict=True):
            assert sa.kind == sb.kind, name
            assert np.allclose(sa.dims, sb.dims, atol=1e-7), name
            assert np.allclose(sa.T_link_shape, sb.T_link_shape, atol=1e-6), name
            assert sa.friction == pytest.approx(sb.friction), name
            n_shapes += 1
    assert n_shapes >= 9  # palm box, two swivel hubs, six finger links


def test_the_trial_hand_has_the_robots_joints_limits_and_drives(hands):
    robot, floating = hands
    for name in HAND_JOINT_NAMES:
        a, b = robot.joint_info(name), floating.joint_info(name)
        assert (a.lower, a.upper) == pytest.approx((b.lower, b.upper)), name
        assert np.allclose(a.T_parent_joint, b.T_parent_joint, atol=1e-6), name
        assert np.allclose(a.T_child_joint, b.T_child_joint, atol=1e-6), name
        assert (a.stiffness, a.damping, a.force_limit) == pytest.approx(
            (b.stiffness, b.damping, b.force_limit)
        ), name
    # the drives are the robot model's hand drives
    thumb = robot.joint_info("reflex_proximal_3")
    assert thumb.force_limit == pytest.approx(HAND_DRIVES.thumb_force_limit)
    assert robot.joint_info("reflex_distal_1").force_limit == pytest.approx(
        HAND_DRIVES.finger_force_limit * HAND_DRIVES.distal_force_scale
    )


def test_the_trial_hand_moves_like_the_robots_hand(hands):
    """At the same hand configuration every hand link sits at the same pose in the palm frame."""
    robot, floating = hands
    rng = np.random.default_rng(0)
    for _ in range(3):
        q = hand_q(rng.uniform(0, 1.5), rng.uniform(0, 1.9), rng.uniform(0, 1.4))
        robot.set_qpos(q, HAND_JOINT_NAMES)
        floating.set_qpos(q, HAND_JOINT_NAMES)
        Ta = np.linalg.inv(robot.link_pose(PALM_LINK))
        Tb = np.linalg.inv(floating.link_pose(PALM_LINK))
        for name in HAND_LINK_NAMES:
            pa = Ta @ robot.link_pose(name)
            pb = Tb @ floating.link_pose(name)
            assert np.allclose(pa, pb, atol=1e-5), name


def test_the_chain_holds_any_palm_orientation():
    """The chain's revolute values reproduce a palm orientation (the world-aligned base)."""
    rng = np.random.default_rng(1)
    world = _world(1.0)
    floating = world.load_robot(write_floating_hand_urdf())
    from scipy.spatial.transform import Rotation

    Rs = [*Rotation.random(4, random_state=2).as_matrix(), np.diag([1.0, -1.0, -1.0])]
    Rs.append(Rotation.from_euler("ZYX", [0.3, np.pi / 2, 0.0]).as_matrix())  # gimbal lock
    for R in Rs:
        q = np.r_[rng.uniform(-0.1, 0.1, 3), chain_angles(R)]
        floating.set_qpos(q, CHAIN_JOINTS)
        T = floating.link_pose(PALM_LINK)
        assert np.allclose(T[:3, :3], R, atol=1e-5)
        assert np.allclose(T[:3, 3], q[:3], atol=1e-6)


def test_the_open_flex_is_the_fingers_open_stop():
    from app.robot.model import HAND
    from app.sim.grasp_hand import PROXIMAL_JOINTS, set_hand_drives, set_open_stop

    world = _world(1.0)
    hand = world.load_robot(write_floating_hand_urdf())
    for open_flex, want in ((None, HAND_DRIVES.proximal_open), (-0.2, -0.2)):
        set_hand_drives(hand, open_flex=open_flex)
        for name in PROXIMAL_JOINTS:
            info = hand.joint_info(name)
            assert (info.lower, info.upper) == pytest.approx((want, HAND.proximal_range[1]))
    # A finger pushed outward stops at it: a straight finger driven to spread stays straight.
    set_open_stop(hand, HAND_DRIVES.proximal_open)
    hand.set_targets(np.full(3, -0.2), joint_names=PROXIMAL_JOINTS)
    world.step(200)
    idx = [hand.joint_names.index(n) for n in PROXIMAL_JOINTS]
    assert np.all(hand.qpos()[idx] > -0.01)
    with pytest.raises(ValueError, match="open_flex"):
        set_open_stop(hand, HAND.proximal_range[0] - 0.1)


def test_the_gripper_ramp_closes_smoothly_and_holds():
    closed = (HAND_DRIVES.proximal_close, HAND_DRIVES.distal_close)
    ts = np.linspace(0.0, HAND_DRIVES.grip_s, 50)
    vals = np.array([finger_targets(t, (0.0, 0.0), closed, HAND_DRIVES.close_s) for t in ts])
    assert vals[0, :2] == pytest.approx((0.0, 0.0))
    assert np.all(np.diff(vals[:, 0]) >= -1e-12)
    after = ts >= HAND_DRIVES.close_s
    assert np.allclose(vals[after, :2], closed) and np.allclose(vals[after, 2:], 0.0)
    # the rate is the derivative of the target (velocity feedforward)
    mid = (ts > 0.05) & (ts < HAND_DRIVES.close_s - 0.05)
    num = np.gradient(vals[:, 0], ts)
    assert np.allclose(num[mid], vals[mid, 2], rtol=0.05, atol=0.05)


def test_the_grip_closes_from_the_open_hand_as_the_ramp_does():
    closed = (HAND_DRIVES.proximal_close, HAND_DRIVES.distal_close)
    spread = replace(HAND_DRIVES, proximal_open=-0.2)
    for d in (HAND_DRIVES, spread):
        opened = (d.proximal_open, 0.0)
        assert grip_targets(0.0, d)[:2] == pytest.approx(opened)
        assert grip_targets(d.close_s, d)[:2] == pytest.approx(closed)
        for t in np.linspace(0.0, d.grip_s, 30):
            assert grip_targets(t, d) == pytest.approx(finger_targets(t, opened, closed, d.close_s))


def test_a_hand_variant_for_the_trials_changes_only_its_limits():
    from app.robot.model import HAND
    from app.robot.urdf import joint_limits_from_urdf
    from app.sim.grasp_hand import FloatingHandConfig, floating_hand_urdf

    wide = replace(HAND, proximal_range=(-0.4, HAND.proximal_range[1]))
    base = joint_limits_from_urdf(floating_hand_urdf())
    variant = joint_limits_from_urdf(floating_hand_urdf(FloatingHandConfig(geometry=wide)))
    for name, (lo, hi) in variant.items():
        if name.startswith("reflex_proximal_"):
            assert (lo, hi) == pytest.approx((-0.4, base[name][1]))
        else:
            assert (lo, hi) == base[name]


def test_a_finger_short_of_the_open_flex_by_more_than_the_tolerance_is_blocked():
    tol = HAND_DRIVES.blocked_tol
    spread = HAND_DRIVES.proximal_release
    assert HAND_DRIVES.blocked(np.full(3, spread), spread) == ()
    q = np.array([spread + 0.5 * tol, spread + 1.5 * tol, 0.48])
    assert HAND_DRIVES.blocked(q, spread) == (2, 3)
    assert replace(HAND_DRIVES, blocked_tol=1.0).blocked(q, spread) == ()
