import numpy as np
import pytest
import torch

from app.planning.arm import (
    OPEN_SPREAD_DEPTH_M,
    ArmKinematics,
    IKConfig,
    _reaches_into_straight_finger_world,
    hand_points_palm,
    pose_error,
    solve_ik,
    straight_finger_depth,
)
from app.planning.kinematics import RobotKinematics
from app.robot import model as m


@pytest.fixture(scope="module")
def arm() -> ArmKinematics:
    return ArmKinematics()


def _random_q(n: int, seed: int = 0, fraction: float = 0.9) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    lo, hi = torch.as_tensor(m.ARM_Q_MIN) * fraction, torch.as_tensor(m.ARM_Q_MAX) * fraction
    return lo + (hi - lo) * torch.rand(n, 7, generator=g, dtype=torch.float64)


def test_fast_fk_agrees_with_pytorch_kinematics(arm):
    q = _random_q(50)
    ref = RobotKinematics()
    assert torch.allclose(arm.fk_palm(q), ref.fk_palm(q), atol=1e-9)
    # Spheres of the arm links and the rigid palm agree with the reference sphere model.
    names = list(ref.sphere_links)
    ours = arm.spheres(q)
    theirs = ref.sphere_positions(q)
    cols = [i for i, n in enumerate(names) if n in set(arm.sphere_links)]
    assert len(cols) == ours.shape[1]
    assert torch.allclose(ours, theirs[:, cols], atol=1e-9)


def test_jacobian_matches_finite_differences(arm):
    q = _random_q(4, seed=1)
    T0, J = arm.jacobian_palm(q)
    eps = 1e-6
    for j in range(7):
        dq = torch.zeros_like(q)
        dq[:, j] = eps
        Tp = arm.fk_palm(q + dq)
        Tm = arm.fk_palm(q - dq)
        v = (Tp[:, :3, 3] - Tm[:, :3, 3]) / (2 * eps)
        w = (pose_error(T0, Tp)[:, 3:] - pose_error(T0, Tm)[:, 3:]) / (2 * eps)
        assert torch.allclose(J[:, :3, j], v, atol=1e-6)
        assert torch.allclose(J[:, 3:, j], w, atol=1e-6)


def test_ik_recovers_reachable_palm_poses(arm):
    q_true = _random_q(16, seed=2, fraction=0.8)
    T = arm.fk_palm(q_true)
    result = solve_ik(arm, T, config=IKConfig(seed=3))
    assert result.success.float().mean() >= 0.9
    T_found = arm.fk_palm(result.q)
    err = pose_error(T_found, T)
    ok = result.success
    assert (err[ok, :3].norm(dim=-1) <= 1e-3).all()
    lo, hi = arm.q_min * 0.9, arm.q_max * 0.9
    assert ((result.q >= lo - 1e-9) & (result.q <= hi + 1e-9)).all()


def test_ik_reports_unreachable_poses(arm):
    T = torch.eye(4, dtype=torch.float64)[None].repeat(2, 1, 1)
    T[:, 0, 3] = 2.5  # 2.5 m away: beyond the arm's 1.3 m reach
    result = solve_ik(arm, T)
    assert not result.success.any()
    assert (result.position_error > 0.5).all()


def test_hand_points_follow_the_preshape_and_are_differentiable():
    s = torch.tensor([0.0, np.pi / 2], dtype=torch.float64, requires_grad=True)
    pts = hand_points_palm(s)
    assert pts.shape[0] == 2 and pts.shape[2] == 3
    # Palm points are the same; finger 1/2 points move with the preshape.
    assert not torch.allclose(pts[0], pts[1])
    # Fingers stand in front of the palm (+z), the palm back behind it.
    assert pts[:, :, 2].max() > 0.08 and pts[:, :, 2].min() < -0.04
    pts.sum().backward()
    assert s.grad is not None and torch.isfinite(s.grad).all()
    assert torch.autograd.gradcheck(
        lambda x: hand_points_palm(x).sum(-1), (s.detach().requires_grad_(),)
    )


def test_closed_form_hand_points_equal_the_composed_finger_chain():
    from app.planning.arm import _hand_points_palm_chain

    s = torch.linspace(0.0, np.pi / 2, 7, dtype=torch.float64)
    for kw in ({}, {"points_per_link": 4}, {"proximal": 0.0, "distal": 0.0, "points_per_link": 3}):
        ref = _hand_points_palm_chain(s, **kw)
        assert torch.allclose(hand_points_palm(s, **kw), ref, atol=1e-12)


def test_hand_points_match_the_reference_finger_frames():
    """Each finger link's first sample (its centre line at t=0) is that link's origin, as the
    pytorch-kinematics model (the one SAPIEN agrees with) places it."""
    ref = RobotKinematics()
    s = torch.tensor([0.0, 0.7, np.pi / 2], dtype=torch.float64)
    ppl = 4
    pts = hand_points_palm(s, proximal=0.35, distal=0.35, points_per_link=ppl)
    q_hand = torch.stack([torch.as_tensor(m.hand_q(float(v), 0.35, 0.35)) for v in s])
    poses = ref.link_poses(torch.zeros(3, 7, dtype=torch.float64), q_hand)
    T_world_palm = poses[m.PALM_LINK]
    palm_n = 2 * 5 * 5
    block = 5 * ppl
    for i in (1, 2, 3):
        for j, link in enumerate((f"reflex_proximal_link_{i}", f"reflex_distal_link_{i}")):
            T_palm_link = torch.linalg.inv(T_world_palm) @ poses[link]
            k = palm_n + (2 * (i - 1) + j) * block
            assert torch.allclose(pts[:, k], T_palm_link[:, :3, 3], atol=1e-9), (link, k)


def test_fused_fk_equals_the_product_of_joint_transforms_in_value_and_gradient(arm):
    """The closed-form backward of :class:`_ChainFrames` (frames and sphere centres in one
    call) against autograd through the plain chain product: values, gradients of a random
    linear functional of every output, and ``gradcheck`` in float64 on a small batch."""
    q = _random_q(6, seed=3, fraction=1.0).requires_grad_(True)
    idx = torch.arange(2, arm.sphere_radii.shape[0], 3)
    frames, centres = arm.frames_and_spheres(q, arm.sphere_set(idx))
    ref = arm.link_frames(q)
    ref_centres = arm.spheres_from_frames(ref)[:, idx]
    assert torch.allclose(frames, ref, atol=1e-12)
    assert torch.allclose(centres, ref_centres, atol=1e-12)
    g = torch.Generator().manual_seed(4)
    W = torch.randn(frames.shape, generator=g, dtype=torch.float64)
    V = torch.randn(centres.shape, generator=g, dtype=torch.float64)
    for use_frames, use_centres in ((True, True), (True, False), (False, True)):
        frames, centres = arm.frames_and_spheres(q, arm.sphere_set(idx))
        ref = arm.link_frames(q)
        ref_centres = arm.spheres_from_frames(ref)[:, idx]
        ours = (frames * W).sum() * use_frames + (centres * V).sum() * use_centres
        theirs = (ref * W).sum() * use_frames + (ref_centres * V).sum() * use_centres
        (g_ours,) = torch.autograd.grad(ours, q)
        (g_ref,) = torch.autograd.grad(theirs, q)
        assert torch.allclose(g_ours, g_ref, atol=1e-10), (use_frames, use_centres)
    small = q[:2].detach().clone().requires_grad_(True)
    assert torch.autograd.gradcheck(
        lambda z: arm.frames_and_spheres(z, arm.sphere_set(idx)), (small,)
    )


def _ring(radius: float, z: tuple[float, float], n: int = 72) -> torch.Tensor:
    """``(1, N, 3)`` points on a vertical cylinder about the palm normal (a mug's wall)."""
    a = torch.linspace(0.0, 2 * np.pi, n, dtype=torch.float64)[:-1]
    zs = torch.linspace(*z, 5, dtype=torch.float64)
    A, Z = torch.meshgrid(a, zs, indexing="ij")
    pts = torch.stack([radius * torch.cos(A), radius * torch.sin(A), Z], -1).reshape(-1, 3)
    return pts[None]


def test_a_straight_open_finger_reaches_into_an_object_wider_than_its_gap():
    # The straight fingers' inner faces are 37 mm from the palm axis (the thumb's closing
    # direction +x, fingers 1/2 at preshape 0 toward it): an 80 mm mug's wall lies 3 mm inside
    # them, a 50 mm can's 12 mm short of them; a wide wall beyond the fingertips is not met.
    h = m.HAND
    tip = h.flex_height + h.proximal_length + h.distal_length
    mug, can = _ring(0.040, (0.03, 0.09), n=721), _ring(0.025, (0.03, 0.09), n=721)
    beyond = _ring(0.045, (tip + 0.005, tip + 0.05))
    zero = torch.zeros(1, dtype=torch.float64)
    inner = h.finger_x - h.finger_thickness / 2
    assert float(straight_finger_depth(mug, zero)) == pytest.approx(0.040 - inner, abs=2e-4)
    assert float(straight_finger_depth(can, zero)) == pytest.approx(0.025 - inner, abs=2e-4)
    assert float(straight_finger_depth(beyond, zero)) == -np.inf

    # The preshape turns fingers 1 and 2 about their own axes: a 32 x 16 mm brick pinched
    # between them (preshape pi/2, its long side along x, centred at x = finger_x) is 10 mm
    # clear of both; a 60 mm bar along y there runs through both sections whatever the spread.
    def bar(half_x: float, half_y: float) -> torch.Tensor:
        xs = torch.linspace(-half_x, half_x, 33, dtype=torch.float64)
        ys = torch.linspace(-half_y, half_y, 61, dtype=torch.float64)
        X, Y = torch.meshgrid(xs, ys, indexing="ij")
        return torch.stack([h.finger_x + X, Y, torch.full_like(X, 0.10)], -1).reshape(1, -1, 3)

    pinch = torch.tensor([np.pi / 2], dtype=torch.float64)
    clear = h.swivel_separation / 2 - h.finger_thickness / 2 - 0.008
    assert float(straight_finger_depth(bar(0.016, 0.008), pinch)) == pytest.approx(-clear)
    for s in (zero, pinch):
        depth = float(straight_finger_depth(bar(0.008, 0.030), s))
        assert depth == pytest.approx(h.finger_thickness / 2, abs=1e-3)


def test_open_flex_for_sees_the_object_in_each_grasp_palm_frame():
    from app.planning.arm import open_flex_for

    # A mug standing at (0.6, 0.1) on the table; two top grasps: over it (the straight fingers
    # would land 3 mm into its rim: spread) and 20 cm beside it (nothing in the way: straight).
    assert OPEN_SPREAD_DEPTH_M < 0.003
    mug = _ring(0.040, (0.0, 0.09), n=721)[0]
    mug_world = torch.stack([0.6 + mug[:, 0], 0.1 + mug[:, 1], mug[:, 2]], -1)
    T = torch.eye(4, dtype=torch.float64).repeat(2, 1, 1)
    T[:, :3, :3] = torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=torch.float64))  # palm down
    T[0, :3, 3] = torch.tensor([0.6, 0.1, 0.12])
    T[1, :3, 3] = torch.tensor([0.6, 0.3, 0.12])
    d = m.HAND_DRIVES
    got = open_flex_for(T, torch.zeros(2, dtype=torch.float64), mug_world)
    assert got.tolist() == [d.proximal_spread, d.proximal_open]
    # a threshold beyond the mug's 3 mm: straight
    deep = open_flex_for(T, torch.zeros(2, dtype=torch.float64), mug_world, depth_m=0.005)
    assert deep.tolist() == [d.proximal_open, d.proximal_open]


def _around_the_fingers(g: torch.Generator, shape: tuple[int, ...]) -> torch.Tensor:
    """``(*shape, 3)`` palm-frame points within 6 mm (x, y) of a straight finger's axis, from
    5 cm below the palm to above the tips."""
    h = m.HAND
    y0 = h.swivel_separation / 2
    axes = torch.tensor([[h.finger_x, y0], [h.finger_x, -y0], [-h.finger_x, 0.0]]).double()
    centre = axes[torch.randint(0, 3, shape, generator=g)]
    xy = centre + 0.012 * (torch.rand(*shape, 2, generator=g, dtype=torch.float64) - 0.5)
    z = 0.25 * torch.rand(*shape, 1, generator=g, dtype=torch.float64) - 0.05
    return torch.cat([xy, z], -1)


def test_the_open_hand_choice_equals_the_straight_finger_depth_against_its_threshold():
    # Points around the fingers' sections, dense enough that many lie within a millimetre of
    # the threshold, random preshapes: the choice must be the depth's, grasp by grasp (each
    # grasp's points are its palm-frame points: the palm at the world origin).
    g = torch.Generator().manual_seed(3)
    B, N = 64, 400
    pts = _around_the_fingers(g, (B, N))
    pre = 1.6 * torch.rand(B, generator=g, dtype=torch.float64)
    eye = torch.eye(4, dtype=torch.float64)[None]

    def choice(points: torch.Tensor, d: float) -> torch.Tensor:
        return torch.cat(
            [
                _reaches_into_straight_finger_world(eye, pre[b : b + 1], points[b], d)
                for b in range(B)
            ]
        )

    depth = straight_finger_depth(pts, pre)
    for d in (OPEN_SPREAD_DEPTH_M, 0.0, 0.004):
        assert torch.equal(choice(pts, d), depth > d)
    # with three points a grasp both outcomes occur at the shipped threshold (not vacuous)
    few = choice(pts[:, :3], OPEN_SPREAD_DEPTH_M)
    assert torch.equal(few, straight_finger_depth(pts[:, :3], pre) > OPEN_SPREAD_DEPTH_M)
    assert 0 < int(few.sum()) < B


def test_the_open_hand_choice_on_world_points_equals_it_in_each_palm_frame():
    # One cloud shared by grasps at random poses near a common one (as the planner's batch):
    # the one-product choice on world points is the depth's in each grasp's palm frame.
    g = torch.Generator().manual_seed(5)
    B, N = 48, 60
    world = _around_the_fingers(g, (N,)) + torch.tensor([0.6, -0.1, 0.3], dtype=torch.float64)
    T = torch.eye(4, dtype=torch.float64).repeat(B, 1, 1)
    yaw = 0.3 * torch.randn(B, generator=g, dtype=torch.float64)
    T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = yaw.cos(), -yaw.sin(), yaw.sin(), yaw.cos()
    T[:, :3, 3] = torch.tensor([0.6, -0.1, 0.3]) + 0.01 * torch.randn(
        B, 3, generator=g, dtype=torch.float64
    )
    pre = 1.6 * torch.rand(B, generator=g, dtype=torch.float64)
    p = (world[None] - T[:, None, :3, 3]) @ T[:, :3, :3]
    depth = straight_finger_depth(p, pre)
    for d in (OPEN_SPREAD_DEPTH_M, 0.0, 0.004):
        got = _reaches_into_straight_finger_world(T, pre, world, d)
        assert torch.equal(got, depth > d)
    few = _reaches_into_straight_finger_world(T, pre, world[:2], OPEN_SPREAD_DEPTH_M)
    assert torch.equal(few, straight_finger_depth(p[:, :2], pre) > OPEN_SPREAD_DEPTH_M)
    assert 0 < int(few.sum()) < B
    assert _reaches_into_straight_finger_world(T[:0], pre[:0], world, 0.0).shape == (0,)


def test_the_unseen_side_lies_behind_each_point_along_its_camera_ray():
    from app.planning.arm import with_unseen_side

    pts = torch.tensor([[0.6, 0.0, 0.05], [0.6, 0.1, 0.02]], dtype=torch.float64)
    cam = torch.tensor([0.6, -0.4, 0.35], dtype=torch.float64)
    assert with_unseen_side(pts, None) is pts
    got = with_unseen_side(pts, cam, depth_m=0.01, steps=2)
    # the two points, then 5 and 10 mm behind the first; the rays descend, so the second
    # point's would lie below the lowest observed point (where the object stands): dropped
    assert torch.equal(got[:2], pts)
    behind = got[2:]
    assert behind.shape == (2, 3)
    ray = (pts[0] - cam) / (pts[0] - cam).norm()
    assert torch.allclose(behind, pts[0] + torch.tensor([[0.005], [0.01]]).double() * ray)
    assert bool((got[:, 2] >= 0.02).all())


def test_the_open_hand_spreads_where_the_unseen_far_rim_would_meet_a_straight_thumb():
    from app.planning.arm import open_flex_for, with_unseen_side

    # An 80 mm mug seen from the +x side and above: the camera sees the near outer wall
    # (r = 40 mm) and, over the near rim, the inside of the far wall (r = 35 mm); the far outer
    # wall, where the straight thumb (at -x, inner face 37 mm out) would come down, is unseen.
    # On the observed points alone the straight hand looks clear; with the unseen side it does
    # not, and the hand opens spread.
    a = torch.linspace(-np.pi / 2, np.pi / 2, 181, dtype=torch.float64)
    z = torch.linspace(0.0, 0.09, 10, dtype=torch.float64)
    A, Z = torch.meshgrid(a, z, indexing="ij")
    near = torch.stack([0.040 * torch.cos(A), 0.040 * torch.sin(A), Z], -1).reshape(-1, 3)
    A, Z = torch.meshgrid(
        a + np.pi, torch.linspace(0.05, 0.09, 5, dtype=torch.float64), indexing="ij"
    )
    far_inside = torch.stack([0.035 * torch.cos(A), 0.035 * torch.sin(A), Z], -1).reshape(-1, 3)
    centre = torch.tensor([0.6, 0.1, 0.0], dtype=torch.float64)
    seen = torch.cat([near, far_inside]) + centre
    cam = centre + torch.tensor([0.45, 0.0, 0.40], dtype=torch.float64)
    T = torch.eye(4, dtype=torch.float64)[None].clone()
    T[0, :3, :3] = torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=torch.float64))  # palm down
    T[0, :3, 3] = centre + torch.tensor([0.0, 0.0, 0.12], dtype=torch.float64)
    d = m.HAND_DRIVES
    s = torch.zeros(1, dtype=torch.float64)
    assert open_flex_for(T, s, seen).tolist() == [d.proximal_open]
    assert open_flex_for(T, s, with_unseen_side(seen, cam)).tolist() == [d.proximal_spread]
