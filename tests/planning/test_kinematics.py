"""pytorch-kinematics FK of the iiwa 14 + Reflex: shapes, frames, gradients, spheres."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from app.planning.kinematics import KinematicsConfig, RobotKinematics
from app.robot import model as m
from app.robot.spheres import link_spheres


@pytest.fixture(scope="module")
def kin(tmp_path_factory) -> RobotKinematics:
    import os

    os.environ.setdefault("PNP_CACHE_DIR", str(tmp_path_factory.mktemp("cache")))
    return RobotKinematics()


def _random_q(kin: RobotKinematics, n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    u = torch.rand(n, 7, generator=g, dtype=torch.float64)
    return kin.q_min + u * (kin.q_max - kin.q_min)


def test_home_pose_and_limits(kin: RobotKinematics) -> None:
    T = kin.fk_palm(torch.zeros(1, 7, dtype=torch.float64))
    assert T.shape == (1, 4, 4) and T.dtype == torch.float64
    # straight up: flange at 1.306 m, palm surface 0.05 m above, palm normal = +z
    np.testing.assert_allclose(T[0, :3, 3].numpy(), [0, 0, 1.356], atol=1e-12)
    np.testing.assert_allclose(T[0, :3, 2].numpy(), [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(kin.q_max.numpy(), m.ARM_Q_MAX)
    np.testing.assert_allclose(kin.q_min.numpy(), -m.ARM_Q_MAX)
    assert kin.qdd_max.shape == (7,)
    assert kin.within_limits(torch.zeros(2, 7, dtype=torch.float64)).all()
    assert not kin.within_limits(kin.q_max[None] * 0.95, fraction=0.9).any()


def test_fk_is_rigid_and_matches_link_chain(kin: RobotKinematics) -> None:
    q = _random_q(kin, 64)
    T = kin.fk_palm(q)
    R = T[:, :3, :3]
    eye = torch.eye(3, dtype=torch.float64).expand(64, 3, 3)
    assert torch.allclose(R.transpose(1, 2) @ R, eye, atol=1e-12)
    poses = kin.link_poses(q)
    T_link7_palm = torch.as_tensor(m.T_LINK7_PALM)
    assert torch.allclose(poses["lbr_iiwa_link_7"] @ T_link7_palm, T, atol=1e-12)
    assert torch.allclose(poses[m.PALM_LINK], T, atol=1e-12)


def test_hand_joints_move_fingers_as_documented(kin: RobotKinematics) -> None:
    q = torch.zeros(1, 7, dtype=torch.float64)
    open_ = kin.link_poses(q, torch.as_tensor(m.hand_q()))
    T_palm = open_[m.PALM_LINK][0]

    def in_palm(T: torch.Tensor) -> np.ndarray:
        return (torch.linalg.inv(T_palm) @ T[0]).numpy()

    f1 = in_palm(open_["reflex_distal_link_1"])
    f2 = in_palm(open_["reflex_distal_link_2"])
    th = in_palm(open_["reflex_distal_link_3"])
    # open hand: fingers straight along the palm normal; 1 and 2 at +x, 52 mm apart; thumb -x
    np.testing.assert_allclose(f1[:3, 3], [0.045, 0.026, 0.010 + 0.076], atol=1e-12)
    np.testing.assert_allclose(f2[:3, 3], [0.045, -0.026, 0.010 + 0.076], atol=1e-12)
    np.testing.assert_allclose(th[:3, 3], [-0.045, 0.0, 0.010 + 0.076], atol=1e-12)
    # closing: fingers 1/2 tips move toward -x (the thumb), the thumb toward +x
    closed = kin.link_poses(q, torch.as_tensor(m.hand_q(proximal=0.5)))
    assert in_palm(closed["reflex_distal_link_1"])[0, 3] < 0.045 - 0.03
    assert in_palm(closed["reflex_distal_link_3"])[0, 3] > -0.045 + 0.03
    # preshape pi/2: finger 1 closes toward -y, finger 2 toward +y
    pinch = kin.link_poses(q, torch.as_tensor(m.hand_q(preshape=np.pi / 2, proximal=0.5)))
    p1 = in_palm(pinch["reflex_distal_link_1"])[:3, 3]
    p2 = in_palm(pinch["reflex_distal_link_2"])[:3, 3]
    assert p1[1] < 0.026 - 0.03 and p2[1] > -0.026 + 0.03
    assert abs(p1[0] - 0.045) < 1e-9 and abs(p2[0] - 0.045) < 1e-9


def test_gradients_match_finite_differences(kin: RobotKinematics) -> None:
    q = _random_q(kin, 4, seed=3).requires_grad_(True)
    w = torch.randn(4, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    (kin.fk_palm(q)[:, :3, 3] * w).sum().backward()
    eps = 1e-6
    num = torch.zeros(4, 7, dtype=torch.float64)
    with torch.no_grad():
        for j in range(7):
            dq = torch.zeros(4, 7, dtype=torch.float64)
            dq[:, j] = eps
            fp = (kin.fk_palm(q + dq)[:, :3, 3] * w).sum(1)
            fm = (kin.fk_palm(q - dq)[:, :3, 3] * w).sum(1)
            num[:, j] = (fp - fm) / (2 * eps)
    assert torch.allclose(q.grad, num, atol=1e-7)


def test_sphere_positions(kin: RobotKinematics) -> None:
    q = _random_q(kin, 5, seed=7)
    c = kin.sphere_positions(q)
    S = len(kin.sphere_radii)
    assert c.shape == (5, S, 3) and len(kin.sphere_links) == S
    # each centre is its link pose applied to its link-frame centre
    spheres = link_spheres()
    poses = kin.link_poses(q)
    k = 0
    for link, s in spheres.items():
        local = torch.tensor(np.array(s[:, :3]))
        T = poses[link]
        expect = torch.einsum("bij,kj->bki", T[:, :3, :3], local) + T[:, None, :3, 3]
        assert torch.allclose(c[:, k : k + len(s)], expect, atol=1e-12)
        k += len(s)
    q.requires_grad_(True)
    kin.sphere_positions(q)[..., 2].sum().backward()
    assert torch.isfinite(q.grad).all() and q.grad.abs().sum() > 0


def test_float32_config() -> None:
    kin32 = RobotKinematics(KinematicsConfig(dtype=torch.float32))
    T = kin32.fk_palm(torch.zeros(3, 7))
    assert T.dtype == torch.float32 and T.shape == (3, 4, 4)
    with pytest.raises(ValueError, match=r"\(B, 7\)"):
        kin32.fk_palm(torch.zeros(7))
