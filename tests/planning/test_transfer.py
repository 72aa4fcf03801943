import numpy as np
import pytest

from app.planning.transfer import TransferConfig, densify, plan_joint_path, time_parameterize

Q_MAX = np.deg2rad([170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0])
VEL = np.deg2rad([85.0, 85.0, 100.0, 75.0, 130.0, 135.0, 135.0])
ACC = 3.0 * VEL


def _wall(q: np.ndarray) -> np.ndarray:
    """``q (N, 7) -> (N,)``: a wall in joint space, joints 1 and 2 may not both be near zero."""
    return ~((np.abs(q[:, 0]) < 0.3) & (np.abs(q[:, 1]) < 1.2))


def test_rrtconnect_path_avoids_the_obstacle_and_connects_start_to_goal():
    start = np.zeros(7)
    start[0] = -1.0
    goal = np.zeros(7)
    goal[0] = 1.0
    config = TransferConfig(seed=3, check_resolution=0.005, recheck_resolution=0.005)
    result = plan_joint_path(start, goal, _wall, -Q_MAX, Q_MAX, config)
    assert result.success, result.reason
    assert np.allclose(result.path[0], start) and np.allclose(result.path[-1], goal)
    assert _wall(densify(result.path, 0.005)).all()
    assert result.method == "rrtconnect"
    assert result.validity_checks > 0


def test_a_free_straight_segment_is_returned_without_sampling():
    start, goal = np.full(7, 0.4), np.full(7, 0.9)  # q0 >= 0.4: clear of the wall
    result = plan_joint_path(start, goal, _wall, -Q_MAX, Q_MAX, TransferConfig())
    assert result.success and result.method == "direct"
    assert np.array_equal(result.path, np.stack([start, goal]))
    assert "sampling" not in result.timings
    # One call for the two ends, one for every 8th state of the segment, one for the rest.
    assert result.check_calls == 3
    assert result.validity_checks == 2 + len(densify(result.path, 0.01))


def test_a_via_path_is_taken_before_sampling_when_the_segment_is_blocked():
    start, goal = np.zeros(7), np.zeros(7)
    start[0], goal[0] = -1.0, 1.0
    over = np.zeros(7)
    over[1] = 1.5  # joint 2 past the wall
    blocked = np.zeros(7)  # inside the wall: skipped
    outside = np.full(7, 10.0)  # outside the bounds: skipped
    vias = [blocked[None], outside[None], np.stack([start + over, goal + over])]
    result = plan_joint_path(start, goal, _wall, -Q_MAX, Q_MAX, TransferConfig(), vias=vias)
    assert result.success and result.method == "via"
    assert np.array_equal(result.path, np.vstack([start, vias[2], goal]))
    assert _wall(densify(result.path, 0.01)).all()
    assert "sampling" not in result.timings


def test_densify_keeps_the_waypoints_and_the_spacing():
    rng = np.random.default_rng(1)
    path = rng.uniform(-1, 1, (5, 7))
    path[2] = path[1]  # a repeated waypoint
    dense = densify(path, 0.05)
    assert np.abs(np.diff(dense, axis=0)).max() <= 0.05 + 1e-12
    for q in path:
        assert np.abs(dense - q).max(axis=1).min() == 0.0
    assert np.array_equal(dense[0], path[0]) and np.array_equal(dense[-1], path[-1])


def test_same_seed_gives_the_same_path():
    start, goal = np.full(7, -0.5), np.full(7, 0.5)
    start[1], goal[1] = 0.0, 0.0
    a = plan_joint_path(start, goal, _wall, -Q_MAX, Q_MAX, TransferConfig(seed=7))
    b = plan_joint_path(start, goal, _wall, -Q_MAX, Q_MAX, TransferConfig(seed=7))
    assert a.success and b.success
    assert np.array_equal(a.path, b.path)


@pytest.mark.parametrize("which", ["start", "goal"])
def test_invalid_endpoints_are_reported(which: str):
    start, goal = np.full(7, -1.0), np.full(7, 1.0)
    bad = np.zeros(7)
    if which == "start":
        start = bad
    else:
        goal = bad
    result = plan_joint_path(start, goal, _wall, -Q_MAX, Q_MAX, TransferConfig(planning_time=0.2))
    assert not result.success
    assert which in result.reason and "collision" in result.reason


def test_unreachable_goal_fails_with_a_reason():
    # The goal is enclosed: every state with q0 > 0.5 is invalid except the goal region, which is
    # cut off by an invalid shell.
    def enclosed(q: np.ndarray) -> np.ndarray:
        return ~((q[:, 0] > 0.5) & (q[:, 0] < 0.9))

    start, goal = np.zeros(7), np.zeros(7)
    goal[0] = 1.2
    result = plan_joint_path(
        start, goal, enclosed, -Q_MAX, Q_MAX, TransferConfig(planning_time=0.3)
    )
    assert not result.success
    assert "no collision-free transfer path" in result.reason


def test_time_parameterisation_respects_limits_and_follows_the_path():
    path = np.array([np.zeros(7), np.full(7, 0.6), np.r_[1.2, np.zeros(6)]])
    traj = time_parameterize(path, VEL, ACC, dt=0.01)
    assert traj.t[0] == 0.0 and np.all(np.diff(traj.t) > 0)
    assert np.allclose(traj.q[0], path[0]) and np.allclose(traj.q[-1], path[-1])
    assert np.all(np.abs(traj.qd) <= VEL + 1e-6)
    assert np.all(np.abs(traj.qdd) <= ACC + 1e-6)
    assert np.allclose(traj.qd[0], 0.0, atol=1e-6) and np.allclose(traj.qd[-1], 0.0, atol=1e-6)
    # Every sample lies close to the piecewise-linear path (densified before spline fitting).
    dense = densify(path, 0.002)
    dist = np.min(np.linalg.norm(traj.q[:, None, :] - dense[None], axis=2), axis=1)
    assert dist.max() < 0.02


def test_random_paths_pass_the_driver_limit_guard():
    from app.drivers.guard import LimitGuard

    rng = np.random.default_rng(0)
    guard = LimitGuard()
    for _ in range(5):
        path = rng.uniform(-0.8, 0.8, size=(4, 7)) * Q_MAX
        traj = time_parameterize(path, VEL, ACC)
        guard.check(traj, q_current=path[0])


def test_time_parameterisation_samples_toppras_constant_acceleration_timing():
    """The batched evaluation of the timing equals TOPP-RA's own (ParametrizeConstAccel)."""
    import toppra
    import toppra.algorithm as algo
    import toppra.constraint as constraint

    from app.planning.transfer import _ConstAccel

    path = densify(np.array([np.zeros(7), np.full(7, 0.6), np.r_[1.2, np.zeros(6)]]), 0.05)
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))]
    spline = toppra.SplineInterpolator(s / s[-1], path, bc_type="clamped")
    instance = algo.TOPPRA(
        [constraint.JointVelocityConstraint(VEL), constraint.JointAccelerationConstraint(ACC)],
        spline,
        gridpoints=np.linspace(0.0, 1.0, 4 * len(path)),
        parametrizer="ParametrizeConstAccel",
    )
    traj = instance.compute_trajectory(0.0, 0.0)
    ours = _ConstAccel(spline, instance.problem_data.gridpoints, instance.problem_data.sd_vec)
    assert ours.duration == pytest.approx(traj.duration, rel=1e-12)
    t = np.linspace(0.0, traj.duration, 301)
    q, qd, qdd = ours(t)
    assert np.allclose(q, traj(t), atol=1e-12)
    assert np.allclose(qd, traj(t, 1), atol=1e-10)
    assert np.allclose(qdd, traj(t, 2), atol=1e-8)
