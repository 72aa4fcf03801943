"""The whole pick-and-place motion of a plan: home -> grasp -> lift -> transfer -> place -> retreat.

:func:`build_motion` turns a feasible :class:`~app.planning.planner.PlanResult` into a
:class:`~app.types.PickPlaceMotion` of the eight phases of :data:`app.types.MOTION_PHASES`:

=========== ======= ===================================================================
phase       gripper how the arm moves
=========== ======= ===================================================================
pre_grasp   open    OMPL RRTConnect path from ``q_home`` to the pre-grasp configuration
approach    open    straight palm line, ``pregrasp_standoff`` along the approach (palm +z)
close       close   hold at the grasp
lift        hold    straight palm line up by ``lift_height``
transfer    hold    OMPL RRTConnect path from the lifted grasp to the pre-place configuration
descend     hold    straight palm line down to the placement
open        open    hold at the placement
retreat     open    straight palm line back along -approach by ``retreat_distance``
=========== ======= ===================================================================

Straight-line phases are solved by IK per waypoint (``cartesian_step`` apart), each seeded by
its neighbour, starting from the exact grasp / place configuration (so the approach ends exactly
at ``q_g`` and the descent exactly at ``q_p``); a joint step larger than ``max_joint_step``
between waypoints is a failure (a singularity or a joint limit on the way), not a jump.

Validity (what counts as a collision):

* free-space phases (pre_grasp, transfer): the arm spheres (every link but the base and link 1,
  plus the rigid hand base) clear of the table by ``table_margin`` and of the environment's
  occupied voxels (the SDF's occupancy: observed points, shadows, columns) by ``arm_margin``.
  The sphere clearance is the exact distance from the centre to the nearest occupied voxel
  (a KD-tree over ``sdf.occupied_points()``, minus half a voxel, as the SDF's zero level) minus
  the radius: ``sdf.query`` is truncated at ``truncation_outside`` (0.10 m), below the largest
  arm sphere radii (up to 0.108 m), so it cannot tell a large sphere in free space from one
  touching an object. The hand's
  surface points clear of the SDF and the table by ``hand_margin``; in transfer, the held
  object's points (``Z_O`` moved with the palm: ``T_world_palm @ inv(T_world_palm_grasp)``)
  clear of the SDF and the table by ``object_margin``;
* before the grasp the pick object is an obstacle for the arm: pre_grasp and approach check the
  arm against an SDF that also holds ``Z_O`` (a rebuilt copy of the scene SDF with
  :meth:`~app.planning.sdf.SceneSDF.add_object`); the hand, which must reach around the object,
  is checked against the environment without it;
* contact phases (approach, lift, descend, retreat) move the hand and the object next to the
  table and the object's support: there the arm links (without the hand) are checked as above,
  while the hand and the held object are checked against the other objects only
  (``include_table=False``, margin 0); the planner already holds the hand clear of the table at
  the grasp (``grasp_clearance``) and the object clear at the placement.

Every phase is time-parameterised within ``ARM_VEL_LIMITS`` / ``ARM_ACC_LIMITS``: the free-space
paths by TOPP-RA (:func:`app.planning.transfer.time_parameterize`), the transfer, where the hand
holds the object, slowed down to the palm's carrying limits (``MotionConfig.carry``,
:data:`app.robot.model.CARRY_LIMITS`); the straight lines on the palm's trapezoidal line profile
(:func:`app.planning.timing.line_trajectory`, within ``cartesian_velocity_scale`` of the joint
limits), the profile the grasp trials lift with. Consecutive segments join exactly (the last
``q`` of one is the first ``q`` of the next).

Pure: no I/O. Only :mod:`app.planning.transfer` touches OMPL.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
import torch
from scipy.spatial import cKDTree

from app.planning.arm import ArmKinematics, IKConfig, hand_points_palm, solve_ik
from app.planning.planner import PlanningScene, PlanResult, StraightLines
from app.planning.sdf import SceneSDF
from app.planning.timing import line_trajectory, palm_rates
from app.planning.transfer import TransferConfig, plan_joint_path, time_parameterize
from app.robot.model import (
    ARM_ACC_LIMITS,
    ARM_HOME_Q,
    ARM_JOINT_NAMES,
    ARM_VEL_LIMITS,
    CARRY_LIMITS,
    HAND_DRIVES,
    CarryLimits,
)
from app.types import JointTrajectory, MotionSegment, PickPlaceMotion

__all__ = ["MotionConfig", "MotionResult", "build_motion"]

_EXCLUDED_SPHERE_LINKS = ("lbr_iiwa_link_0", "lbr_iiwa_link_1")
_HAND_RIGID_LINKS = ("reflex_base", "reflex_palm")


@dataclass(frozen=True)
class MotionConfig:
    """Settings of :func:`build_motion` (metres, radians, seconds).

    Attributes:
        q_home: ``(7,)`` the ready pose the motion starts from: the palm about 0.42 m above the
            table at x = 0.5 m, pointing down.
        pregrasp_standoff: the pre-grasp palm is this far back along the approach (palm -z).
        lift_height: the object is lifted straight up by this much; the pre-place pose is the
            placement raised by the same height.
        retreat_distance: after release the palm backs off along -approach by this much.
        cartesian_step: spacing of the IK waypoints of the straight-line phases.
        max_joint_step: largest joint change between neighbouring waypoints (rad).
        close_duration, open_duration: length of the gripper holds (the close hold is the
            hand's closing ramp and squeeze, ``HAND_DRIVES.grip_s``, as in the grasp trials).
        arm_margin: arm spheres clear of the scene SDF (objects) by this much.
        table_margin: arm spheres clear of the table top by this much in free-space phases;
            in the contact phases the planner's own bound (0: above the table) applies.
        hand_margin: hand points clear of the SDF and table in free-space phases.
        object_margin: held-object points clear of the SDF and table in transfer.
        n_object_points: held-object points checked (a seeded subsample of ``Z_O``).
        hand_points_per_link: hand surface points per finger link.
        limit_fraction: every configuration of the motion keeps to this fraction of each joint
            range (a little more than the planner's 0.9, so a straight line can start from a
            grasp or placement on the planner's bound).
        cartesian_velocity_scale: straight-line phases keep within this fraction of the joint
            limits (they are timed by the palm's line profile, ``carry``).
        carry: the palm's speed limits: the straight lines follow its trapezoidal line profile
            (the grasp trials lift with the same), and the transfer, where the hand holds the
            object, is slowed down where the palm would exceed its carrying limits.
        dt: sample period of every trajectory.
        ik: IK settings of the straight-line waypoints (seeded, so few iterations).
        transfer: OMPL settings of the pre_grasp and transfer paths.
        seed: seeds the object-point subsample.
    """

    q_home: tuple[float, ...] = ARM_HOME_Q
    # The planner keeps the ends of these lines within reach (PlannerConfig.lines).
    pregrasp_standoff: float = StraightLines().standoff
    lift_height: float = StraightLines().lift
    retreat_distance: float = StraightLines().retreat
    cartesian_step: float = 0.01
    max_joint_step: float = 0.2
    close_duration: float = HAND_DRIVES.grip_s
    open_duration: float = 1.0
    arm_margin: float = 0.01
    table_margin: float = 0.01
    hand_margin: float = 0.01
    object_margin: float = 0.01
    n_object_points: int = 128
    hand_points_per_link: int = 4
    limit_fraction: float = 0.97
    cartesian_velocity_scale: float = 0.5
    carry: CarryLimits = CARRY_LIMITS
    dt: float = 0.02
    ik: IKConfig = field(
        default_factory=lambda: IKConfig(iterations=100, restarts=0, position_tol=1e-3)
    )
    transfer: TransferConfig = field(default_factory=TransferConfig)
    seed: int = 0


@dataclass
class MotionResult:
    """Result of :func:`build_motion`.

    Attributes:
        success: every phase was planned and checked.
        motion: the motion (None unless ``success``).
        reason: for people, why it failed (names the phase); "" on success.
        failed_phase: the phase that failed, or "".
        timings: seconds per phase and ``total``.
        validity_checks: configurations checked for collisions, all phases together.
    """

    success: bool
    motion: PickPlaceMotion | None
    reason: str
    failed_phase: str = ""
    timings: dict[str, float] = field(default_factory=dict)
    validity_checks: int = 0


class _PhaseFailed(Exception):
    def __init__(self, phase: str, message: str) -> None:
        super().__init__(f"{phase}: {message}")
        self.phase = phase


class _Occupied:
    """Exact distances to the occupied voxels of an SDF (no truncation)."""

    def __init__(self, sdf: SceneSDF) -> None:
        pts = sdf.occupied_points(min_height=0.0)
        self.half = 0.5 * sdf.voxel_size
        self.tree = cKDTree(pts) if len(pts) else None

    def distance(self, points: torch.Tensor) -> torch.Tensor:
        """``points (B, S, 3)`` -> ``(B, S)`` distance to the nearest occupied voxel's faces
        (capped at 1 m; 1 m with nothing occupied)."""
        if self.tree is None:
            return torch.ones(points.shape[:-1], dtype=torch.float64)
        d, _ = self.tree.query(points.reshape(-1, 3).numpy(), distance_upper_bound=1.0)
        d = np.minimum(d, 1.0) - self.half
        return torch.as_tensor(d, dtype=torch.float64).reshape(points.shape[:-1])


class _Checker:
    """Batched collision checks of arm configurations ``q (B, 7)`` for one phase.

    Each term is a clearance minus its margin (>= 0 is valid); :meth:`ok` says whether all hold,
    :meth:`describe` names the worst one for people.
    """

    def __init__(
        self,
        arm: ArmKinematics,
        sphere_idx: torch.Tensor,
        table_height: float,
        sdf_arm: _Occupied,
        sdf_hand: SceneSDF,
        *,
        arm_margin: float,
        table_margin: float,
        hand_points: torch.Tensor | None,
        hand_margin: float,
        hand_table: bool,
        object_points_palm: torch.Tensor | None = None,
        object_margin: float = 0.0,
        object_table: bool = False,
    ) -> None:
        self.arm = arm
        self.idx = sphere_idx
        self.r = arm.sphere_radii[sphere_idx]
        self.links = [arm.sphere_links[i] for i in sphere_idx.tolist()]
        self.h = table_height
        self.sdf_arm, self.sdf_hand = sdf_arm, sdf_hand
        self.arm_margin, self.table_margin = arm_margin, table_margin
        self.hand = hand_points
        self.hand_margin, self.hand_table = hand_margin, hand_table
        self.obj = object_points_palm
        self.object_margin, self.object_table = object_margin, object_table
        self.calls = 0

    def terms(self, q: torch.Tensor) -> dict[str, torch.Tensor]:
        """Per term ``(B, K)`` clearance minus margin."""
        with torch.no_grad():
            self.calls += q.shape[0]
            frames = self.arm.link_frames(q)
            T_palm = frames[:, -1]
            centres = self.arm.spheres(q)[:, self.idx]
            out = {
                "table": centres[..., 2] - self.r - self.h - self.table_margin,
                "objects": self.sdf_arm.distance(centres) - self.r - self.arm_margin,
            }
            R, p = T_palm[:, :3, :3], T_palm[:, None, :3, 3]
            if self.hand is not None:
                pts = torch.einsum("bij,pj->bpi", R, self.hand) + p
                out["hand"] = (
                    self.sdf_hand.query(pts, include_table=self.hand_table) - self.hand_margin
                )
            if self.obj is not None:
                pts = torch.einsum("bij,pj->bpi", R, self.obj) + p
                out["object"] = (
                    self.sdf_hand.query(pts, include_table=self.object_table) - self.object_margin
                )
        return out

    def ok(self, q: torch.Tensor) -> torch.Tensor:
        """``(B,)`` bool: every term >= 0."""
        t = self.terms(q)
        return torch.stack([v.amin(1) for v in t.values()], 1).amin(1) >= 0.0

    def is_valid(self, q: np.ndarray) -> bool:
        return bool(self.ok(torch.as_tensor(q, dtype=torch.float64).reshape(1, 7))[0])

    def describe(self, q: np.ndarray) -> str:
        t = self.terms(torch.as_tensor(q, dtype=torch.float64).reshape(1, 7))
        name, vals = min(t.items(), key=lambda kv: float(kv[1].min()))
        k = int(torch.argmin(vals[0]))
        v = float(vals[0, k])
        if name == "table":
            return (
                f"arm link {self.links[k]} is {v + self.table_margin:.3f} m from the table "
                f"(needs {self.table_margin:.3f} m)"
            )
        if name == "objects":
            return (
                f"arm link {self.links[k]} is {v + self.arm_margin:.3f} m from an object "
                f"(needs {self.arm_margin:.3f} m)"
            )
        if name == "hand":
            return (
                f"the hand is {v + self.hand_margin:.3f} m from an obstacle "
                f"(needs {self.hand_margin:.3f} m)"
            )
        return (
            f"the held object is {v + self.object_margin:.3f} m from an obstacle "
            f"(needs {self.object_margin:.3f} m)"
        )


def _translate(T: np.ndarray, d_world: np.ndarray) -> np.ndarray:
    out = T.copy()
    out[:3, 3] = out[:3, 3] + d_world
    return out


def _cartesian_line(
    arm: ArmKinematics,
    q_start: np.ndarray,
    d_world: np.ndarray,
    config: MotionConfig,
    phase: str,
) -> np.ndarray:
    """``(K, 7)`` joint waypoints moving the palm from ``FK(q_start)`` by ``d_world (3,)``
    (orientation kept), starting exactly at ``q_start``."""
    q0 = torch.as_tensor(q_start, dtype=torch.float64).reshape(1, 7)
    T0 = arm.fk_palm(q0)[0].numpy()
    dist = float(np.linalg.norm(d_world))
    n = max(1, math.ceil(dist / config.cartesian_step))
    path = [np.asarray(q_start, dtype=np.float64)]
    q = q0
    ik_config = replace(config.ik, limit_fraction=config.limit_fraction)
    for k in range(1, n + 1):
        T = torch.as_tensor(_translate(T0, d_world * (k / n)), dtype=torch.float64)[None]
        ik = solve_ik(arm, T, q_seed=q, config=ik_config)
        if not bool(ik.success[0]):
            raise _PhaseFailed(
                phase,
                f"no inverse kinematics for waypoint {k} of {n} of the straight palm line "
                f"(position error {1000 * float(ik.position_error[0]):.1f} mm, rotation error "
                f"{float(ik.rotation_error[0]):.3f} rad): the line leaves the arm's reach",
            )
        step = np.abs(ik.q[0].numpy() - path[-1])
        j = int(np.argmax(step))
        if step[j] > config.max_joint_step:
            raise _PhaseFailed(
                phase,
                f"joint {ARM_JOINT_NAMES[j]} jumps {step[j]:.3f} rad between waypoints {k - 1} "
                f"and {k} of the straight palm line (limit {config.max_joint_step:.3f} rad): "
                "the arm passes a singularity or a joint limit",
            )
        q = ik.q
        path.append(q[0].numpy().copy())
    return np.asarray(path)


def build_motion(
    result: PlanResult, scene: PlanningScene, config: MotionConfig | None = None
) -> MotionResult:
    """The pick-and-place motion of a feasible plan (see the module docstring).

    Args:
        result: a plan from :class:`~app.planning.planner.JointPlanner`.
        scene: the planning scene it was planned in (``scene.sdf`` built).
        config: settings; the defaults by default.

    Returns:
        A :class:`MotionResult`; on failure ``reason`` names the phase and what failed.
    """
    config = config or MotionConfig()
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    if not result.feasible:
        return MotionResult(
            False, None, f"the plan is infeasible, no motion built ({result.reason})", "", timings
        )
    if scene.sdf is None:
        raise ValueError("scene.sdf is not built: use PlanningScene.build")
    arm = ArmKinematics()
    checkers: list[_Checker] = []
    try:
        segments = _build(result, scene, config, arm, timings, checkers)
    except _PhaseFailed as exc:
        timings["total"] = time.perf_counter() - t_start
        return MotionResult(
            False, None, str(exc), exc.phase, timings, sum(c.calls for c in checkers)
        )
    timings["total"] = time.perf_counter() - t_start
    return MotionResult(
        True, PickPlaceMotion(segments), "", "", timings, sum(c.calls for c in checkers)
    )


def _build(
    result: PlanResult,
    scene: PlanningScene,
    c: MotionConfig,
    arm: ArmKinematics,
    timings: dict[str, float],
    checkers: list[_Checker],
) -> list[MotionSegment]:
    q_g = np.asarray(result.grasp.q, dtype=np.float64)
    q_p = np.asarray(result.place.q, dtype=np.float64)
    s = float(result.grasp.preshape)
    q_home = np.asarray(c.q_home, dtype=np.float64)
    if q_home.shape != (7,):
        raise ValueError(f"q_home must have 7 joints, got {q_home.shape}")
    mid = 0.5 * (arm.q_min + arm.q_max).numpy()
    half = 0.5 * (arm.q_max - arm.q_min).numpy() * c.limit_fraction
    q_lo, q_hi = mid - half, mid + half
    vel, acc = np.asarray(ARM_VEL_LIMITS), np.asarray(ARM_ACC_LIMITS)
    vs = c.cartesian_velocity_scale
    h = float(scene.table_height)
    sdf_env = scene.sdf
    assert sdf_env is not None

    # Geometry shared by the checks.
    all_idx = [i for i, n in enumerate(arm.sphere_links) if n not in _EXCLUDED_SPHERE_LINKS]
    arm_only = [i for i in all_idx if arm.sphere_links[i] not in _HAND_RIGID_LINKS]
    idx_all = torch.tensor(all_idx, dtype=torch.long)
    idx_arm = torch.tensor(arm_only, dtype=torch.long)
    pre = torch.tensor([s], dtype=torch.float64)
    ppl = c.hand_points_per_link
    hand_open = hand_points_palm(pre, proximal=0.0, distal=0.0, points_per_link=ppl)[0]
    hand_closed = hand_points_palm(pre, points_per_link=ppl)[0]
    Z_O = np.asarray(scene.Z_O, dtype=np.float64)
    rng = np.random.default_rng(c.seed)
    n_obj = min(c.n_object_points, Z_O.shape[0])
    obj_world = Z_O[rng.choice(Z_O.shape[0], n_obj, replace=False)]
    T_g = arm.fk_palm(torch.as_tensor(q_g)[None])[0].numpy()
    T_p = arm.fk_palm(torch.as_tensor(q_p)[None])[0].numpy()
    T_palm_world_g = np.linalg.inv(T_g)
    obj_palm = torch.as_tensor(obj_world @ T_palm_world_g[:3, :3].T + T_palm_world_g[:3, 3])

    # The pick object is an obstacle for the arm before the grasp.
    ts = time.perf_counter()
    sdf_with_obj = sdf_env.rebuilt()
    sdf_with_obj.add_object(Z_O)
    occ_env, occ_with_obj = _Occupied(sdf_env), _Occupied(sdf_with_obj)
    timings["sdf_with_object"] = time.perf_counter() - ts

    def checker(**kw) -> _Checker:
        base = {
            "arm_margin": c.arm_margin,
            "table_margin": c.table_margin,
            "hand_margin": c.hand_margin,
        }
        base.update(kw)
        ch = _Checker(arm, table_height=h, **base)
        checkers.append(ch)
        return ch

    free_pre = checker(
        sphere_idx=idx_all,
        sdf_arm=occ_with_obj,
        sdf_hand=sdf_env,
        hand_points=hand_open,
        hand_table=True,
    )
    contact_pre = checker(
        sphere_idx=idx_arm,
        sdf_arm=occ_with_obj,
        sdf_hand=sdf_env,
        hand_points=hand_open,
        hand_margin=0.0,
        hand_table=False,
        table_margin=0.0,
    )
    contact_held = checker(
        sphere_idx=idx_arm,
        sdf_arm=occ_env,
        sdf_hand=sdf_env,
        hand_points=hand_closed,
        hand_margin=0.0,
        hand_table=False,
        table_margin=0.0,
        object_points_palm=obj_palm,
        object_margin=0.0,
        object_table=False,
    )
    free_held = checker(
        sphere_idx=idx_all,
        sdf_arm=occ_env,
        sdf_hand=sdf_env,
        hand_points=hand_closed,
        hand_table=True,
        object_points_palm=obj_palm,
        object_margin=c.object_margin,
        object_table=True,
    )
    contact_post = checker(
        sphere_idx=idx_arm,
        sdf_arm=occ_env,
        sdf_hand=sdf_env,
        hand_points=hand_open,
        hand_margin=0.0,
        hand_table=False,
        table_margin=0.0,
    )

    def check_line(phase: str, path: np.ndarray, ch: _Checker, skip: tuple[int, ...]) -> None:
        """Every waypoint of a straight-line phase is valid (``skip``: indices the planner
        already checked, e.g. the grasp itself, where the hand touches the object)."""
        ok = ch.ok(torch.as_tensor(path)).numpy()
        for k in skip:
            ok[k] = True
        if not ok.all():
            k = int(np.argmin(ok))
            raise _PhaseFailed(phase, f"waypoint {k} of {len(path) - 1}: {ch.describe(path[k])}")

    def joint_path(phase: str, q_a: np.ndarray, q_b: np.ndarray, ch: _Checker) -> np.ndarray:
        for label, q in (("start", q_a), ("goal", q_b)):
            if np.any(q < q_lo - 1e-9) or np.any(q > q_hi + 1e-9):
                j = int(np.argmax(np.maximum(q_lo - q, q - q_hi)))
                raise _PhaseFailed(
                    phase,
                    f"the {label} configuration has joint {ARM_JOINT_NAMES[j]} at {q[j]:.3f} rad, "
                    f"outside {c.limit_fraction:.0%} of its range [{q_lo[j]:.3f}, {q_hi[j]:.3f}]",
                )
            if not ch.is_valid(q):
                raise _PhaseFailed(phase, f"the {label} configuration: {ch.describe(q)}")
        res = plan_joint_path(q_a, q_b, ch.is_valid, q_lo, q_hi, c.transfer)
        if not res.success:
            raise _PhaseFailed(phase, res.reason)
        return res.path

    def timed(name: str, fn):
        ts = time.perf_counter()
        out = fn()
        timings[name] = time.perf_counter() - ts
        return out

    approach = T_g[:3, 2]
    up = np.array([0.0, 0.0, 1.0])
    # Straight lines, each starting from the exact grasp / place configuration.
    approach_path = timed(
        "approach",
        lambda: _cartesian_line(arm, q_g, -c.pregrasp_standoff * approach, c, "approach")[
            ::-1
        ].copy(),
    )
    check_line("approach", approach_path, contact_pre, skip=(len(approach_path) - 1,))
    q_pre_grasp = approach_path[0]
    lift_path = timed("lift", lambda: _cartesian_line(arm, q_g, c.lift_height * up, c, "lift"))
    check_line("lift", lift_path, contact_held, skip=(0,))
    descend_path = timed(
        "descend", lambda: _cartesian_line(arm, q_p, c.lift_height * up, c, "descend")[::-1].copy()
    )
    check_line("descend", descend_path, contact_held, skip=(len(descend_path) - 1,))
    retreat_dir = -T_p[:3, 2]
    retreat_path = timed(
        "retreat", lambda: _cartesian_line(arm, q_p, c.retreat_distance * retreat_dir, c, "retreat")
    )
    check_line("retreat", retreat_path, contact_post, skip=(0,))
    # Free-space joint paths.
    pre_grasp_path = timed(
        "pre_grasp", lambda: joint_path("pre_grasp", q_home, q_pre_grasp, free_pre)
    )
    transfer_path = timed(
        "transfer", lambda: joint_path("transfer", lift_path[-1], descend_path[0], free_held)
    )

    def param(path: np.ndarray, scale: float) -> JointTrajectory:
        return time_parameterize(path, scale * vel, scale * acc, dt=c.dt)

    def line(path: np.ndarray, length: float) -> JointTrajectory:
        """A straight palm line on the carry's line profile, within ``vs`` of the limits."""
        lim = c.carry
        return line_trajectory(
            path, length, lim.line_speed, lim.line_accel, vs * vel, vs * acc, dt=c.dt
        )

    def carried(path: np.ndarray) -> JointTrajectory:
        """The joint path at the arm's limits, slowed down uniformly where the palm (holding
        the object) would exceed the carrying limits."""
        tr = param(path, 1.0)
        T = arm.fk_palm(torch.as_tensor(tr.q)).numpy()
        k = palm_rates(T, tr.t).slowdown(c.carry)
        if k <= 1.0:
            return tr
        k *= 1.0 + 1e-3
        return time_parameterize(path, vel / k, acc / k**2, dt=c.dt)

    ts = time.perf_counter()
    segments = [
        MotionSegment("pre_grasp", param(pre_grasp_path, 1.0), "open", s),
        MotionSegment("approach", line(approach_path, c.pregrasp_standoff), "open", s),
        MotionSegment("close", JointTrajectory.hold(q_g, c.close_duration, c.dt), "close", s),
        MotionSegment("lift", line(lift_path, c.lift_height), "hold", s),
        MotionSegment("transfer", carried(transfer_path), "hold", s),
        MotionSegment("descend", line(descend_path, c.lift_height), "hold", s),
        MotionSegment("open", JointTrajectory.hold(q_p, c.open_duration, c.dt), "open", s),
        MotionSegment("retreat", line(retreat_path, c.retreat_distance), "open", s),
    ]
    timings["time_parameterize"] = time.perf_counter() - ts
    return segments
