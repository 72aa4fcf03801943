"""The whole pick-and-place motion of a plan: home -> grasp -> lift -> transfer -> place -> retreat.

:func:`build_motion` turns a feasible :class:`~app.planning.planner.PlanResult` into a
:class:`~app.types.PickPlaceMotion` of the eight phases of :data:`app.types.MOTION_PHASES`:

=========== ======= ===================================================================
phase       gripper how the arm moves
=========== ======= ===================================================================
pre_grasp   open    joint path from ``q_home`` to the pre-grasp configuration
approach    open    straight palm line, ``pregrasp_standoff`` along the approach (palm +z)
close       close   hold at the grasp
lift        hold    straight palm line up by ``lift_height``
transfer    hold    joint path from the lifted grasp to the pre-place configuration
descend     hold    straight palm line down to the placement, from ``descend_height`` above it
open        open    hold at the placement
retreat     open    straight palm line back along -approach by ``retreat_distance``, in two
                    lines from rest to rest: the back-off (``HAND_DRIVES.release_backoff_m``,
                    ending at the segment's ``backoff_t``), then the rest
=========== ======= ===================================================================

The hand opens to the grasp's ``open_flex`` (straight or spread) before the grasp and to the
release's (``HAND_DRIVES.proximal_release``, spread) at the placement: the open and retreat
segments carry it, and the retreat is checked with that hand. Where a finger the object stopped
did not open (its flex sensed), the executor and the driver hold the fingers during the back-off
and open the hand again at its end.

Straight-line phases are solved by IK per waypoint (``cartesian_step`` apart), each predicted
from its neighbour and then all solved in one batch, starting from the exact grasp / place
configuration (so the approach ends exactly at ``q_g`` and the descent exactly at ``q_p``); a
joint step larger than ``max_joint_step`` between waypoints is a failure (a singularity or a
joint limit on the way), not a jump.

Joint paths (pre_grasp, transfer; :func:`app.planning.transfer.plan_joint_path`), cheapest
first: the straight joint segment, then a few via paths (:func:`_via_paths`: the palm over the
middle at ``via_heights`` above the higher end, straight up over the start and the goal, the
ready pose), then OMPL RRTConnect with a batched motion validator and a batched shortcut.
:attr:`MotionResult.path_methods` says which found each path. Every check is batched
(:class:`PhaseChecker`: all the states of an edge, a line or a path in one call), and the
returned path is re-checked densely (``transfer.recheck_resolution``) in one call.

Validity (what counts as a collision):

* every phase: the joints within ``limit_fraction`` of their ranges;
* free-space phases (pre_grasp, transfer): the arm spheres (every link but the base and link 1,
  plus the rigid hand base) clear of the table by ``table_margin`` and of the environment's
  occupied voxels (the SDF's occupancy: observed points, shadows, columns) by ``arm_margin``.
  The sphere clearance is the exact distance from the centre to the nearest occupied voxel
  minus half a voxel (the SDF's zero level) minus the radius (:class:`OccupiedClearance`: the
  grid's exact node distances bound it, a KD-tree over ``sdf.occupied_points()`` settles the
  spheres within about a voxel of their margin): ``sdf.query`` is interpolated and truncated
  at ``truncation_outside``, so it cannot tell a large sphere in free space from one touching
  an object. The hand's surface points clear of the SDF and the table by ``hand_margin``; in
  transfer, the held object's points (``Z_O`` moved with the palm: ``T_world_palm @
  inv(T_world_palm_grasp)``) clear of the SDF and the table by ``object_margin``;
* before the grasp the pick object is an obstacle for the arm: pre_grasp and approach check the
  arm against an SDF that also holds ``Z_O`` (a copy of the scene SDF with
  :meth:`~app.planning.sdf.SceneSDF.add_object`); so is the open hand in pre_grasp (the
  standoff keeps its fingertips clear of the object at the pre-grasp pose), while in the
  approach the hand, which must reach around the object, is checked against the environment
  without it;
* contact phases (approach, lift, descend, retreat) move the hand and the object next to the
  table and the object's support: there the arm links (without the hand) are checked as above,
  while the hand and the held object are checked against the other objects only
  (``include_table=False``, margin 0); the planner already holds the hand clear of the table at
  the grasp (``grasp_clearance``) and the object clear at the placement. An object standing
  against a neighbour (or the zero level of a camera shadow) starts the lift inside it by a few
  millimetres: the lift holds it to no deeper than it stood (``lift_slack``), so it rises along
  what it touches but not into anything above it. Where the top of the lift (or of the
  descent) still holds it inside the transfer's ``object_margin`` (a neighbour taller than the
  lift, a shadow's zero level), the transfer keeps it no closer than it is there
  (``transfer_end_slack``: a few millimetres at most).

Every phase is time-parameterised within ``ARM_VEL_LIMITS`` / ``ARM_ACC_LIMITS``: the free-space
paths by TOPP-RA (:func:`app.planning.transfer.time_parameterize`), the transfer, where the hand
holds the object, slowed down to the palm's carrying limits (``MotionConfig.carry``,
:data:`app.robot.model.CARRY_LIMITS`; ``MotionConfig.careful_carry``, half speed, for a plan
whose grasp the model rates low: :func:`is_careful`); the straight lines on the palm's
trapezoidal line profile (:func:`app.planning.timing.line_trajectory`, within
``cartesian_velocity_scale`` of the joint limits), the profile the grasp trials lift with.
Consecutive segments join exactly (the last ``q`` of one is the first ``q`` of the next).

Pure: no I/O. Only :mod:`app.planning.transfer` touches OMPL.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
import torch
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation, Slerp

from app.planning.arm import ArmKinematics, IKConfig, hand_points_palm, pose_error, solve_ik
from app.planning.planner import PlanningScene, PlanResult, StraightLines
from app.planning.sdf import HIDDEN_DEPTH_M, SceneSDF
from app.planning.timing import line_trajectory, palm_rates, slowed_down
from app.planning.transfer import PathMethod, TransferConfig, plan_joint_path, time_parameterize
from app.robot.model import (
    ARM_ACC_LIMITS,
    ARM_HOME_Q,
    ARM_JOINT_NAMES,
    ARM_VEL_LIMITS,
    CAREFUL_CARRY_LIMITS,
    CARRY_LIMITS,
    HAND_DRIVES,
    CarryLimits,
)
from app.types import JointTrajectory, MotionSegment, PickPlaceMotion

__all__ = [
    "MotionChoice",
    "MotionConfig",
    "MotionResult",
    "OccupiedClearance",
    "PhaseChecker",
    "build_motion",
    "build_motion_or_next",
    "phase_checkers",
]

_EXCLUDED_SPHERE_LINKS = ("lbr_iiwa_link_0", "lbr_iiwa_link_1")
_HAND_RIGID_LINKS = ("reflex_base", "reflex_palm")


@dataclass(frozen=True)
class MotionConfig:
    """Settings of :func:`build_motion` (metres, radians, seconds).

    Attributes:
        q_home: ``(7,)`` the ready pose the motion starts from: the palm about 0.42 m above the
            table at x = 0.5 m, pointing down.
        pregrasp_standoff: the pre-grasp palm is this far back along the approach (palm -z).
        lift_height: the object is lifted straight up by this much (the grasp trials' lift).
        descend_height: the pre-place pose is the placement raised by this much; the object
            goes down into the placement straight from there.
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
        lift_slack: in the lift the held object may start touching what the camera saw around
            it (a neighbour it stands against, the zero level of a shadow): no point may go
            deeper into the environment than the deepest one at the grasp, by more than this.
        transfer_end_slack: when an end of the transfer (the top of the lift, the top of the
            descent) holds the object closer than ``object_margin`` to what the camera saw
            (a tall neighbour, the zero level of a shadow), the transfer's held-object margin is
            that clearance less ``lift_slack`` (it may not go deeper than where it starts or
            ends), down to ``object_margin`` less this at most.
        n_object_points: held-object points checked (a seeded subsample of ``Z_O``).
        hidden_depth_m: in the transfer the held object is checked with its unseen side too:
            its observed points' camera shadows up to this far behind them (the rearrangement's
            carried body), sampled ``n_object_points`` more; 0: the observed points only.
        hand_points_per_link: hand surface points per finger link.
        limit_fraction: every configuration of the motion keeps to this fraction of each joint
            range (a little more than the planner's 0.9, so a straight line can start from a
            grasp or placement on the planner's bound).
        cartesian_velocity_scale: straight-line phases keep within this fraction of the joint
            limits (they are timed by the palm's line profile, ``carry``).
        carry: the palm's speed limits: the straight lines follow its trapezoidal line profile
            (the grasp trials lift with the same), and the transfer, where the hand holds the
            object, is slowed down where the palm would exceed its carrying limits.
        careful_carry: ``carry`` of a plan with a ``low_grasp_confidence`` caution
            (:data:`app.robot.model.CAREFUL_CARRY_LIMITS`: half speed): its every straight
            line and its transfer.
        dt: sample period of every trajectory.
        ik: IK settings of the straight-line waypoints and the via poses (seeded, so few
            iterations: they stop once converged).
        via_heights: the joint paths' via poses put the palm this far above the higher of the
            path's two ends (:func:`_via_paths`), tried when the straight joint segment is
            blocked and before any sampling.
        via_ik_iterations: IK iterations of the via poses (one batched solve; a pose out of
            reach does not stop the others early).
        transfer: settings of the pre_grasp and transfer paths (direct, via, RRTConnect).
        seed: seeds the object-point subsample.
    """

    q_home: tuple[float, ...] = ARM_HOME_Q
    # The planner keeps the ends of these lines within reach (PlannerConfig.lines).
    pregrasp_standoff: float = StraightLines().standoff
    lift_height: float = StraightLines().lift
    descend_height: float = StraightLines().descend
    retreat_distance: float = StraightLines().retreat
    cartesian_step: float = 0.01
    max_joint_step: float = 0.2
    close_duration: float = HAND_DRIVES.grip_s
    open_duration: float = 1.0
    arm_margin: float = 0.01
    table_margin: float = 0.01
    hand_margin: float = 0.01
    object_margin: float = 0.01
    lift_slack: float = 0.001
    transfer_end_slack: float = 0.003
    n_object_points: int = 128
    hidden_depth_m: float = HIDDEN_DEPTH_M
    hand_points_per_link: int = 4
    limit_fraction: float = 0.97
    cartesian_velocity_scale: float = 0.5
    carry: CarryLimits = CARRY_LIMITS
    careful_carry: CarryLimits = CAREFUL_CARRY_LIMITS
    dt: float = 0.02
    ik: IKConfig = field(
        default_factory=lambda: IKConfig(
            iterations=100, restarts=0, position_tol=1e-3, stop_tol=1e-7
        )
    )
    via_heights: tuple[float, ...] = (0.10, 0.25)
    via_ik_iterations: int = 30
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
        timings: seconds per step, which add up to ``total``: ``setup`` (the phases' checks:
            the SDF with the pick object, the hand and object points), the straight lines
            ``approach``, ``lift``, ``descend``, ``retreat`` (IK and check of each), the joint
            paths ``pre_grasp``, ``transfer``, ``time_parameterize`` (every phase), ``other``
            (the rest); on failure the steps that ran.
        validity_checks: configurations checked for collisions, all phases together.
        path_methods: how each joint path was found (``pre_grasp``, ``transfer``):
            ``direct``, ``via`` or ``rrtconnect``.
        path_timings: per joint path the seconds of its steps
            (:attr:`app.planning.transfer.JointPathResult.timings`).
        careful: timed with ``MotionConfig.careful_carry`` (the plan has a
            ``low_grasp_confidence`` caution).
    """

    success: bool
    motion: PickPlaceMotion | None
    reason: str
    failed_phase: str = ""
    timings: dict[str, float] = field(default_factory=dict)
    validity_checks: int = 0
    path_methods: dict[str, PathMethod] = field(default_factory=dict)
    path_timings: dict[str, dict[str, float]] = field(default_factory=dict)
    careful: bool = False


@dataclass
class MotionChoice:
    """What :func:`build_motion_or_next` built.

    Attributes:
        plan: the plan the motion is of: the one asked for, or the first of its
            :attr:`~app.planning.planner.PlanResult.alternatives` with a motion (the plan asked
            for when none has one).
        motion: that plan's :class:`MotionResult`; when a plan before it had none, its
            ``timings`` hold ``earlier_plans`` (the seconds of those builds), within ``total``.
        alternative: 0 for the plan asked for, ``k`` for its ``k``-th alternative, None when
            none has a motion.
        tried: why each plan before had no motion (best first; every plan's when none has one).
    """

    plan: PlanResult
    motion: MotionResult
    alternative: int | None
    tried: tuple[str, ...] = ()

    @property
    def success(self) -> bool:
        return self.alternative is not None

    @property
    def reason(self) -> str:
        """For people: "" with a motion of the plan asked for; else what happened."""
        if self.alternative == 0:
            return ""
        if self.alternative is not None:
            return (
                f"the plan had no motion ({self.tried[0]}): the motion is of the next feasible "
                f"plan (alternative {self.alternative}, F {self.plan.p_grasp:.2f}, "
                f"H {self.plan.p_place:.2f})"
            )
        more = len(self.tried) - 1
        if more <= 0:
            return self.motion.reason
        return f"{self.motion.reason} (and none for its {more} alternative plans either)"


def build_motion_or_next(
    result: PlanResult, scene: PlanningScene, config: MotionConfig | None = None
) -> MotionChoice:
    """The motion of ``result`` or, where it has none, of the first of its alternatives (the
    next best feasible starts of the same solve,
    :attr:`~app.planning.planner.PlannerConfig.alternatives`) that has
    one. An infeasible plan gets no motion (and has no alternatives).

    Returns:
        A :class:`MotionChoice`: which plan, its motion, and why the plans before had none.
    """
    plans = (result, *result.alternatives) if result.feasible else (result,)
    tried: list[str] = []
    spent = 0.0
    first = None
    for k, plan in enumerate(plans):
        motion = build_motion(plan, scene, config)
        if motion.success:
            if k:
                motion.timings["earlier_plans"] = spent
                motion.timings["total"] += spent
            return MotionChoice(plan, motion, k, tuple(tried))
        if first is None:
            first = motion
        tried.append(motion.reason)
        spent += float(motion.timings.get("total", 0.0))
    assert first is not None
    return MotionChoice(result, first, None, tuple(tried))


def is_careful(result: PlanResult) -> bool:
    """Whether the motion of ``result`` is carried carefully: its grasp has a
    ``low_grasp_confidence`` caution (:func:`app.planning.planner.plan_cautions`)."""
    return any(c.kind == "low_grasp_confidence" for c in result.cautions)


class _PhaseFailed(Exception):
    def __init__(self, phase: str, message: str) -> None:
        super().__init__(f"{phase}: {message}")
        self.phase = phase


class OccupiedClearance:
    """Clearance of spheres to the occupied voxels of an SDF, batched and exact in sign.

    The reference is the exact distance from a centre to the nearest occupied voxel centre
    minus half a voxel (the SDF's zero level; :meth:`exact`, a KD-tree over
    ``sdf.occupied_points()``): ``sdf.query`` is truncated at ``truncation_outside`` and
    interpolated, so it cannot serve large arm spheres exactly. :meth:`clearance` screens every
    sphere at once with the grid's exact node distances ``D(v)`` (``sdf.outside_distance``) and
    the distance's 1-Lipschitz bounds ``D(v) - |p - v| <= d(p) <= D(v) + |p - v|`` at the node
    ``v`` nearest to ``p`` (points outside the grid box are first projected onto it, which
    brings them no closer to any voxel). Only spheres whose bounds straddle their needed
    clearance (the surface within about a voxel of the margin) go to the KD-tree, with a
    search radius bounded by that need. So the sign of every value, what the checks use, is the
    reference's; the value itself is exact only near zero.
    """

    def __init__(self, sdf: SceneSDF) -> None:
        self.sdf = sdf
        self.half = 0.5 * sdf.voxel_size
        self.vs = sdf.voxel_size
        self.trunc = float(sdf.config.truncation_outside)
        self.d = sdf.outside_distance.reshape(-1)
        _, Y, Z = sdf.shape
        self.strides = torch.tensor([Y * Z, Z, 1], dtype=torch.long)
        self.lo = torch.as_tensor(sdf.origin, dtype=torch.float64).clone()
        self.hi = self.lo + (torch.tensor(sdf.shape, dtype=torch.float64) - 1.0) * self.vs
        self._tree: cKDTree | None = None
        self._empty: bool | None = None
        self.exact_queries = 0

    def _kdtree(self) -> cKDTree | None:
        if self._empty is None:
            pts = self.sdf.occupied_points(min_height=0.0)
            self._empty = len(pts) == 0
            self._tree = None if self._empty else cKDTree(pts)
        return self._tree

    def exact(self, points: torch.Tensor, bound: float = 1.0) -> torch.Tensor:
        """``points (..., 3)`` -> ``(...)`` the exact distance to the nearest occupied voxel's
        faces (capped at ``bound``; ``bound`` with nothing occupied)."""
        tree = self._kdtree()
        shape = points.shape[:-1]
        if tree is None:
            return torch.full(shape, bound, dtype=torch.float64)
        flat = points.reshape(-1, 3).numpy()
        self.exact_queries += len(flat)
        d, _ = tree.query(flat, distance_upper_bound=bound + self.half)
        d = np.minimum(d - self.half, bound)
        return torch.as_tensor(d, dtype=torch.float64).reshape(shape)

    def clearance(self, points: torch.Tensor, need: torch.Tensor) -> torch.Tensor:
        """``points (B, S, 3)``, ``need (S,)`` -> ``(B, S)``: distance to the occupied voxels'
        faces minus ``need``, with the sign of the exact value (see the class docstring)."""
        shape = points.shape[:-1]
        p = points.reshape(-1, 3)
        nd = need.to(torch.float64).expand(shape).reshape(-1)
        pc = torch.minimum(torch.maximum(p, self.lo), self.hi)
        box = torch.linalg.vector_norm(p - pc, dim=-1)
        node = torch.round((pc - self.lo) / self.vs)
        delta = torch.linalg.vector_norm(pc - (self.lo + node * self.vs), dim=-1)
        ijk = node.long()
        D = self.d[ijk @ self.strides]
        lower = torch.maximum(D - delta, box) - self.half - nd
        upper = torch.where(D < self.trunc, D + delta + box, torch.inf) - self.half - nd
        out = torch.where(lower >= 0.0, lower, upper)
        amb = torch.nonzero((lower < 0.0) & (upper >= 0.0)).squeeze(-1)
        if amb.numel():
            bound = float(nd[amb].max()) + self.vs
            out[amb] = self.exact(p[amb], bound) - nd[amb]
        return out.reshape(shape)


class PhaseChecker:
    """Batched validity of arm configurations ``q (B, 7)`` in one phase of the motion.

    Each term is a clearance minus its margin (>= 0 is valid): the joint limits
    (``limit_fraction`` of each range), the arm spheres above the table and clear of the
    occupied voxels (:class:`OccupiedClearance`), the hand points (and the held object's) clear
    of the SDF. :meth:`check` is the batched check (one FK, one SDF lookup and one screen for
    the whole batch); :meth:`check_one` the reference check of one configuration with exact
    sphere distances (the two agree); :meth:`describe` names the worst term for people.
    """

    def __init__(
        self,
        arm: ArmKinematics,
        sphere_idx: torch.Tensor,
        table_height: float,
        sdf_arm: OccupiedClearance,
        sdf_hand: SceneSDF,
        q_limits: tuple[np.ndarray, np.ndarray],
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
        self.q_lo = torch.as_tensor(q_limits[0], dtype=torch.float64)
        self.q_hi = torch.as_tensor(q_limits[1], dtype=torch.float64)
        self.arm_margin, self.table_margin = arm_margin, table_margin
        self.hand = hand_points
        self.hand_margin, self.hand_table = hand_margin, hand_table
        self.obj = object_points_palm
        self.object_margin, self.object_table = object_margin, object_table
        self.calls = 0

    def terms(self, q: torch.Tensor, exact: bool = False) -> dict[str, torch.Tensor]:
        """Per term ``(B, K)`` clearance minus margin (``exact``: exact sphere distances)."""
        with torch.no_grad():
            self.calls += q.shape[0]
            frames = self.arm.link_frames(q)
            T_palm = frames[:, -1]
            centres = self.arm.spheres_from_frames(frames)[:, self.idx]
            need = self.r + self.arm_margin
            if exact:
                objects = self.sdf_arm.exact(centres) - need
            else:
                objects = self.sdf_arm.clearance(centres, need)
            out = {
                "limits": torch.cat([q - self.q_lo, self.q_hi - q], 1),
                "table": centres[..., 2] - self.r - self.h - self.table_margin,
                "objects": objects,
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

    def check(self, q: np.ndarray) -> np.ndarray:
        """``q (B, 7)`` -> ``(B,)`` bool, the batched check (the joint paths' validity)."""
        return self.ok(torch.as_tensor(np.asarray(q, dtype=np.float64).reshape(-1, 7))).numpy()

    def with_object_margin(self, margin: float) -> PhaseChecker:
        """This check with the held object's margin ``margin`` (its call count carried over)."""
        out = copy.copy(self)
        out.object_margin = float(margin)
        return out

    def check_one(self, q: np.ndarray) -> bool:
        """The reference: one configuration ``(7,)``, exact sphere distances."""
        t = self.terms(torch.as_tensor(np.asarray(q, dtype=np.float64).reshape(1, 7)), exact=True)
        return all(bool(v.min() >= 0.0) for v in t.values())

    def describe(self, q: np.ndarray) -> str:
        t = self.terms(torch.as_tensor(q, dtype=torch.float64).reshape(1, 7), exact=True)
        name, vals = min(t.items(), key=lambda kv: float(kv[1].min()))
        k = int(torch.argmin(vals[0]))
        v = float(vals[0, k])
        if name == "limits":
            j = k % 7
            return (
                f"joint {ARM_JOINT_NAMES[j]} at {float(q[j]):.3f} rad is outside its range "
                f"[{float(self.q_lo[j]):.3f}, {float(self.q_hi[j]):.3f}]"
            )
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
    (orientation kept), starting exactly at ``q_start``.

    Each waypoint is predicted from its neighbour by one damped least-squares step (so the
    joint path follows the line continuously), then every waypoint is solved at once (batched
    IK seeded by the predictions, stopping when all have converged)."""
    q0 = torch.as_tensor(q_start, dtype=torch.float64).reshape(1, 7)
    T0 = arm.fk_palm(q0)[0].numpy()
    dist = float(np.linalg.norm(d_world))
    n = max(1, math.ceil(dist / config.cartesian_step))
    ik_config = replace(config.ik, limit_fraction=config.limit_fraction)
    targets = torch.as_tensor(
        np.stack([_translate(T0, d_world * (k / n)) for k in range(1, n + 1)]), dtype=torch.float64
    )
    mid = 0.5 * (arm.q_min + arm.q_max)
    half = 0.5 * (arm.q_max - arm.q_min) * ik_config.limit_fraction
    lo, hi = mid - half, mid + half
    eye = torch.eye(6, dtype=torch.float64)
    lam2 = ik_config.damping**2
    q = q0
    seeds = []
    with torch.no_grad():
        for k in range(n):
            T, J = arm.jacobian_palm(q)
            e = pose_error(T, targets[k : k + 1])
            JJt = J @ J.transpose(1, 2) + lam2 * eye
            dq = (J.transpose(1, 2) @ torch.linalg.solve(JJt, e[..., None]))[..., 0]
            q = (q + dq.clamp(-ik_config.max_step, ik_config.max_step)).clamp(lo, hi)
            seeds.append(q)
    ik = solve_ik(arm, targets, q_seed=torch.cat(seeds, 0), config=ik_config)
    bad = torch.nonzero(~ik.success).squeeze(-1)
    if bad.numel():
        i = int(bad[0])
        raise _PhaseFailed(
            phase,
            f"no inverse kinematics for waypoint {i + 1} of {n} of the straight palm line "
            f"(position error {1000 * float(ik.position_error[i]):.1f} mm, rotation error "
            f"{float(ik.rotation_error[i]):.3f} rad): the line leaves the arm's reach",
        )
    path = np.vstack([np.asarray(q_start, dtype=np.float64)[None], ik.q.numpy()])
    steps = np.abs(np.diff(path, axis=0))
    over = np.flatnonzero(steps.max(axis=1) > config.max_joint_step)
    if len(over):
        k = int(over[0]) + 1
        j = int(np.argmax(steps[k - 1]))
        raise _PhaseFailed(
            phase,
            f"joint {ARM_JOINT_NAMES[j]} jumps {steps[k - 1, j]:.3f} rad between waypoints "
            f"{k - 1} and {k} of the straight palm line (limit {config.max_joint_step:.3f} rad): "
            "the arm passes a singularity or a joint limit",
        )
    return path


def _via_paths(
    arm: ArmKinematics, q_a: np.ndarray, q_b: np.ndarray, config: MotionConfig
) -> list[np.ndarray]:
    """Candidate via paths ``(M, 7)`` between two free-space configurations, in order of
    preference: the palm over the middle of its two ends, ``via_heights`` above the higher
    end (orientation halfway between the ends'); the palm straight up over the start and over
    the goal at those heights; the ready pose ``q_home``. Poses whose IK (one batched solve)
    fails are left out."""
    T = arm.fk_palm(torch.as_tensor(np.stack([q_a, q_b]))).numpy()
    z_top = max(T[0, 2, 3], T[1, 2, 3])
    R_mid = Slerp([0.0, 1.0], Rotation.from_matrix(T[:, :3, :3]))(0.5).as_matrix()
    poses, seeds, groups = [], [], []
    q_mid = 0.5 * (q_a + q_b)
    for dz in config.via_heights:
        T_mid = np.eye(4)
        T_mid[:3, :3] = R_mid
        T_mid[:2, 3] = 0.5 * (T[0, :2, 3] + T[1, :2, 3])
        T_mid[2, 3] = z_top + dz
        groups.append([len(poses)])
        poses.append(T_mid)
        seeds.append(q_mid)
    for dz in config.via_heights:
        ends = []
        for T_end, q_end in ((T[0], q_a), (T[1], q_b)):
            T_up = T_end.copy()
            T_up[2, 3] = z_top + dz
            ends.append(len(poses))
            poses.append(T_up)
            seeds.append(q_end)
        groups.append(ends)
    ik_config = replace(
        config.ik, limit_fraction=config.limit_fraction, iterations=config.via_ik_iterations
    )
    ik = solve_ik(
        arm,
        torch.as_tensor(np.stack(poses)),
        q_seed=torch.as_tensor(np.stack(seeds)),
        config=ik_config,
    )
    q, ok = ik.q.numpy(), ik.success.numpy()
    out = [q[g] for g in groups if ok[g].all()]
    q_home = np.asarray(config.q_home, dtype=np.float64)
    if not (np.allclose(q_home, q_a) or np.allclose(q_home, q_b)):
        out.append(q_home[None])
    return out


def build_motion(
    result: PlanResult, scene: PlanningScene, config: MotionConfig | None = None
) -> MotionResult:
    """The pick-and-place motion of a feasible plan (see the module docstring).

    Args:
        result: a plan from :class:`~app.planning.planner.JointPlanner`.
        scene: the planning scene it was planned in (``scene.sdf`` built).
        config: settings; the defaults by default.

    Returns:
        A :class:`MotionResult`; on failure ``reason`` names the phase and what failed. A plan
        with a ``low_grasp_confidence`` caution is carried carefully (:func:`is_careful`:
        ``config.careful_carry`` instead of ``config.carry``; ``careful`` says so).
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
    careful = is_careful(result)
    if careful:
        config = replace(config, carry=config.careful_carry)
    out = MotionResult(False, None, "", "", timings, careful=careful)
    try:
        segments = _build(result, scene, config, arm, out)
        out.success, out.motion = True, PickPlaceMotion(segments)
    except _PhaseFailed as exc:
        out.reason, out.failed_phase = str(exc), exc.phase
    total = time.perf_counter() - t_start
    timings["other"] = max(0.0, total - sum(timings.values()))
    timings["total"] = sum(timings.values())
    return out


@dataclass
class _Geometry:
    """What the phase checks share: sphere subsets, hand and object points, the SDFs."""

    idx_all: torch.Tensor
    idx_arm: torch.Tensor
    hand_open: torch.Tensor
    hand_release: torch.Tensor
    hand_closed: torch.Tensor
    obj_palm: torch.Tensor
    body_palm: torch.Tensor
    occ_env: OccupiedClearance
    occ_with_obj: OccupiedClearance
    sdf_env: SceneSDF


def phase_checkers(
    result: PlanResult,
    scene: PlanningScene,
    config: MotionConfig | None = None,
    arm: ArmKinematics | None = None,
) -> dict[str, PhaseChecker]:
    """The validity check of each moving phase of the motion of ``result`` (see the module
    docstring): ``pre_grasp``, ``approach``, ``lift``, ``transfer``, ``descend``, ``retreat``
    (the lift's held-object margin is relative to where the object stands: ``lift_slack``)."""
    c = config or MotionConfig()
    arm = arm or ArmKinematics()
    if scene.sdf is None:
        raise ValueError("scene.sdf is not built: use PlanningScene.build")
    s = float(result.grasp.preshape)
    q_g = np.asarray(result.grasp.q, dtype=np.float64)
    mid = 0.5 * (arm.q_min + arm.q_max).numpy()
    half = 0.5 * (arm.q_max - arm.q_min).numpy() * c.limit_fraction
    limits = (mid - half, mid + half)
    h = float(scene.table_height)
    sdf_env = scene.sdf
    all_idx = [i for i, n in enumerate(arm.sphere_links) if n not in _EXCLUDED_SPHERE_LINKS]
    arm_only = [i for i in all_idx if arm.sphere_links[i] not in _HAND_RIGID_LINKS]
    pre = torch.tensor([s], dtype=torch.float64)
    ppl = c.hand_points_per_link
    Z_O = np.asarray(scene.Z_O, dtype=np.float64)
    rng = np.random.default_rng(c.seed)
    n_obj = min(c.n_object_points, Z_O.shape[0])
    obj_world = Z_O[rng.choice(Z_O.shape[0], n_obj, replace=False)]
    # The held object's unseen side: its observed points' camera shadows up to hidden_depth_m
    # (voxel centres of the marked body), checked in the transfer with the observed points.
    body_world = obj_world
    if c.hidden_depth_m > 0.0 and scene.pick_camera is not None:
        marked = scene.sdf.marks(
            Z_O, columns=False, camera_origin=scene.pick_camera, shadow_length=c.hidden_depth_m
        )
        centres = scene.sdf.origin + np.argwhere(marked) * scene.sdf.voxel_size
        if centres.shape[0]:
            pick = rng.choice(centres.shape[0], min(n_obj, centres.shape[0]), replace=False)
            body_world = np.concatenate([obj_world, centres[pick]], 0)
    T_g = arm.fk_palm(torch.as_tensor(q_g)[None])[0].numpy()
    T_palm_world_g = np.linalg.inv(T_g)
    # The pick object is an obstacle for the arm before the grasp.
    sdf_with_obj = sdf_env.copy()
    sdf_with_obj.add_object(Z_O)
    g = _Geometry(
        idx_all=torch.tensor(all_idx, dtype=torch.long),
        idx_arm=torch.tensor(arm_only, dtype=torch.long),
        hand_open=hand_points_palm(
            pre, proximal=float(result.grasp.open_flex), distal=0.0, points_per_link=ppl
        )[0],
        hand_release=hand_points_palm(
            pre, proximal=HAND_DRIVES.proximal_release, distal=0.0, points_per_link=ppl
        )[0],
        hand_closed=hand_points_palm(pre, points_per_link=ppl)[0],
        obj_palm=torch.as_tensor(obj_world @ T_palm_world_g[:3, :3].T + T_palm_world_g[:3, 3]),
        body_palm=torch.as_tensor(body_world @ T_palm_world_g[:3, :3].T + T_palm_world_g[:3, 3]),
        occ_env=OccupiedClearance(sdf_env),
        occ_with_obj=OccupiedClearance(sdf_with_obj),
        sdf_env=sdf_env,
    )

    def checker(**kw) -> PhaseChecker:
        base = {
            "arm_margin": c.arm_margin,
            "table_margin": c.table_margin,
            "hand_margin": c.hand_margin,
            "sdf_hand": g.sdf_env,
        }
        base.update(kw)
        return PhaseChecker(arm, table_height=h, q_limits=limits, **base)

    # The standoff keeps the open fingertips clear of the pick object at the pre-grasp pose: the
    # free-space path there keeps the whole hand off it too (it must not brush it on the way).
    free_pre = checker(
        sphere_idx=g.idx_all,
        sdf_arm=g.occ_with_obj,
        hand_points=g.hand_open,
        hand_table=True,
        sdf_hand=sdf_with_obj,
    )
    contact_pre = checker(
        sphere_idx=g.idx_arm,
        sdf_arm=g.occ_with_obj,
        hand_points=g.hand_open,
        hand_margin=0.0,
        hand_table=False,
        table_margin=0.0,
    )

    def held_contact(object_margin: float) -> PhaseChecker:
        return checker(
            sphere_idx=g.idx_arm,
            sdf_arm=g.occ_env,
            hand_points=g.hand_closed,
            hand_margin=0.0,
            hand_table=False,
            table_margin=0.0,
            object_points_palm=g.obj_palm,
            object_margin=object_margin,
            object_table=False,
        )

    contact_held = held_contact(0.0)
    # The lift starts where the object stands: as deep in the environment's zero level as the
    # perceived neighbours put it (its deepest point of all, not only of the checked sample),
    # and no deeper on the way up.
    with torch.no_grad():
        start = float(sdf_env.query(torch.as_tensor(Z_O), include_table=False).min())
    lift_held = held_contact(start - c.lift_slack if start < 0.0 else 0.0)
    free_held = checker(
        sphere_idx=g.idx_all,
        sdf_arm=g.occ_env,
        hand_points=g.hand_closed,
        hand_table=True,
        object_points_palm=g.body_palm,
        object_margin=c.object_margin,
        object_table=True,
    )
    contact_post = checker(
        sphere_idx=g.idx_arm,
        sdf_arm=g.occ_env,
        hand_points=g.hand_release,
        hand_margin=0.0,
        hand_table=False,
        table_margin=0.0,
    )
    return {
        "pre_grasp": free_pre,
        "approach": contact_pre,
        "lift": lift_held,
        "transfer": free_held,
        "descend": contact_held,
        "retreat": contact_post,
    }


def _transfer_checker(ch: PhaseChecker, ends: np.ndarray, c: MotionConfig) -> PhaseChecker:
    """The transfer's check for its two ``ends (2, 7)``: the held object's margin lowered to
    the clearance the closer end holds it at, less ``lift_slack``, when that is below
    ``object_margin`` (never by more than ``transfer_end_slack``: closer ends stay invalid)."""
    if ch.obj is None:
        return ch
    with torch.no_grad():
        clear = float(ch.terms(torch.as_tensor(ends, dtype=torch.float64))["object"].min())
    clear += ch.object_margin
    if clear >= ch.object_margin:
        return ch
    margin = max(clear - c.lift_slack, ch.object_margin - c.transfer_end_slack)
    return ch.with_object_margin(margin)


def _build(
    result: PlanResult,
    scene: PlanningScene,
    c: MotionConfig,
    arm: ArmKinematics,
    out: MotionResult,
) -> list[MotionSegment]:
    timings = out.timings
    q_g = np.asarray(result.grasp.q, dtype=np.float64)
    q_p = np.asarray(result.place.q, dtype=np.float64)
    s = float(result.grasp.preshape)
    f = float(result.grasp.open_flex)
    f_rel = HAND_DRIVES.proximal_release  # every hand releases spread
    q_home = np.asarray(c.q_home, dtype=np.float64)
    if q_home.shape != (7,):
        raise ValueError(f"q_home must have 7 joints, got {q_home.shape}")
    vel, acc = np.asarray(ARM_VEL_LIMITS), np.asarray(ARM_ACC_LIMITS)
    vs = c.cartesian_velocity_scale
    T_g = arm.fk_palm(torch.as_tensor(q_g)[None])[0].numpy()
    T_p = arm.fk_palm(torch.as_tensor(q_p)[None])[0].numpy()

    def timed(name: str, fn):
        ts = time.perf_counter()
        try:
            return fn()
        finally:
            timings[name] = time.perf_counter() - ts

    checkers = timed("setup", lambda: phase_checkers(result, scene, c, arm))
    q_lo = checkers["transfer"].q_lo.numpy()
    q_hi = checkers["transfer"].q_hi.numpy()

    def count() -> None:
        out.validity_checks = sum(ch.calls for ch in {id(v): v for v in checkers.values()}.values())

    def line_phase(
        phase: str, q_from: np.ndarray, d_world: np.ndarray, reverse: bool, skip: int
    ) -> np.ndarray:
        """A straight-line phase: IK waypoints from ``q_from``, reversed so that it ends there
        when ``reverse``, every waypoint checked in one batch (``skip``: the index the planner
        already checked, the grasp or the placement, where the hand touches the object)."""
        path = _cartesian_line(arm, q_from, d_world, c, phase)
        if reverse:
            path = path[::-1].copy()
        ch = checkers[phase]
        ok = ch.check(path)
        ok[skip] = True
        count()
        if not ok.all():
            k = int(np.argmin(ok))
            raise _PhaseFailed(phase, f"waypoint {k} of {len(path) - 1}: {ch.describe(path[k])}")
        return path

    def joint_path(phase: str, q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
        ch = checkers[phase]
        for label, q in (("start", q_a), ("goal", q_b)):
            if np.any(q < q_lo - 1e-9) or np.any(q > q_hi + 1e-9):
                j = int(np.argmax(np.maximum(q_lo - q, q - q_hi)))
                raise _PhaseFailed(
                    phase,
                    f"the {label} configuration has joint {ARM_JOINT_NAMES[j]} at {q[j]:.3f} rad, "
                    f"outside {c.limit_fraction:.0%} of its range [{q_lo[j]:.3f}, {q_hi[j]:.3f}]",
                )
        ends = ch.check(np.stack([q_a, q_b]))
        for label, q, ok in (("start", q_a, ends[0]), ("goal", q_b, ends[1])):
            if not ok:
                raise _PhaseFailed(phase, f"the {label} configuration: {ch.describe(q)}")
        res = plan_joint_path(
            q_a, q_b, ch.check, q_lo, q_hi, c.transfer, vias=lambda: _via_paths(arm, q_a, q_b, c)
        )
        count()
        out.path_timings[phase] = dict(res.timings)
        if not res.success:
            raise _PhaseFailed(phase, res.reason)
        assert res.method is not None
        out.path_methods[phase] = res.method
        return res.path

    approach = T_g[:3, 2]
    up = np.array([0.0, 0.0, 1.0])
    # Straight lines, each starting from the exact grasp / place configuration.
    approach_path = timed(
        "approach",
        lambda: line_phase("approach", q_g, -c.pregrasp_standoff * approach, True, -1),
    )
    q_pre_grasp = approach_path[0]
    lift_path = timed("lift", lambda: line_phase("lift", q_g, c.lift_height * up, False, 0))
    descend_path = timed(
        "descend", lambda: line_phase("descend", q_p, c.descend_height * up, True, -1)
    )
    retreat_dir = -T_p[:3, 2]
    retreat_path = timed(
        "retreat",
        lambda: line_phase("retreat", q_p, c.retreat_distance * retreat_dir, False, 0),
    )
    # Free-space joint paths.
    pre_grasp_path = timed("pre_grasp", lambda: joint_path("pre_grasp", q_home, q_pre_grasp))
    checkers["transfer"] = _transfer_checker(
        checkers["transfer"], np.stack([lift_path[-1], descend_path[0]]), c
    )
    transfer_path = timed(
        "transfer", lambda: joint_path("transfer", lift_path[-1], descend_path[0])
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
        return slowed_down(tr, k * (1.0 + 1e-3), dt=c.dt)

    def retreat_segment(path: np.ndarray, s: float, f_rel: float) -> MotionSegment:
        """The retreat in two straight lines, each from rest to rest: the release's back-off
        (``HAND_DRIVES.release_backoff_m``; the hand opens again at its end when a finger was
        stopped) and the rest."""
        n = path.shape[0] - 1
        k = min(n - 1, round(HAND_DRIVES.release_backoff_m / c.retreat_distance * n))
        if k < 1:
            return MotionSegment("retreat", line(path, c.retreat_distance), "open", s, f_rel)
        first = line(path[: k + 1], c.retreat_distance * k / n)
        rest = line(path[k:], c.retreat_distance * (n - k) / n)
        return MotionSegment(
            "retreat", first.then(rest), "open", s, f_rel, backoff_t=first.duration
        )

    ts = time.perf_counter()
    segments = [
        MotionSegment("pre_grasp", param(pre_grasp_path, 1.0), "open", s, f),
        MotionSegment("approach", line(approach_path, c.pregrasp_standoff), "open", s, f),
        MotionSegment("close", JointTrajectory.hold(q_g, c.close_duration, c.dt), "close", s, f),
        MotionSegment("lift", line(lift_path, c.lift_height), "hold", s, f),
        MotionSegment("transfer", carried(transfer_path), "hold", s, f),
        MotionSegment("descend", line(descend_path, c.descend_height), "hold", s, f),
        MotionSegment("open", JointTrajectory.hold(q_p, c.open_duration, c.dt), "open", s, f_rel),
        retreat_segment(retreat_path, s, f_rel),
    ]
    timings["time_parameterize"] = time.perf_counter() - ts
    return segments
