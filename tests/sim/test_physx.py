"""Tests of the SAPIEN adapter app/sim/physx.py (CPU PhysX, no renderer)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from app.errors import InputError
from app.sim.physx import PhysxConfig, PhysxWorld


def _T(x: float, y: float, z: float, yaw: float = 0.0) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = [x, y, z]
    return T


def test_box_dropped_on_table_settles_at_the_right_height() -> None:
    world = PhysxWorld()
    world.add_ground()
    table_top = 0.40
    world.add_static_box("table", [0.4, 0.5, table_top / 2], _T(0.6, 0.0, table_top / 2))
    size = np.array([0.06, 0.09, 0.15])
    box_mesh = trimesh.creation.box(size)  # centred at its origin
    box = world.add_rigid("box", [box_mesh], _T(0.6, 0.1, table_top + 0.2, yaw=0.3))
    assert box.mass == pytest.approx(500.0 * np.prod(size), rel=1e-3)
    world.step(360)  # 1.5 s
    T = world.body_pose(box)
    assert T[2, 3] == pytest.approx(table_top + size[2] / 2, abs=2e-3)
    assert abs(T[0, 3] - 0.6) < 5e-3 and abs(T[1, 3] - 0.1) < 5e-3
    assert T[2, 2] == pytest.approx(1.0, abs=1e-3)  # still upright
    assert world.time == pytest.approx(360 / 240)
    pairs = world.contact_pairs()
    assert any({a, b} == {"box", "table"} and imp > 0.0 for a, b, imp in pairs)
    assert not any("ground" in (a, b) for a, b, _ in pairs)


def test_contacts_involving_some_bodies_are_those_of_all_contacts_with_them() -> None:
    world = PhysxWorld()
    world.add_static_box("table", [0.5, 0.5, 0.2], _T(0.0, 0.0, 0.2))
    for i, (x, z) in enumerate(((-0.2, 0.43), (0.0, 0.43), (0.2, 0.43), (0.2, 0.49))):
        world.add_rigid(f"box{i}", [trimesh.creation.box((0.06, 0.06, 0.06))], _T(x, 0.0, z))
    world.step(120)  # box3 rests on box2, the others on the table
    every = world.contacts()
    assert {(c.name_a, c.name_b) for c in every} >= {("box0", "table"), ("box2", "box3")}
    for names in ({"box2"}, {"box0", "box3"}, {"nothing"}):
        mine = world.contacts(involving=names)
        assert mine == [c for c in every if c.name_a in names or c.name_b in names]
    assert world.contact_pairs(involving={"box3"}) == [
        (c.name_a, c.name_b, c.impulse) for c in every if "box3" in (c.name_a, c.name_b)
    ]
    assert all(c.n_points > 0 for c in every)


def test_multi_piece_body_and_ground_height() -> None:
    world = PhysxWorld(PhysxConfig(gravity=(0.0, 0.0, -9.81)))
    world.add_ground(height=0.1)
    a = trimesh.creation.box((0.1, 0.1, 0.02))
    a.apply_translation([0, 0, 0.01])  # bottom face at the object origin
    b = trimesh.creation.box((0.02, 0.02, 0.1))
    b.apply_translation([0, 0, 0.07])
    body = world.add_rigid("tee", [a, b], _T(0.0, 0.0, 0.3), density=800.0)
    world.step(360)
    assert world.body_pose(body)[2, 3] == pytest.approx(0.1, abs=2e-3)


def test_set_body_pose_and_kinematic() -> None:
    world = PhysxWorld(PhysxConfig(gravity=(0.0, 0.0, 0.0)))
    box = world.add_rigid("box", [trimesh.creation.box((0.1, 0.1, 0.1))], _T(0, 0, 1))
    pusher = world.add_rigid(
        "pusher", [trimesh.creation.box((0.05, 0.05, 0.05))], _T(1, 0, 1), kinematic=True
    )
    T_new = _T(0.2, -0.1, 0.5, yaw=1.0)
    world.set_body_pose(box, T_new)
    np.testing.assert_allclose(world.body_pose(box), T_new, atol=1e-6)
    world.step(10)
    np.testing.assert_allclose(world.body_pose(box), T_new, atol=1e-5)  # zero gravity
    world.move_kinematic(pusher, _T(0.9, 0, 1))
    world.step(1)
    assert world.body_pose(pusher)[0, 3] == pytest.approx(0.9, abs=1e-5)


def test_user_errors() -> None:
    world = PhysxWorld()
    world.add_static_box("table", [0.1, 0.1, 0.1], np.eye(4))
    with pytest.raises(InputError, match="already exists"):
        world.add_static_box("table", [0.1, 0.1, 0.1], np.eye(4))
    with pytest.raises(InputError, match="at least one"):
        world.add_rigid("x", [], np.eye(4))
    with pytest.raises(InputError, match="rotation"):
        world.add_rigid("y", [trimesh.creation.box((0.1, 0.1, 0.1))], np.diag([1, 1, -1, 1.0]))
    with pytest.raises(InputError, match="static"):
        world.set_body_pose(world.body("table"), np.eye(4))


# --------------------------------------------------------------------------------------------
# Robot
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def robot_urdf(tmp_path_factory):
    from app.robot.urdf import write_urdf

    return write_urdf(tmp_path_factory.mktemp("urdf"), visuals=False)


def test_palm_fk_agrees_with_pytorch_kinematics(robot_urdf) -> None:
    """Acceptance: 100 random configurations within the limits, palm pose to 1e-5."""
    import torch

    from app.planning.kinematics import KinematicsConfig, RobotKinematics
    from app.robot import model as m

    world = PhysxWorld()
    robot = world.load_robot(robot_urdf)
    assert set(robot.joint_names) == set(m.ALL_JOINT_NAMES)
    assert m.PALM_LINK in robot.link_names
    kin = RobotKinematics(KinematicsConfig(urdf_path=robot_urdf))
    rng = np.random.default_rng(2024)
    q = rng.uniform(m.ARM_Q_MIN, m.ARM_Q_MAX, size=(100, 7))
    q_hand = rng.uniform(m.HAND_Q_MIN, m.HAND_Q_MAX, size=(100, 8))
    T_kin = kin.fk_palm(torch.as_tensor(q)).numpy()
    poses = kin.link_poses(torch.as_tensor(q), torch.as_tensor(q_hand))
    names = list(m.ARM_JOINT_NAMES + m.HAND_JOINT_NAMES)
    arm_idx = [robot.joint_names.index(n) for n in m.ARM_JOINT_NAMES]
    worst_palm = worst_link = 0.0
    for i in range(100):
        robot.set_qpos(np.concatenate([q[i], q_hand[i]]), names)
        np.testing.assert_allclose(robot.qpos()[arm_idx], q[i], atol=1e-6)
        worst_palm = max(worst_palm, np.abs(robot.link_pose(m.PALM_LINK) - T_kin[i]).max())
        for link in ("lbr_iiwa_link_4", "reflex_distal_link_1", "reflex_distal_link_3"):
            err = np.abs(robot.link_pose(link) - poses[link][i].numpy()).max()
            worst_link = max(worst_link, err)
    print(f"palm FK max |dT| {worst_palm:.2e}, links {worst_link:.2e}")
    assert worst_palm < 1e-5, worst_palm
    assert worst_link < 1e-5, worst_link


def test_robot_holds_a_pose_under_drives(robot_urdf) -> None:
    from app.robot import model as m

    world = PhysxWorld()
    world.add_ground()
    robot = world.load_robot(robot_urdf)
    q0 = np.array([0.2, 0.6, 0.0, -1.2, 0.0, 0.8, 0.3])
    arm = list(m.ARM_JOINT_NAMES)
    robot.set_qpos(q0, arm)
    robot.set_drive(1e4, 2e2, 500.0, arm)
    robot.set_drive(1e3, 5.0, 5.0, list(m.HAND_JOINT_NAMES))
    robot.set_targets(q0, joint_names=arm)
    robot.set_targets(np.zeros(8), joint_names=list(m.HAND_JOINT_NAMES))
    for _ in range(120):
        robot.compensate_gravity()
        world.step()
    assert np.abs(robot.qpos()[:7] - q0).max() < 5e-3
    assert not any(m.PALM_LINK in (c.name_a, c.name_b) for c in robot.contacts())
    with pytest.raises(InputError, match="unknown joint"):
        robot.set_targets([0.0], joint_names=["nope"])
    with pytest.raises(InputError, match="unknown link"):
        robot.link_pose("nope")
