"""The joint pick-and-place planner (paper Eq. 4) and its two baselines, on one harness.

Decision variables per start, ``x (B, 15)``: arm joints at the grasp ``q_g`` (7), the hand
preshape ``s`` (1), arm joints at the placement ``q_p`` (7). The placement ``x_p`` (SE(2): x, y of
the object cloud's centroid, yaw of its object frame) is derived from the two palm poses: the
object moves rigidly with the palm, ``T_move = FK(q_p) @ inv(FK(q_g))``, and the constraints keep
it upright and at its original height (same face down, on the table). This is the variant of the
paper's public code.

Objective (minimised): ``w_place * -log H(x_p) + w_grasp * -log F(theta_g) + w_prior * -log
prior(theta_g)``.

Constraints (augmented Lagrangian, :mod:`app.planning.optim`):

* equalities: upright (2), height (1);
* inequalities: ``x_p`` inside the place region (4); object points clear of the other objects at
  the placement (``SDF >= object_clearance``); gripper points clear of them
  (``>= gripper_clearance``); the hand clear of the table and the neighbours at the grasp; arm
  spheres above the table and clear of the other objects at the grasp and the placement (sphere
  radii capped just below the SDF's truncation distance);
* bounds: joint limits (``limit_fraction`` of each range) and the preshape range.

Methods (the first two share their first stage):

* grasp stage: the grasp problem alone (grasp terms and constraints) from the best IK-feasible
  grasps sampled from the MDN prior (:func:`choose_grasp_starts`: the samples rated best first,
  the others only when none of those is clear); the solutions ranked (clear grasps by F first).
* ``sequential``: the grasp stage, the best grasp fixed, then the placement problem for that
  grasp from ``grasp_first_rows`` placement starts.
* ``joint``: the grasp stage, then all of it at once over ``n_starts`` starts: the sequential
  method's placement starts for its grasp, with that grasp fixed (they follow the sequential
  solve exactly: every start's path is independent of the batch), and the best ranked grasps
  paired with their best placements, free to move both. The joint search thus contains the
  sequential plan, and its F * H is never below it.
* ``sampling``: many high-F grasps and collision-free placements paired at random, refined only
  for feasibility, the best feasible pair by ``F * H`` kept.

Every method's last solve ends with a restoration step: the starts that ended within
``restore_length`` / ``restore_angle`` of feasibility are projected onto the constraints before
the plan is reported infeasible. Above ``objective_alpha`` the solver sees the objective
rescaled (:func:`objective_scale`), so a large alpha is not ill-conditioned. A plan with no
feasible start says why (:class:`Infeasibility`).

:meth:`JointPlanner.iterate` yields a :class:`PlanIterate` for the candidates of each start
generation and for every solver iteration (stream and cancel by stopping the iteration), and
finally the :class:`PlanResult`.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable, Generator, Iterator
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
import torch

from app.errors import InputError, PnpError
from app.planning import costs
from app.planning.arm import (
    ArmKinematics,
    IKConfig,
    hand_points_palm,
    open_flex_for,
    solve_ik,
    with_unseen_side,
)
from app.planning.grasp_model import GraspModel, ObjectGraspScorer
from app.planning.optim import ALConfig, ConstrainedProblem, LBFGSConfig, solve_augmented_lagrangian
from app.planning.place_starts import PlaceStartConfig, place_starts
from app.planning.placement import GaussianTargetLikelihood, PlacementLikelihood
from app.planning.sdf import SceneSDF, SDFConfig
from app.robot.model import HAND_DRIVES
from app.types import SE2, PlaceRegion

__all__ = [
    "METHODS",
    "GraspSolution",
    "GraspTry",
    "Infeasibility",
    "JointPlanner",
    "NoFeasiblePlan",
    "PlaceSolution",
    "PlanIterate",
    "PlanRequest",
    "PlanResult",
    "PlannerConfig",
    "PlanningScene",
    "StartSolutions",
    "StraightLines",
    "alpha_ladder",
    "choose_grasp_starts",
    "objective_scale",
]

Method = Literal["joint", "sequential", "sampling"]
METHODS: tuple[str, ...] = ("joint", "sequential", "sampling")
CONSTRAINTS: tuple[str, ...] = (
    "upright",
    "height",
    "place_region",
    "object_clearance",
    "gripper_clearance",
    "grasp_clearance",
    "arm_above_table",
    "arm_clearance",
    "reach",
    "line_clearance",
    "joint_limits",
)


class NoFeasiblePlan(PnpError):
    """No start reached a plan that honours every constraint; the message says which failed."""


# --------------------------------------------------------------------------------------------
# Inputs
# --------------------------------------------------------------------------------------------


@dataclass
class PlanningScene:
    """What the planner knows of a scene: sensor-derived clouds and the task's region.

    Attributes:
        Z_O: ``(N, 3)`` world points of the object to move.
        Z_E: ``(M, 3)`` world points of everything else above the table.
        table_height: world z of the table top.
        place_region: where the object may be placed.
        camera_origin: ``(3,)`` camera position in the world (shadows in the SDF), or None.
        sdf: the environment SDF; built from the above by :meth:`build`.
        pick_camera_origin: ``(3,)`` where the camera stands for ``Z_O``'s rays when the pick
            object's cloud was moved by a rigid motion ``T`` since the capture (a rearrangement's
            carried object): ``T`` applied to ``camera_origin``, so that the rays from it to the
            moved points are the rays the camera saw them along; None: ``camera_origin``.
            Read through :attr:`pick_camera`.
    """

    Z_O: np.ndarray
    Z_E: np.ndarray
    table_height: float
    place_region: PlaceRegion
    camera_origin: np.ndarray | None = None
    sdf: SceneSDF | None = field(default=None, repr=False)
    pick_camera_origin: np.ndarray | None = None

    @property
    def pick_camera(self) -> np.ndarray | None:
        """``(3,)`` the camera position the pick object's unseen side is read from (its points'
        rays: the open-hand choice, the carried object's unseen side), or None."""
        return self.camera_origin if self.pick_camera_origin is None else self.pick_camera_origin

    @classmethod
    def build(
        cls,
        Z_O: np.ndarray,
        Z_E: np.ndarray,
        table_height: float,
        place_region: PlaceRegion,
        camera_origin: np.ndarray | None = None,
        sdf_config: SDFConfig | None = None,
    ) -> PlanningScene:
        Z_O = np.asarray(Z_O, dtype=np.float64).reshape(-1, 3)
        if Z_O.shape[0] < 10:
            raise InputError("Z_O", f"the pick object has only {Z_O.shape[0]} observed points")
        sdf = SceneSDF.build(Z_E, table_height, camera_origin, sdf_config)
        return cls(
            Z_O,
            np.asarray(Z_E).reshape(-1, 3),
            float(table_height),
            place_region,
            camera_origin,
            sdf,
        )


@dataclass(frozen=True)
class PlanRequest:
    """What the operator asks for: a method, a target placement and its weight ``alpha``."""

    target: SE2
    alpha: float
    method: str = "joint"

    def validate(self, region: PlaceRegion) -> None:
        if self.method not in METHODS:
            raise InputError("method", f"unknown method '{self.method}'; one of {list(METHODS)}")
        a = self.alpha
        if not (isinstance(a, int | float) and math.isfinite(a) and a > 0):
            raise InputError("alpha", f"must be a finite number > 0, got {a}")
        t = self.target
        if not all(math.isfinite(v) for v in (t.x, t.y, t.yaw)):
            raise InputError("target", f"must be finite numbers, got {(t.x, t.y, t.yaw)}")
        if not region.contains(t.x, t.y):
            raise InputError(
                "target",
                f"({t.x:.3f}, {t.y:.3f}) is outside the place region "
                f"x {region.min[0]:.3f}..{region.max[0]:.3f}, "
                f"y {region.min[1]:.3f}..{region.max[1]:.3f}",
            )


@functools.lru_cache(maxsize=4)
def _distal_index(points_per_link: int) -> torch.Tensor:
    """Indices of the distal links' points in :func:`hand_points_palm` with ``palm_grid=2``:
    the palm's 2 x 2 x 2 first, then per finger its proximal and its distal link, 5 rows of
    ``points_per_link`` each. Cached: the solver asks for it at every evaluation."""
    per_link = 5 * points_per_link
    start = [8 + (2 * i + 1) * per_link for i in range(3)]
    return torch.cat([torch.arange(a, a + per_link) for a in start])


def _release_hand(
    preshape: torch.Tensor, open_hands: list[torch.Tensor], points_per_link: int
) -> torch.Tensor:
    """``(B, Q, 3)`` the distal links' sweep points (palm frame) of the hand open at the release
    (``HAND_DRIVES.proximal_release``); ``open_hands`` are those of the straight and the spread
    hand, reused where the release is one of them."""
    d = HAND_DRIVES
    for flex, pts in zip((d.proximal_open, d.proximal_spread), open_hands, strict=True):
        if d.proximal_release == flex:
            return pts
    return hand_points_palm(
        preshape,
        proximal=d.proximal_release,
        distal=0.0,
        points_per_link=points_per_link,
        palm_grid=2,
    )[:, _distal_index(points_per_link)]


def _sweep(points: torch.Tensor, length: float, fractions: tuple[float, ...]) -> torch.Tensor:
    """``(B, F * Q, 3)``: the palm-frame points ``(B, Q, 3)`` moved back along the palm's
    approach axis (its z) by each fraction of ``length`` (fraction by fraction, ``F`` of them),
    where a straight palm line takes them."""
    back = torch.zeros(len(fractions), 3, dtype=points.dtype)
    back[:, 2] = torch.tensor([f * length for f in fractions], dtype=points.dtype)
    moved = points[:, None] - back[None, :, None, :]
    return moved.reshape(points.shape[0], len(fractions) * points.shape[1], 3)


def _heights(T: torch.Tensor, local: torch.Tensor) -> torch.Tensor:
    """``(B, P)`` world z of the points ``T (B, 4, 4) @ local (B, P, 3)``."""
    return torch.einsum("bj,bpj->bp", T[:, 2, :3], local) + T[:, 2, 3:4]


@dataclass(frozen=True)
class StraightLines:
    """The straight palm lines the motion adds around the grasp and the placement (metres):
    the approach from ``standoff`` back along the palm's approach axis, the lift over ``lift``,
    the descent over ``descend``, the retreat by ``retreat`` back along the approach axis. The
    planner keeps each line's far end within the arm's reach (wrist centre within
    ``reach_margin`` of the shoulder-to-wrist range) and the open fingers' distal links
    (``sweep_points_per_link`` points along each) clear of the other objects by
    ``sweep_clearance`` (along the approach, of the table as well: the open fingertips reach
    lower than the closed hand) where the motion moves the hand open: at the grasp and at the
    placement, and at the ``sweep_fractions`` of the approach and of the retreat from them (the
    approach with the grasp's open hand, the retreat with the release's,
    ``HAND_DRIVES.proximal_release``); :class:`app.planning.motion.MotionConfig` builds the same
    lines and checks them with as many points per link."""

    # The open fingertips reach 0.126 m in front of the palm: from 0.15 m back they are clear of
    # the object, so the free-space path to the pre-grasp pose can keep the whole open hand off
    # the pick object (a shorter standoff leaves them straddling it, swept in from the side).
    standoff: float = 0.15
    lift: float = 0.15
    # The targets lie in gaps between tall objects (the presets stand up to 0.25 m): from 0.25 m
    # above the placement the carried object goes down into the gap straight, instead of being
    # swung into it sideways at the end of the transfer, where the part of it the camera did not
    # see (and any shift in the hand) met the gap's sides. The lift stays the grasp trials'.
    descend: float = 0.25
    retreat: float = 0.10
    reach_margin: float = 0.02
    sweep_clearance: float = 0.003
    # As dense as the motion's check (``MotionConfig.hand_points_per_link``): with 2 points per
    # link a distal link that the solver kept 1 mm clear at the placement of gen-s0-016 was
    # 1.7 mm into a neighbour between its points, and the motion refused the retreat.
    sweep_points_per_link: int = 4
    # A spread open hand's fingertips lean 23 mm outward: a quarter of the way up the retreat
    # they pass the top edge of a neighbour beside the placement that they clear at the
    # release itself; on gen-s0-033 one came within 0.4 mm of an overhang 8 cm up. The whole
    # line is checked, every eighth of it: at every quarter, the fingertips of gen-s0-042 were
    # clear at 0.75 and 1 of the retreat and 1 mm into a neighbour at 0.9, where the motion
    # checks them (its waypoints are 1 cm apart).
    sweep_fractions: tuple[float, ...] = tuple(i / 8 for i in range(9))


def _solver_budget(outer_iterations: int) -> ALConfig:
    """The planner's augmented-Lagrangian settings with ``outer_iterations`` outer steps of 12
    L-BFGS iterations, one evaluation each; feasibility to 1 mm."""
    return ALConfig(
        outer_iterations=outer_iterations,
        inner=LBFGSConfig(max_iterations=12, trials_per_iteration=1),
        mu_initial=1e3,
        mu_growth=10.0,
        mu_max=1e7,
        tolerance=1e-3,
    )


def _restore_budget() -> ALConfig:
    """The restoration step's settings: one outer step of 12 L-BFGS iterations at a penalty
    ten times the main solve's first; first steps of 1 cm / 0.01 rad (a near miss is within a
    few mm of its answer). On the shipped scenes and the first five generated ones, 2 or 3 outer
    steps gave the same plans (to 5 mm and 0.005 in F * H) at twice or three times the cost."""
    return ALConfig(
        outer_iterations=1,
        inner=LBFGSConfig(max_iterations=12, trials_per_iteration=1, first_step=0.01),
        mu_initial=1e4,
        mu_growth=10.0,
        mu_max=1e8,
        tolerance=1e-3,
    )


def _continuation_budget() -> ALConfig:
    """One continuation step of the alpha ladder (:func:`alpha_ladder`): the restoration's
    settings (one outer step of 12 L-BFGS iterations at its penalty: the starts are the previous
    alpha's solutions, feasible or nearly so, and their constraints should stay satisfied while
    the objective moves them; first steps of 1 cm / 0.01 rad)."""
    return _restore_budget()


def alpha_ladder(alpha: float, alpha_ref: float, max_steps: int) -> tuple[float, ...]:
    """The alphas of the joint method's continuation from ``alpha_ref`` to ``alpha``: the
    decades ``alpha_ref * 10**k`` strictly between them (up or down), then ``alpha`` itself;
    empty at ``alpha == alpha_ref``. At most ``max_steps`` (the decades nearest
    ``alpha_ref`` are kept, the last step goes to ``alpha``). The ladder of an alpha that is a
    decade of ``alpha_ref`` is a prefix of the ladder of every farther decade on its side,
    which makes their candidate sets nested (see :meth:`JointPlanner._joint`)."""
    if alpha == alpha_ref:
        return ()
    up = alpha > alpha_ref
    steps: list[float] = []
    k = 1
    while True:
        a = alpha_ref * 10.0**k if up else alpha_ref / 10.0**k
        # a decade equal to alpha (to rounding) is alpha itself
        if (a >= alpha * (1 - 1e-9)) if up else (a <= alpha * (1 + 1e-9)):
            break
        steps.append(a)
        k += 1
    steps = steps[: max(0, max_steps - 1)]
    return (*steps, float(alpha))


def objective_scale(alpha: float, alpha_ref: float, placement_only: torch.Tensor) -> torch.Tensor:
    """``(B,)`` factor of each start's objective in the solver, so that its scale against the
    augmented-Lagrangian penalty (tuned at ``alpha_ref``) does not grow with ``alpha``.

    ``-log H`` is ``alpha / 2 * ||e||^2``: at a large alpha its gradient outweighs the penalty
    of every constraint, the solver ends far from feasibility or at the first feasible point
    it meets, and raising alpha moves the plan away from the target. A positive factor does
    not change a problem's minimisers, only its conditioning: a start whose objective is
    ``-log H`` alone (its grasp fixed, ``placement_only (B,)``) is scaled by ``alpha_ref /
    alpha`` (the same problem at every alpha, as it should be: its minimiser does not depend
    on alpha); a start with the grasp terms too by ``alpha_ref / max(alpha, alpha_ref)``
    (unchanged up to ``alpha_ref``, where the grasp terms set the scale)."""
    full = alpha_ref / max(alpha, alpha_ref)
    only = alpha_ref / alpha
    return torch.where(
        placement_only,
        torch.full(placement_only.shape, only, dtype=torch.float64),
        torch.full(placement_only.shape, full, dtype=torch.float64),
    )


@dataclass(frozen=True)
class PlannerConfig:
    """Settings of :class:`JointPlanner`.

    Attributes:
        n_starts: batched starts of the solver.
        w_place, w_grasp, w_prior: objective weights. 1, 1 is Eq. (4) itself (maximise F * H;
            ``alpha`` already weighs the placement); the paper's public code uses 15, 1, 0.5,
            which trades F for H well beyond the F * H optimum.
        object_clearance, gripper_clearance: SDF thresholds at the placement (m).
        grasp_clearance: hand points clear of the neighbours and the table at the grasp (m).
        arm_clearance: arm spheres clear of the other objects at the grasp and the placement (m;
            slack for the straight approach and descent lines the motion adds around them).
        place_lift: the object is released this far above its pick height (m).
        limit_fraction: joint-limit bounds as a fraction of each range (the paper's code: 0.9).
        n_grasp_samples: MDN samples scored for grasp starts.
        n_grasp_starts: best grasps (IK-feasible, collision-free) kept as grasp starts.
        n_place_grasps: grasps for which placement starts are computed.
        n_grasp_first_starts: placement starts of the grasp-first plan: the sequential
            baseline's second stage, and the joint starts that keep the best grasp of the grasp
            stage fixed (so the joint search contains the sequential plan; the other
            ``n_starts - n_grasp_first_starts`` joint starts move grasp and placement together).
        n_object_points, hand_points_per_link: point budget of the collision terms.
        subsample_margin: extra object clearance in the solver, which sees ``n_object_points``
            of the cloud (the final check uses every point).
        lines: the straight approach, lift, descent and retreat lines whose ends must be
            within reach.
        al: the augmented-Lagrangian settings of the joint problem and of the placement
            problem; grasp_al: those of the grasp problem (the grasp stage every method but
            sampling starts with); ik: the IK settings; place: the place starts.
        feasibility_tol: a plan is feasible when its worst violation is below this (m / rad).
        objective_alpha: the alpha at which the solver's penalty settings hold; above it the
            objective is normalised (:func:`objective_scale`: divided by ``alpha /
            objective_alpha``, which changes no minimiser) so a large alpha is not
            ill-conditioned.
        restore_length, restore_angle: a start that ends infeasible but within these of
            feasibility (m on every length constraint, rad on upright and the joint limits) is
            a near miss: the restoration step projects it onto the constraints (the nearest
            feasible point in joint space, solved with ``restore_al``) before the plan is
            reported infeasible; ``restore_rounds``: a start still a near miss after a round
            gets another, at a ten times higher penalty (at most this many rounds).
        continuation_al, max_continuation_steps: the joint method at an alpha other than
            ``objective_alpha`` solves at ``objective_alpha`` first, then continues its batch
            along :func:`alpha_ladder` (at most ``max_continuation_steps`` steps), each step
            solved with ``continuation_al`` and keeping, per start, the better of its point
            before and after the step (:meth:`JointPlanner._joint`).
        caution_p_grasp: a feasible plan whose F is below this carries a
            ``low_grasp_confidence`` :class:`Caution` (README, "Grasp confidence": executed
            plans rated this low are placed far less often than the others).
        alternatives: feasible starts kept beside the plan, next best first
            (:attr:`PlanResult.alternatives`: what the motion falls back to when the plan has
            none, :func:`app.planning.motion.build_motion_or_next`); starts whose grasp and
            placement palm positions are both within ``alternative_distinct_m`` of a kept one
            are the same plan and left out.
        seed: seeds the MDN samples, IK restarts and k-means.
    """

    n_starts: int = 32
    w_place: float = 1.0
    w_grasp: float = 1.0
    w_prior: float = 0.05
    object_clearance: float = 0.015
    gripper_clearance: float = 0.025
    grasp_clearance: float = 0.005
    arm_clearance: float = 0.02
    place_lift: float = 0.005
    limit_fraction: float = 0.9
    n_grasp_samples: int = 512
    n_grasp_starts: int = 16
    n_place_grasps: int = 4
    n_grasp_first_starts: int = 16
    n_object_points: int = 64
    subsample_margin: float = 0.003
    hand_points_per_link: int = 4
    al: ALConfig = field(default_factory=lambda: _solver_budget(outer_iterations=4))
    grasp_al: ALConfig = field(default_factory=lambda: _solver_budget(outer_iterations=2))
    ik: IKConfig = field(
        default_factory=lambda: IKConfig(iterations=40, restarts=4, rotation_tol=2e-3)
    )
    place: PlaceStartConfig = field(
        default_factory=lambda: PlaceStartConfig(n_yaws=8, max_starts=24)
    )
    lines: StraightLines = field(default_factory=StraightLines)
    feasibility_tol: float = 2e-3
    objective_alpha: float = 10.0
    # 10 mm: the 0.25 m descent's pre-place pose left the best start of gen-s0-006 and
    # gen-s0-019 (joint, alpha 10) 5.6 / 6.9 mm out of reach; within 10 mm both are restored.
    restore_length: float = 0.01
    restore_angle: float = 0.05
    restore_al: ALConfig = field(default_factory=_restore_budget)
    restore_rounds: int = 2
    continuation_al: ALConfig = field(default_factory=_continuation_budget)
    max_continuation_steps: int = 3
    caution_p_grasp: float = 0.1
    alternatives: int = 3
    alternative_distinct_m: float = 0.005
    seed: int = 0

    @property
    def grasp_first_rows(self) -> int:
        """Placement starts of the grasp-first plan (the sequential baseline's second stage and
        the joint starts with the grasp fixed): ``n_grasp_first_starts``, at most half of
        ``n_starts`` so the joint batch keeps as many starts that move the grasp."""
        return max(1, min(self.n_grasp_first_starts, self.n_starts // 2))


# --------------------------------------------------------------------------------------------
# Results
# --------------------------------------------------------------------------------------------


@dataclass
class GraspSolution:
    """The grasp of a plan: arm joints ``q (7,)``, the finger spread ``preshape`` (rad), the
    palm pose ``T_world_palm (4, 4)`` and the open hand's proximal flex ``open_flex`` (rad:
    straight or spread, :func:`app.planning.arm.open_flex_for`)."""

    q: np.ndarray  # (7,)
    preshape: float
    T_world_palm: np.ndarray  # (4, 4)
    open_flex: float = HAND_DRIVES.proximal_open


@dataclass
class PlaceSolution:
    q: np.ndarray  # (7,)
    x_p: np.ndarray  # (3,) x, y, yaw
    T_world_palm: np.ndarray  # (4, 4)


@dataclass
class StartSolutions:
    """Every start's solution at the end of the solve (``B`` starts), best or not: what the
    planner's own grasp trials (:mod:`app.sim.grasp_mining`) try.

    Attributes:
        T_world_palm_grasp: ``(B, 4, 4)`` palm pose of each start's grasp; preshape ``(B,)``.
        T_world_palm_place: ``(B, 4, 4)`` palm pose of each start's placement.
        p_grasp, p_place: ``(B,)`` F and H of each start.
        feasible: ``(B,)`` each start satisfies every constraint.
        open_flex: ``(B,)`` each start's open hand (proximal flex, rad).
    """

    T_world_palm_grasp: np.ndarray
    preshape: np.ndarray
    T_world_palm_place: np.ndarray
    p_grasp: np.ndarray
    p_place: np.ndarray
    feasible: np.ndarray
    open_flex: np.ndarray


#: What the operator can change when there is no plan (:attr:`Infeasibility.remedies`).
Remedy = Literal["lower_alpha", "target_elsewhere", "another_pick"]
REMEDY_TEXT: dict[str, str] = {
    "lower_alpha": "a lower alpha (the placement may then move away from the target)",
    "target_elsewhere": "a target elsewhere (where there is room for the object and the hand)",
    "another_pick": "another pick (this object cannot be grasped clear of its surroundings)",
}


@dataclass(frozen=True)
class Infeasibility:
    """Why there is no plan: the binding constraint of the best start (the least violating).

    Attributes:
        constraint: the constraint it violates most (a name of :data:`CONSTRAINTS`).
        value: by how much (``unit``); ``threshold``: what it may be (the feasibility
            tolerance).
        unit: ``"m"`` or ``"rad"``.
        at: ``"grasp"`` or ``"placement"``: the configuration where it binds.
        near_miss: within the restoration step's reach (it was tried and did not make it
            feasible).
        remedies: what the operator can change, most promising first.
        violations: every violated constraint of that start (value > ``threshold``).
    """

    constraint: str
    value: float
    threshold: float
    unit: str
    at: Literal["grasp", "placement"]
    near_miss: bool
    remedies: tuple[Remedy, ...]
    violations: dict[str, float] = field(default_factory=dict)

    @property
    def message(self) -> str:
        """For people: the binding constraint, its value, and what to change."""
        v = f"{self.value * 1000:.1f} mm" if self.unit == "m" else f"{self.value:.3f} rad"
        text = f"{self.constraint} violated by {v} at the {self.at}"
        if self.remedies:
            text += "; try " + ", or ".join(REMEDY_TEXT[r] for r in self.remedies)
        return text

    def to_dict(self) -> dict:
        return {
            "constraint": self.constraint,
            "value": float(self.value),
            "threshold": float(self.threshold),
            "unit": self.unit,
            "at": self.at,
            "near_miss": bool(self.near_miss),
            "remedies": list(self.remedies),
            "violations": {k: float(v) for k, v in self.violations.items()},
            "message": self.message,
        }


CautionKind = Literal["low_grasp_confidence"]


@dataclass(frozen=True)
class Caution:
    """What the operator should know about a feasible plan before simulating or committing it.

    Attributes:
        kind: ``"low_grasp_confidence"``: the grasp model rates the grasp below
            :attr:`PlannerConfig.caution_p_grasp`.
        value: the rated quantity (F); ``threshold``: the level it is below.
    """

    kind: CautionKind
    value: float
    threshold: float

    @property
    def message(self) -> str:
        """For people: what was rated, how low, and what to do."""
        return (
            f"low grasp confidence: the grasp model rates this grasp F = {self.value:.3f} "
            f"(below {self.threshold:g}); grasps rated this low often slip or turn in the hand: "
            "check the simulation, or try another pick or target"
        )

    def to_dict(self) -> dict:
        return {
            "kind": self.kind,
            "value": float(self.value),
            "threshold": float(self.threshold),
            "message": self.message,
        }


def plan_cautions(feasible: bool, p_grasp: float, config: PlannerConfig) -> tuple[Caution, ...]:
    """The cautions of a plan (none for an infeasible one: its infeasibility says more)."""
    if feasible and p_grasp < config.caution_p_grasp:
        return (Caution("low_grasp_confidence", float(p_grasp), float(config.caution_p_grasp)),)
    return ()


@dataclass
class PlanIterate:
    """One solver iteration, for streaming.

    Attributes:
        stage: ``"starts"`` (candidates while the starts are generated, before the solver),
            ``"joint"``, ``"grasp"`` / ``"place"`` (sequential) or ``"refine"`` (sampling), then
            ``"restore"`` (the restoration step of the near misses, where there are any).
        iteration: solver iteration (counted over stages; 0 for ``"starts"``).
        cost: ``(B,)`` objective per start; ``F``, ``H``: ``(B,)``; ``violation``: ``(B,)``.
        best: index of the best start so far; ``best_F``, ``best_H``, ``best_cost`` its values.
        best_x: ``(15,)`` its variables (for drawing the ghost hand, object and arm).
        elapsed_s: since the request started.
    """

    stage: str
    iteration: int
    cost: np.ndarray
    F: np.ndarray
    H: np.ndarray
    violation: np.ndarray
    feasible: np.ndarray
    best: int
    best_cost: float
    best_F: float
    best_H: float
    best_x: np.ndarray
    elapsed_s: float


@dataclass
class PlanResult:
    """The planner's answer.

    Attributes:
        method: the method used.
        feasible: every constraint holds (re-checked on the returned plan).
        reason: for people, why it is infeasible ("" when feasible).
        grasp, place: the chosen solution (also when infeasible: the least violating).
        p_grasp, p_place, p_joint: F, H and F * H of the solution.
        violations: per constraint, the worst value (m or rad; > 0 violates, 0 = satisfied).
        constraint_ok: per constraint, whether it holds.
        iterations: solver iterations.
        timings: seconds per stage (``starts``, ``solve``, ``total``, ``first_iterate``).
        T_move: ``(4, 4)`` the rigid motion applied to the object.
        start_feasible: ``(B,)`` per-start feasibility at the end.
        n_starts: starts solved.
        target, alpha: the request's.
        restored: the chosen start was a near miss that the restoration step made feasible.
        n_restored: starts the restoration step made feasible.
        infeasibility: when no start is feasible, why (the binding constraint of the returned
            start, its value and what the operator can change); None for a feasible plan.
        cautions: what the operator should know about a feasible plan (:func:`plan_cautions`).
        starts: every start's solution (:class:`StartSolutions`).
        alternatives: the next best feasible starts as plans of their own, best first
            (:attr:`PlannerConfig.alternatives`; each without alternatives or starts).
    """

    method: str
    feasible: bool
    reason: str
    grasp: GraspSolution
    place: PlaceSolution
    p_grasp: float
    p_place: float
    p_joint: float
    violations: dict[str, float]
    constraint_ok: dict[str, bool]
    iterations: int
    timings: dict[str, float]
    T_move: np.ndarray
    start_feasible: np.ndarray
    n_starts: int
    target: SE2 = field(default_factory=lambda: SE2(0.0, 0.0, 0.0))
    alpha: float = 0.0
    restored: bool = False
    n_restored: int = 0
    infeasibility: Infeasibility | None = None
    cautions: tuple[Caution, ...] = ()
    starts: StartSolutions | None = field(default=None, repr=False)
    alternatives: tuple[PlanResult, ...] = field(default=(), repr=False)

    def summary(self) -> dict:
        """JSON-ready summary (the CLI's ``--json`` fields)."""
        return {
            "feasible": bool(self.feasible),
            "method": self.method,
            "p_grasp": float(self.p_grasp),
            "p_place": float(self.p_place),
            "p_joint": float(self.p_joint),
            "iterations": int(self.iterations),
            "time_s": float(self.timings.get("total", 0.0)),
            "first_iterate_s": float(self.timings.get("first_iterate", 0.0)),
            "violations": {k: float(v) for k, v in self.violations.items()},
            "reason": self.reason,
            "target": [self.target.x, self.target.y, self.target.yaw],
            "alpha": float(self.alpha),
            "x_p": [float(v) for v in self.place.x_p],
            "grasp": {
                "q": [float(v) for v in self.grasp.q],
                "preshape": float(self.grasp.preshape),
                "open_flex": float(self.grasp.open_flex),
                "T_world_palm": np.asarray(self.grasp.T_world_palm).tolist(),
            },
            "place": {
                "q": [float(v) for v in self.place.q],
                "T_world_palm": np.asarray(self.place.T_world_palm).tolist(),
            },
            "n_starts": int(self.n_starts),
            "n_feasible_starts": int(np.sum(self.start_feasible)),
            "restored": bool(self.restored),
            "n_restored": int(self.n_restored),
            "infeasibility": None if self.infeasibility is None else self.infeasibility.to_dict(),
            "cautions": [c.to_dict() for c in self.cautions],
        }


@dataclass
class _Solved:
    """The end of a method's solve: ``x (B, 15)``, which starts the restoration step made
    feasible ``restored (B,)`` and which may be the plan ``eligible (B,)`` (None: all; the
    alpha continuation excludes the points on the wrong side of the previous alpha's plan)."""

    x: torch.Tensor
    restored: torch.Tensor
    eligible: torch.Tensor | None = None


#: Constraints measured in radians (the others in metres).
ANGULAR: tuple[str, ...] = ("upright", "joint_limits")


def _relay(items: Iterator, last: PlanIterate | None = None):
    """Yield the :class:`PlanIterate` items of a stage's stream; return ``(last iterate, its
    final item)`` (``last`` as given when the stream has no iterate)."""
    final = None
    for item in items:
        if isinstance(item, PlanIterate):
            last = item
            yield item
        else:
            final = item
    return last, final


def near_misses(
    violations: dict[str, torch.Tensor], tol: float, length: float, angle: float
) -> torch.Tensor:
    """``(B,)`` starts that are infeasible (a violation above ``tol``) but within ``length``
    (m) of every length constraint and ``angle`` (rad) of every angular one (:data:`ANGULAR`);
    ``violations``: per constraint ``(B,)``, as :meth:`_Problem.violations` gives them."""
    worst = torch.stack(list(violations.values()), 1).amax(1)
    close = torch.ones_like(worst, dtype=torch.bool)
    for k, v in violations.items():
        close = close & (v <= (angle if k in ANGULAR else length))
    return (worst > tol) & close


def _continued_rows(prev: _Problem, prob: _Problem, a: _Solved, b: _Solved, tol: float) -> _Solved:
    """One step of the alpha continuation: start by start, the batch ``a`` (``x (B, 15)``,
    the solution at ``prev``'s alpha) or its continuation ``b`` at ``prob``'s alpha.

    ``b``'s point replaces ``a``'s where it is better at the new alpha (feasible, worst
    violation <= ``tol``, before infeasible, then the higher ``log F + log H``, the plan's
    ranking; of two infeasible points the less violating) and, when the batch has a feasible
    plan at the previous alpha (its best feasible start by that alpha's ranking), where it is
    no farther from the target than that plan in ``||e||`` (the error the likelihood weighs,
    ``-log H = alpha / 2 ||e||^2``: x, y in m and yaw in rad) nor in the (x, y) distance (what
    the operator reads; no nearer in either, for a lower alpha). A point that is farther in
    ``||e||`` and still better at a higher alpha would be better at the lower one too (``F``
    gains more than ``alpha / 2 ||e||^2`` loses): one the lower alpha's solve missed, and
    taking it would move the plan away from the target as alpha rises; so it is not taken.
    Ties keep ``a``. A kept point can be nearer in ``||e||`` and yet farther in (x, y) (less
    yaw error for more distance): it stays in the batch (later steps go on from it) but is not
    ``eligible`` to be the plan at this alpha. The previous plan's own row always is (its
    point, or a continued one that passed both tests), so the plan is never lost. The
    violations, ``F`` and the placements do not depend on alpha: each batch is evaluated
    once."""
    worst_a = torch.stack(list(prob.violations(a.x).values()), 1).amax(1)
    worst_b = torch.stack(list(prob.violations(b.x).values()), 1).amax(1)
    with torch.no_grad():
        ta, tb = prob.terms(a.x), prob.terms(b.x)
    fa, fb = worst_a <= tol, worst_b <= tol
    sa = ta["log_F"] + prob.likelihood.log_prob(ta["x_p"])
    sb = tb["log_F"] + prob.likelihood.log_prob(tb["x_p"])
    take = (fb & ~fa) | (fa & fb & (sb > sa)) | (~fa & ~fb & (worst_b < worst_a))
    eligible = None
    if bool(fa.any()):
        ok_a = fa if a.eligible is None else fa & a.eligible
        s_prev = ta["log_F"] + prev.likelihood.log_prob(ta["x_p"])
        plan = int(torch.argmax(torch.where(ok_a, s_prev, torch.full_like(s_prev, -torch.inf))))
        up = prob.alpha > prev.alpha

        def dist(t: dict) -> torch.Tensor:
            """``(B, 2)``: ``||e||`` and the (x, y) distance to the target."""
            e = prob.likelihood.error(t["x_p"])
            return torch.stack([e.norm(dim=1), e[:, :2].norm(dim=1)], 1)

        da, db = dist(ta), dist(tb)
        d_plan = da[plan]

        def on_side(d: torch.Tensor) -> torch.Tensor:
            """No farther than the plan in both (no nearer, going down)."""
            return ((d <= d_plan) if up else (d >= d_plan)).all(1)

        take = take & on_side(db)
        eligible = take | on_side(da)  # the plan's own row is, by equality
    return _Solved(
        torch.where(take[:, None], b.x, a.x), torch.where(take, b.restored, a.restored), eligible
    )


#: Constraints of the grasp alone, and those of the placement alone; the others (arm above
#: the table, arm clearance, reach, line clearance, joint limits) hold at both.
_GRASP_ONLY = ("grasp_clearance",)
_PLACE_ONLY = ("upright", "height", "place_region", "object_clearance", "gripper_clearance")
_SIDES = {
    "arm_above_table": ("arm_above_table_g", "arm_above_table_p"),
    "arm_clearance": ("arm_clearance_g", "arm_clearance_p"),
    "reach": ("reach_g", "reach_p"),
    "line_clearance": ("approach_clearance", "retreat_clearance"),
}


def _binding_side(prob: _Problem, x: torch.Tensor, name: str) -> Literal["grasp", "placement"]:
    """Where constraint ``name`` binds for the start ``x (1, 15)``: at the grasp or at the
    placement (the larger violation of its two halves)."""
    if name in _GRASP_ONLY:
        return "grasp"
    if name in _PLACE_ONLY:
        return "placement"
    if name == "joint_limits":
        gap = torch.maximum(prob.lo - x, x - prob.hi)[0]
        return "grasp" if float(gap[:8].max()) >= float(gap[8:].max()) else "placement"
    with torch.no_grad():
        t = prob.terms(x)
    g, p = (float(torch.clamp(-t[k], min=0.0).max()) for k in _SIDES[name])
    return "grasp" if g >= p else "placement"


# --------------------------------------------------------------------------------------------
# The problem
# --------------------------------------------------------------------------------------------


class _Problem:
    """Tensors and terms shared by every method for one scene and request."""

    def __init__(
        self,
        scene: PlanningScene,
        scorer: ObjectGraspScorer,
        likelihood: PlacementLikelihood,
        arm: ArmKinematics,
        config: PlannerConfig,
    ) -> None:
        self.scene = scene
        self.scorer = scorer
        self.likelihood = likelihood
        #: The placement likelihood's alpha: scales the objective in the solver
        #: (:func:`objective_scale`; a likelihood without one is not scaled).
        self.alpha = float(getattr(likelihood, "alpha", config.objective_alpha))
        self.arm = arm
        self.config = config
        dt = torch.float64
        self.h = float(scene.table_height)
        Z_O = np.asarray(scene.Z_O, dtype=np.float64)
        self.centroid_np = Z_O.mean(axis=0)
        self.centroid = torch.as_tensor(self.centroid_np, dtype=dt)
        rng = np.random.default_rng(config.seed)
        n = min(config.n_object_points, Z_O.shape[0])
        self.obj_points = torch.as_tensor(Z_O[rng.choice(Z_O.shape[0], n, replace=False)], dtype=dt)
        self.obj_points_full = torch.as_tensor(Z_O, dtype=dt)
        # The open-hand choice also sees how far the object may reach on its unseen side.
        cam = None if scene.pick_camera is None else torch.as_tensor(scene.pick_camera, dtype=dt)
        self.obj_points_open = with_unseen_side(self.obj_points_full, cam)
        T_obj = scorer.T_world_obj
        self.yaw_pick = float(math.atan2(T_obj[1, 0], T_obj[0, 0]))
        reg = scene.place_region
        self.region_lo = torch.tensor(reg.min, dtype=dt)
        self.region_hi = torch.tensor(reg.max, dtype=dt)
        mid = 0.5 * (arm.q_min + arm.q_max)
        half = 0.5 * (arm.q_max - arm.q_min) * config.limit_fraction
        self.q_lo, self.q_hi = mid - half, mid + half
        self.lo = torch.cat([self.q_lo, torch.tensor([0.0]), self.q_lo])
        self.hi = torch.cat([self.q_hi, torch.tensor([math.pi / 2]), self.q_hi])
        # Arm spheres checked against the table: all but the base and the first link.
        keep = [
            i
            for i, n in enumerate(arm.sphere_links)
            if n not in ("lbr_iiwa_link_0", "lbr_iiwa_link_1")
        ]
        self.sphere_idx = torch.tensor(keep, dtype=torch.long)
        self.spheres = arm.sphere_set(self.sphere_idx)
        self.sphere_r = arm.sphere_radii[self.sphere_idx]
        cap = scene.sdf.config.truncation_outside - config.arm_clearance - 0.005
        self.sphere_r_clear = torch.clamp(self.sphere_r, max=cap)
        assert scene.sdf is not None
        self.sdf = scene.sdf
        self._occupied: np.ndarray | None = None
        #: The pinned rows' grasp values and their grasp-side terms (:meth:`terms`).
        self._pinned: tuple[torch.Tensor, dict[str, torch.Tensor]] | None = None
        r_min, r_max = arm.wrist_reach(config.limit_fraction)
        self.reach_lo = r_min + config.lines.reach_margin
        self.reach_hi = r_max - config.lines.reach_margin

    def occupied(self) -> np.ndarray:
        """The scene's occupied voxel centres above the table (for the place starts), computed
        once per problem."""
        if self._occupied is None:
            self._occupied = self.sdf.occupied_points(min_height=0.005)
        return self._occupied

    # -------------------------------------------------------------- evaluation of all terms

    def terms(
        self, x: torch.Tensor, place: bool = True, pinned: int = 0
    ) -> dict[str, torch.Tensor]:
        """Every cost and constraint term at ``x (B, 15)``.

        ``place=False`` skips the placement's terms (the grasp problem of the grasp stage that
        the joint and sequential methods share): only the grasp's terms are returned besides
        the objective's factors and the poses.

        ``pinned``: the first ``pinned`` rows hold their grasp (``x[:, :8]``) fixed (the
        solver's bounds pin it): their grasp-side terms (kinematics, classifier, prior, open
        hand, clearances) are computed once for those values and reused while the values stay
        the same (:meth:`_pinned_grasp_terms`, detached: a pinned variable takes no step), so
        an evaluation computes the grasp side of the other rows only. The values are those of
        ``pinned=0``; only the grasp side's gradient with respect to the pinned variables is
        dropped.
        """
        B = x.shape[0]
        K = min(int(pinned), B)
        c = self.config
        L = c.lines
        # Splits rather than slices: one backward node per split, not a zero-filled gradient
        # of the whole tensor per slice.
        q_g, s, q_p = x.split([7, 1, 7], 1)
        s = s[:, 0]
        hand, open_hands = self._hands(s)
        # One FK for every configuration computed (the grasps of the rows not pinned, and the
        # placements), the arm spheres with it (one closed-form backward).
        q_fk = torch.cat([q_g[K:], q_p], 0) if place else q_g[K:]
        frames, sph = self.arm.frames_and_spheres(q_fk, self.spheres)
        n_free = B - K
        # Each side's rows by one split (one backward node, not one per slice).
        sides = [n_free, frames.shape[0] - n_free]
        frames_g, frames_p = frames.split(sides)
        sph_g, sph_p = sph.split(sides)
        pose = self._grasp_pose(frames_g, s[K:], [h[K:] for h in open_hands])
        local_g = torch.cat([hand[K:], pose["approach"]], 1)
        if place:
            T_p = frames_p[:, -1]
            T_g = pose["T_g"]
            if K:
                T_g = torch.cat([self._pinned_grasp_terms(x[:K])["T_g"], T_g], 0)
            T_move = T_p @ costs.inverse_rigid(T_g)
            # Every hand releases the same way (HAND_DRIVES.proximal_release).
            release_hand = _release_hand(s, open_hands, L.sweep_points_per_link)
            back = _sweep(release_hand, L.retreat, L.sweep_fractions)
            # Both sides' points and every arm sphere in one lookup.
            d_g, d_hand_sweep, d_obj, d_sph = self.sdf.query_transformed(
                (pose["T_g"], local_g),
                (T_p, torch.cat([hand, back], 1)),
                (T_move, self.obj_points),
                (None, sph),
            )
        else:
            d_g, d_sph = self.sdf.query_transformed((pose["T_g"], local_g), (None, sph))
        d_sph_g, d_sph_p = d_sph.split(sides)
        grasp = self._grasp_terms(frames_g, sph_g, pose, local_g, d_g, d_sph_g)
        if K:
            fixed = self._pinned_grasp_terms(x[:K])
            grasp = {k: torch.cat([fixed[k], v], 0) for k, v in grasp.items()}
        T_g = grasp["T_g"]
        if not place:
            # The object stays where it is: the placement factor of the pick pose.
            T_move = torch.eye(4, dtype=x.dtype).expand(B, 4, 4)
            x_p = costs.place_pose(T_move, self.centroid, self.yaw_pick)
            return grasp | {
                "log_H": self.likelihood.log_prob(x_p),
                "x_p": x_p,
                "T_p": T_g,
                "T_move": T_move,
            }
        x_p = costs.place_pose(T_move, self.centroid, self.yaw_pick)
        P = hand.shape[1]
        d_hand_p, d_sweep = d_hand_sweep.split([P, back.shape[1]], 1)
        arm_clear = self._arm_clearance(d_sph_p)
        return grasp | {
            "log_H": self.likelihood.log_prob(x_p),
            "x_p": x_p,
            "T_p": T_p,
            "T_move": T_move,
            "retreat_clearance": d_sweep - L.sweep_clearance,
            "upright": costs.upright_residual(T_move),
            "height": (T_move[:, 2, 3] - c.place_lift)[:, None],
            "place_region": costs.region_margins(x_p, self.region_lo, self.region_hi),
            # A few mm of slack: the solver sees a subsample of the cloud, the check all.
            "object_clearance": d_obj - c.object_clearance - c.subsample_margin,
            "gripper_clearance": d_hand_p - c.gripper_clearance,
            "arm_above_table_p": costs.above_table(sph_p, self.sphere_r, self.h),
            "arm_clearance_p": arm_clear,
            "reach_p": self._line_reach(frames_p, L.descend, L.retreat, up_first=True),
        }

    def _arm_clearance(self, d: torch.Tensor) -> torch.Tensor:
        """``(B, S)``: the arm spheres clear of the other objects by
        :attr:`PlannerConfig.arm_clearance`, from the SDF at their centres ``d (B, S)`` (radii
        capped below the SDF's truncation)."""
        return d - self.sphere_r_clear - self.config.arm_clearance

    def _grasp_pose(
        self, frames: torch.Tensor, s: torch.Tensor, open_hands: list[torch.Tensor]
    ) -> dict[str, torch.Tensor]:
        """The grasp side's pose and open hand for ``G`` rows (``frames (G, 9, 4, 4)``,
        preshapes ``s (G,)``, the open distal links' points, straight and spread): ``T_g (G, 4,
        4)``, ``open_flex (G,)`` and the open fingers' points along the approach ``approach (G,
        Q, 3)`` (palm frame)."""
        T_g = frames[:, -1]
        # Each grasp's open hand: straight, or spread where the object does not fit between
        # straight fingers (constant between switches: no gradient through the choice).
        open_flex = open_flex_for(T_g.detach(), s.detach(), self.obj_points_open)
        spread = (open_flex != HAND_DRIVES.proximal_open)[:, None, None]
        open_hand = torch.where(spread, open_hands[1], open_hands[0])
        # The open fingers' distal links (they reach farthest) at the grasp and along the
        # approach: the palm keeps its orientation along a line, the points translate.
        approach = _sweep(open_hand, self.config.lines.standoff, self.config.lines.sweep_fractions)
        return {"T_g": T_g, "s": s, "open_flex": open_flex, "approach": approach}

    def _grasp_terms(
        self,
        frames: torch.Tensor,
        sph: torch.Tensor,
        pose: dict[str, torch.Tensor],
        local: torch.Tensor,
        d: torch.Tensor,
        d_sph: torch.Tensor,
    ) -> dict[str, torch.Tensor]:
        """The grasp side of :meth:`terms` for ``G`` rows: their grasp configuration's
        ``frames (G, 9, 4, 4)`` and arm sphere centres ``sph (G, S, 3)``, :meth:`_grasp_pose`,
        the closed hand's then the approach's points ``local (G, P + Q, 3)`` (palm frame) and
        the SDF at them, ``d (G, P + Q)``, and at the spheres, ``d_sph (G, S)``."""
        c = self.config
        L = c.lines
        T_g = pose["T_g"]
        theta = self.scorer.theta_from_world(T_g, pose["s"])
        P = local.shape[1] - pose["approach"].shape[1]
        z = _heights(T_g, local) - self.h
        d_hand_g = torch.minimum(d[:, :P], z[:, :P])
        # The open fingertips reach lower than the closed hand: along the approach they clear
        # the table too (the grasp's closed hand has ``grasp_clearance`` for it).
        d_app = torch.minimum(d[:, P:], z[:, P:])
        arm_clear = self._arm_clearance(d_sph)
        return {
            "log_F": self.scorer.log_success(theta),
            "log_prior": self.scorer.log_prior(theta),
            "open_flex": pose["open_flex"],
            "grasp_clearance": d_hand_g - c.grasp_clearance,
            "approach_clearance": d_app - L.sweep_clearance,
            "arm_above_table_g": costs.above_table(sph, self.sphere_r, self.h),
            "arm_clearance_g": arm_clear,
            "reach_g": self._line_reach(frames, L.standoff, L.lift, up_first=False),
            "T_g": T_g,
        }

    def _hands(self, s: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """Hand points (palm frame, closed form) for preshapes ``s (B,)``: the closed hand
        ``(B, P, 3)`` and the open fingers' distal links ``(B, Q, 3)``, straight and spread."""
        L = self.config.lines
        hand = hand_points_palm(s, points_per_link=self.config.hand_points_per_link)
        open_hands = [
            hand_points_palm(
                s,
                proximal=flex,
                distal=0.0,
                points_per_link=L.sweep_points_per_link,
                palm_grid=2,
            )[:, _distal_index(L.sweep_points_per_link)]
            for flex in (HAND_DRIVES.proximal_open, HAND_DRIVES.proximal_spread)
        ]
        return hand, open_hands

    def _pinned_grasp_terms(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """:meth:`_grasp_terms` of the pinned rows ``x (K, 15)`` (detached), computed once per
        grasp values and reused while :meth:`terms` is called with the same ones."""
        key = x[:, :8].detach()
        cached = self._pinned
        if cached is not None and torch.equal(cached[0], key):
            return cached[1]
        with torch.no_grad():
            q_g, s = key[:, :7], key[:, 7]
            hand, open_hands = self._hands(s)
            frames, sph = self.arm.frames_and_spheres(q_g, self.spheres)
            pose = self._grasp_pose(frames, s, open_hands)
            local = torch.cat([hand, pose["approach"]], 1)
            d, d_sph = self.sdf.query_transformed((pose["T_g"], local), (None, sph))
            terms = self._grasp_terms(frames, sph, pose, local, d, d_sph)
        self._pinned = (key.clone(), terms)
        return terms

    def _line_reach(
        self, frames: torch.Tensor, first: float, second: float, up_first: bool
    ) -> torch.Tensor:
        """``(B, 4)`` inequality values: the wrist centre at the far ends of the two straight
        lines of one side (grasp: ``first`` back along the approach axis, the approach start,
        and ``second`` up, the lift end; placement: ``first`` up, the descent start, and
        ``second`` back along the approach axis, the retreat end; the palm's orientation is
        kept along a line, so the wrist moves with it) within the reach range: ``r - r_lo`` of
        both ends, then ``r_hi - r`` of both. The distance is convex along a line, so its ends
        bound the whole line."""
        v = frames[:, self.arm.WRIST, :3, 3] - frames[:, self.arm.SHOULDER, :3, 3]
        z = frames[:, -1, :3, 2]  # palm approach axis
        up = torch.tensor([0.0, 0.0, 1.0], dtype=frames.dtype)
        if up_first:
            ends = torch.stack([v + first * up, v - second * z], 1)
        else:
            ends = torch.stack([v - first * z, v + second * up], 1)  # (B, 2, 3)
        r = torch.sqrt((ends * ends).sum(-1) + 1e-12)
        return torch.cat([r - self.reach_lo, self.reach_hi - r], 1)

    # -------------------------------------------------------------- problem assembly

    def problem(
        self,
        stage: str,
        lo: torch.Tensor,
        hi: torch.Tensor,
        x_ref: torch.Tensor | None = None,
        grasp_fixed: torch.Tensor | None = None,
    ) -> ConstrainedProblem:
        """The constrained problem of a stage: ``joint``, ``grasp``, ``place`` or ``refine``.

        ``grasp_fixed (B,)`` (joint only) marks starts whose grasp ``lo``/``hi`` pin: their
        grasp terms are constants (the grasp constraints were checked when it was chosen) and
        are left out, so those starts solve exactly the placement problem of the sequential
        baseline (the same values in the same order).
        """
        c = self.config
        grasp_terms = stage in ("joint", "grasp", "refine")
        place_terms = stage in ("joint", "place", "refine")
        B = lo.shape[0] if lo.ndim == 2 else 1
        if stage in ("joint", "place"):
            only_h = torch.ones(B, dtype=torch.bool) if stage == "place" else grasp_fixed
            if only_h is None:
                only_h = torch.zeros(B, dtype=torch.bool)
            scale = objective_scale(self.alpha, c.objective_alpha, only_h)
        else:
            scale = torch.ones(B, dtype=torch.float64)
        # The leading rows whose bounds pin the grasp: their grasp side is computed once.
        lo_b, hi_b = lo.expand(B, lo.shape[-1]), hi.expand(B, hi.shape[-1])
        held = (lo_b[:, :8] == hi_b[:, :8]).all(1)
        pinned = int(torch.cumprod(held.to(torch.long), 0).sum())

        def evaluate(x: torch.Tensor) -> tuple[torch.Tensor, ...]:
            t = self.terms(x, place=place_terms, pinned=pinned)
            if stage == "refine":
                # Feasibility only: stay near the sampled start.
                f = 1e-2 * ((x - x_ref) ** 2).sum(1)
            else:
                f = torch.zeros(x.shape[0], dtype=x.dtype)
                if grasp_terms:
                    grasp_cost = c.w_grasp * t["log_F"] + c.w_prior * t["log_prior"]
                    if grasp_fixed is not None:
                        # A constant where the grasp is fixed: left out.
                        grasp_cost = torch.where(grasp_fixed, 0.0, grasp_cost)
                    f = f - grasp_cost
                if place_terms:
                    f = f - c.w_place * t["log_H"]
                f = f * scale
            if place_terms:
                eq = torch.cat([t["upright"], t["height"]], 1)
            else:
                eq = x.new_zeros(x.shape[0], 0)
            parts = []
            if place_terms:
                parts += [
                    t["place_region"],
                    t["object_clearance"],
                    t["gripper_clearance"],
                    t["arm_above_table_p"],
                    t["arm_clearance_p"],
                    t["reach_p"],
                    t["retreat_clearance"],
                ]
            if grasp_terms:
                grasp_parts = [
                    t["grasp_clearance"],
                    t["arm_above_table_g"],
                    t["arm_clearance_g"],
                    t["reach_g"],
                    t["approach_clearance"],
                ]
                grasp_g = torch.cat(grasp_parts, 1)
                if grasp_fixed is not None:
                    grasp_g = torch.where(grasp_fixed[:, None], torch.ones_like(grasp_g), grasp_g)
                parts.append(grasp_g)
            report = torch.stack([t["log_F"], t["log_H"], t["log_prior"]], 1)
            return f, eq, torch.cat(parts, 1), report

        return ConstrainedProblem(evaluate=evaluate, lo=lo, hi=hi)

    # -------------------------------------------------------------- checks

    def violations(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """Per constraint, the worst violation per start ``(B,)`` (0 = satisfied); the object
        clearance over the whole object cloud, not the solver's subsample."""
        with torch.no_grad():
            t = self.terms(x)

        def neg(v: torch.Tensor) -> torch.Tensor:
            return torch.clamp(-v, min=0.0).amax(1)

        lim = torch.maximum(self.lo - x, x - self.hi).clamp(min=0.0).amax(1)
        # The solver sees a subsample of the object cloud; the final check uses all of it.
        with torch.no_grad():
            full = costs.transform_points(t["T_move"], self.obj_points_full)
            obj_clear = self.sdf.query(full, include_table=False) - self.config.object_clearance
        return {
            "upright": t["upright"].abs().amax(1),
            "height": t["height"].abs().amax(1),
            "place_region": neg(t["place_region"]),
            "object_clearance": neg(obj_clear),
            "gripper_clearance": neg(t["gripper_clearance"]),
            "grasp_clearance": neg(t["grasp_clearance"]),
            "arm_above_table": torch.maximum(
                neg(t["arm_above_table_g"]), neg(t["arm_above_table_p"])
            ),
            "arm_clearance": torch.maximum(neg(t["arm_clearance_g"]), neg(t["arm_clearance_p"])),
            "reach": torch.maximum(neg(t["reach_g"]), neg(t["reach_p"])),
            "line_clearance": torch.maximum(
                neg(t["approach_clearance"]), neg(t["retreat_clearance"])
            ),
            "joint_limits": lim,
        }


# --------------------------------------------------------------------------------------------
# The planner
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GraspTry:
    """Grasp samples tried as starts.

    Attributes:
        q: ``(G, 7)`` the IK solutions; s: ``(G,)`` the preshapes.
        log_F: ``(G,)`` log grasp success at the IK solution (it may differ slightly from the
            sampled pose).
        clear: ``(G,)`` the IK succeeded and the grasp is clear of the table and the scene
            within 5 mm and within reach; reached: ``(G,)`` the IK succeeded.
    """

    q: torch.Tensor
    s: torch.Tensor
    log_F: torch.Tensor
    clear: torch.Tensor
    reached: torch.Tensor


def choose_grasp_starts(
    first: GraspTry, rest: Callable[[], GraspTry] | None, n: int
) -> tuple[GraspTry, torch.Tensor]:
    """The grasp starts: the tried set and the indices ``(<= n,)`` of its starts, best F first.

    The clear grasps of ``first`` (the samples rated best); when none is clear, those of
    ``rest`` (the other samples, tried only then); when neither has a clear one, the reached
    grasps of ``first`` (the solver may still free them), else of ``rest``.

    Raises:
        NoFeasiblePlan: no sample has an IK solution.
    """
    tried = first
    if not bool(first.clear.any()) and rest is not None:
        other = rest()
        if bool(other.clear.any()) or not bool(first.reached.any()):
            tried = other
    ok = tried.clear if bool(tried.clear.any()) else tried.reached
    if not bool(ok.any()):
        raise NoFeasiblePlan(
            "grasp: no grasp sampled from the grasp prior is reachable by the arm "
            "(inverse kinematics failed for every one)"
        )
    idx = torch.nonzero(ok).squeeze(1)
    return tried, idx[torch.argsort(tried.log_F[idx], descending=True)][:n]


class JointPlanner:
    """Plans a grasp and a placement, jointly or by the two baselines; see the module doc.

    Build once (it holds the kinematics and the grasp model), then call :meth:`plan` or stream
    :meth:`iterate` for each request.
    """

    def __init__(self, grasp_model: GraspModel, config: PlannerConfig | None = None) -> None:
        self.model = grasp_model
        self.config = config or PlannerConfig()
        self.arm = ArmKinematics()

    # -------------------------------------------------------------- public API

    def plan(self, scene: PlanningScene, request: PlanRequest) -> PlanResult:
        """Solve to the end and return the result."""
        result = None
        for item in self.iterate(scene, request):
            if isinstance(item, PlanResult):
                result = item
        assert result is not None
        return result

    def iterate(
        self, scene: PlanningScene, request: PlanRequest
    ) -> Iterator[PlanIterate | PlanResult]:
        """Yield a :class:`PlanIterate` per solver iteration, then the :class:`PlanResult`."""
        request.validate(scene.place_region)
        torch.manual_seed(self.config.seed)
        t0 = time.perf_counter()
        scorer = self.model.for_object(scene.Z_O)
        likelihood = GaussianTargetLikelihood(request.target, request.alpha)
        prob = _Problem(scene, scorer, likelihood, self.arm, self.config)
        timings: dict[str, float] = {}
        if request.method == "joint":
            c = self.config
            alphas = alpha_ladder(request.alpha, c.objective_alpha, c.max_continuation_steps)
            if alphas:
                steps = [GaussianTargetLikelihood(request.target, a) for a in alphas[:-1]]
                ladder = (*(_Problem(scene, scorer, h, self.arm, c) for h in steps), prob)
                ref = GaussianTargetLikelihood(request.target, c.objective_alpha)
                prob_ref = _Problem(scene, scorer, ref, self.arm, c)
                gen = self._joint(prob_ref, t0, timings, ladder)
            else:
                gen = self._joint(prob, t0, timings)
        elif request.method == "sequential":
            gen = self._sequential(prob, t0, timings)
        else:
            gen = self._sampling(prob, t0, timings)
        solved = None
        iterations = 0
        for item in gen:
            if isinstance(item, PlanIterate):
                iterations = item.iteration
                timings.setdefault("first_iterate", item.elapsed_s)
                yield item
            else:
                solved = item
        assert isinstance(solved, _Solved)
        timings["total"] = time.perf_counter() - t0
        yield self._result(prob, request, solved, iterations, timings)

    # -------------------------------------------------------------- starts

    def _grasp_starts(self, prob: _Problem) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Feasible grasps from the MDN prior: ``(q_g (G, 7), s (G,), log_F (G,))``, best first
        (:func:`choose_grasp_starts`: the ``4 * n_grasp_starts`` samples rated best first, the
        others only when none of those is clear)."""
        c = self.config
        scorer = prob.scorer
        with torch.no_grad():
            theta = scorer.sample(c.n_grasp_samples, seed=c.seed).to(torch.float64)
            theta[:, 9] = theta[:, 9].clamp(0.0, math.pi / 2)
            order = torch.argsort(scorer.log_success(theta), descending=True)
            n_first = 4 * c.n_grasp_starts
            first = self._try_grasps(prob, theta[order[:n_first]])
            rest = (
                (lambda: self._try_grasps(prob, theta[order[n_first:]]))
                if len(order) > n_first
                else None
            )
            tried, idx = choose_grasp_starts(first, rest, c.n_grasp_starts)
        return tried.q[idx], tried.s[idx], tried.log_F[idx]

    def _try_grasps(self, prob: _Problem, theta: torch.Tensor) -> GraspTry:
        """IK and the start checks of grasp parameters ``theta (G, 10)``."""
        T_world_palm, s = prob.scorer.world_from_theta(theta)
        ik = solve_ik(self.arm, T_world_palm.to(torch.float64), config=self.config.ik)
        q = ik.q
        t = prob.terms(torch.cat([q, s[:, None], q], 1), place=False)
        clear = (
            (t["grasp_clearance"].amin(1) > -0.005)
            & (t["arm_above_table_g"].amin(1) > 0)
            & (t["arm_clearance_g"].amin(1) > -0.005)
            & (t["reach_g"].amin(1) > -0.005)
            & (t["approach_clearance"].amin(1) > -0.005)
        )
        return GraspTry(q, s, t["log_F"], ik.success & clear, ik.success)

    def _place_candidates(
        self, prob: _Problem, q_g: torch.Tensor, s: torch.Tensor, n: int
    ) -> torch.Tensor:
        """For each grasp ``(G,)``, up to ``n`` placement starts: ``(G, n, 3)`` x, y, yaw."""
        c = self.config
        scene = prob.scene
        occupied = prob.occupied()
        out = []
        with torch.no_grad():
            T_g = self.arm.fk_palm(q_g)
            hand = costs.transform_points(T_g, hand_points_palm(s, points_per_link=4))
        cz = math.cos(-prob.yaw_pick)
        sz = math.sin(-prob.yaw_pick)
        R = np.array([[cz, -sz], [sz, cz]])
        cfg = replace(c.place, max_starts=n, yaw_offset=float(prob.likelihood.target[2]) - 0.0)
        for g in range(q_g.shape[0]):
            pts = np.vstack([scene.Z_O, hand[g].numpy()])
            # Footprint in the object frame's orientation, centred on the cloud centroid; a
            # start (x, y, yaw) turns it by yaw (the object frame's yaw after the move).
            fp = (pts[:, :2] - prob.centroid_np[:2]) @ R.T
            fp = fp[np.linalg.norm(pts[:, :2] - prob.centroid_np[:2], axis=1) < 0.4]
            fp = fp[pts[: fp.shape[0], 2] > self.config.place_lift - 1.0]  # keep all
            starts = place_starts(
                occupied, scene.table_height, scene.place_region, fp, prob.likelihood, cfg
            )
            xy = starts.xy_yaw[:n]
            if xy.shape[0] < n:
                xy = np.vstack([xy, np.repeat(xy[-1:], n - xy.shape[0], 0)])
            out.append(xy)
        return torch.as_tensor(np.stack(out), dtype=torch.float64)

    def _place_ik(
        self, prob: _Problem, q_g: torch.Tensor, xyyaw: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Arm joints placing the object at ``xyyaw (K, 3)`` with grasps ``q_g (K, 7)``."""
        with torch.no_grad():
            T_g = self.arm.fk_palm(q_g)
            K = xyyaw.shape[0]
            dyaw = xyyaw[:, 2] - prob.yaw_pick
            T_move = torch.eye(4, dtype=torch.float64).repeat(K, 1, 1)
            c, s = torch.cos(dyaw), torch.sin(dyaw)
            T_move[:, 0, 0], T_move[:, 0, 1], T_move[:, 1, 0], T_move[:, 1, 1] = c, -s, s, c
            centre = prob.centroid
            rotated = T_move[:, :3, :3] @ centre
            T_move[:, 0, 3] = xyyaw[:, 0] - rotated[:, 0]
            T_move[:, 1, 3] = xyyaw[:, 1] - rotated[:, 1]
            T_move[:, 2, 3] = self.config.place_lift
            ik = solve_ik(self.arm, T_move @ T_g, q_seed=q_g, config=self.config.ik)
        return ik.q, ik.success

    def _grasp_stage(self, prob: _Problem, t0: float) -> Iterator[PlanIterate | torch.Tensor]:
        """The grasp problem alone, from the grasp starts (shared by the joint and the
        sequential method): yields the candidates, every solver iterate, then the final
        ``x (G, 15)`` (``q_p`` pinned to ``q_g``, unused)."""
        q_g, s, _ = self._grasp_starts(prob)
        x0 = torch.cat([q_g, s[:, None], q_g], 1)
        yield self._snapshot(prob, x0, "starts", 0, t0)
        G = x0.shape[0]
        lo = prob.lo.expand(G, 15).clone()
        hi = prob.hi.expand(G, 15).clone()
        lo[:, 8:], hi[:, 8:] = x0[:, 8:], x0[:, 8:]
        problem = prob.problem("grasp", lo, hi)
        yield from self._run(prob, problem, x0, "grasp", t0, al=self.config.grasp_al)

    def _rank_grasps(self, prob: _Problem, x_grasp: torch.Tensor) -> torch.Tensor:
        """Grasp-stage solutions ``(G, 15)`` best first: feasible grasps (clear of the table and
        the neighbours, their approach and lift within reach, within the joint limits) by F,
        then the others by F."""
        with torch.no_grad():
            t = prob.terms(x_grasp, place=False)
        parts = [
            t["grasp_clearance"],
            t["arm_above_table_g"],
            t["arm_clearance_g"],
            t["reach_g"],
            t["approach_clearance"],
        ]
        bad = torch.clamp(-torch.cat(parts, 1), min=0.0).amax(1)
        bad = torch.maximum(bad, (torch.maximum(prob.lo - x_grasp, x_grasp - prob.hi)).amax(1))
        log_F = t["log_F"]
        score = log_F - 1e3 * (bad > self.config.feasibility_tol).to(log_F.dtype)
        return x_grasp[torch.argsort(score, descending=True)]

    def _grasp_first_starts(self, prob: _Problem, grasp: torch.Tensor) -> torch.Tensor:
        """``(K, 15)``: the grasp ``(15,)`` (its first 8 values) with its ``K =
        config.grasp_first_rows`` placement starts (the sequential baseline's second stage)."""
        K = self.config.grasp_first_rows
        cands = self._place_candidates(prob, grasp[None, :7], grasp[7:8], K)[0]
        q_p, _ = self._place_ik(prob, grasp[None, :7].expand(K, 7), cands)
        return torch.cat([grasp[None, :8].expand(K, 8), q_p], 1)

    def _joint_starts(self, prob: _Problem, grasps: torch.Tensor, n: int) -> torch.Tensor:
        """``(n, 15)`` starts that move grasp and placement together: the best
        ``n_place_grasps`` of ``grasps (G, 15)`` (ranked) paired with their best placements,
        the best ``n`` pairs by F * H (IK failures last)."""
        c = self.config
        G = min(c.n_place_grasps, grasps.shape[0])
        q_g, s = grasps[:G, :7], grasps[:G, 7]
        per = max(1, math.ceil(2 * n / G))
        cands = self._place_candidates(prob, q_g, s, per)  # (G, per, 3)
        qg = q_g[:, None].expand(G, per, 7).reshape(-1, 7)
        ss = s[:, None].expand(G, per).reshape(-1)
        q_p, ok = self._place_ik(prob, qg, cands.reshape(-1, 3))
        x = torch.cat([qg, ss[:, None], q_p], 1)
        with torch.no_grad():
            t = prob.terms(x)
            score = t["log_F"] * c.w_grasp + t["log_H"] * c.w_place
            score = score - 1e3 * (~ok).to(score.dtype)
        return self._fill(x[torch.argsort(score, descending=True)[:n]], n)

    @staticmethod
    def _fill(x: torch.Tensor, n: int) -> torch.Tensor:
        if x.shape[0] >= n:
            return x[:n]
        reps = math.ceil(n / x.shape[0])
        return x.repeat(reps, 1)[:n]

    # -------------------------------------------------------------- methods

    def _snapshot(
        self, prob: _Problem, x: torch.Tensor, stage: str, iteration: int, t0: float
    ) -> PlanIterate:
        """A :class:`PlanIterate` of candidates ``x (K, 15)`` before the solver runs (streamed
        while the starts are generated), a row per candidate."""
        c = self.config
        with torch.no_grad():
            t = prob.terms(x)
            viol = torch.stack(list(prob.violations(x).values()), 1).amax(1)
        cost = -c.w_grasp * t["log_F"] - c.w_prior * t["log_prior"] - c.w_place * t["log_H"]
        feasible = viol <= c.feasibility_tol
        key = torch.where(feasible, cost, torch.full_like(cost, torch.inf))
        b = int(torch.argmin(key)) if bool(feasible.any()) else int(torch.argmin(viol))
        F, H = torch.exp(t["log_F"]).numpy(), torch.exp(t["log_H"]).numpy()
        return PlanIterate(
            stage=stage,
            iteration=iteration,
            cost=cost.numpy().copy(),
            F=F,
            H=H,
            violation=viol.numpy().copy(),
            feasible=feasible.numpy().copy(),
            best=b,
            best_cost=float(cost[b]),
            best_F=float(F[b]),
            best_H=float(H[b]),
            best_x=x[b].numpy().copy(),
            elapsed_s=time.perf_counter() - t0,
        )

    def _run(
        self,
        prob: _Problem,
        problem: ConstrainedProblem,
        x0: torch.Tensor,
        stage: str,
        t0: float,
        it_offset: int = 0,
        al: ALConfig | None = None,
    ) -> Iterator[PlanIterate | torch.Tensor]:
        c = self.config
        last = None
        for it in solve_augmented_lagrangian(problem, x0, al or c.al):
            last = it
            if it.done:
                break
            log_F, log_H, log_prior = it.report[:, 0], it.report[:, 1], it.report[:, 2]
            cost = it.objective
            if stage == "joint":
                # The joint objective of every start (the solver leaves out the constant grasp
                # terms of the starts whose grasp is fixed, and scales the objective).
                cost = -c.w_grasp * log_F - c.w_prior * log_prior - c.w_place * log_H
            elif stage == "place":
                cost = -c.w_place * log_H
            # Streamed with the result's tolerance (not the inner solver's tighter one), so the
            # "feasible starts" an operator watches are counted as the result counts them.
            feasible = it.max_violation <= c.feasibility_tol
            key = torch.where(feasible, cost, torch.full_like(cost, torch.inf))
            b = int(torch.argmin(key)) if bool(feasible.any()) else int(it.best_index)
            F = torch.exp(log_F).numpy()
            H = torch.exp(log_H).numpy()
            yield PlanIterate(
                stage=stage,
                iteration=it_offset + it.iteration,
                cost=cost.numpy().copy(),
                F=F,
                H=H,
                violation=it.max_violation.numpy().copy(),
                feasible=feasible.numpy().copy(),
                best=b,
                best_cost=float(cost[b]),
                best_F=float(F[b]),
                best_H=float(H[b]),
                best_x=it.x[b].numpy().copy(),
                elapsed_s=time.perf_counter() - t0,
            )
        assert last is not None
        yield last.x

    def _solve(
        self,
        prob: _Problem,
        problem: ConstrainedProblem,
        x0: torch.Tensor,
        stage: str,
        t0: float,
        it_offset: int,
        bounds: tuple[torch.Tensor, torch.Tensor, torch.Tensor | None],
        al: ALConfig | None = None,
    ) -> Iterator[PlanIterate | _Solved]:
        """:meth:`_run` (with ``al``, default :attr:`PlannerConfig.al`), then :meth:`_restore`
        on its near misses; ``bounds`` = ``(lo, hi, grasp_fixed)`` of the problem. Yields the
        iterates of both, then the :class:`_Solved` batch."""
        last, x = yield from _relay(self._run(prob, problem, x0, stage, t0, it_offset, al=al))
        assert x is not None and last is not None
        yield from self._restore(prob, x, stage, bounds, last, t0)

    def _restore(
        self,
        prob: _Problem,
        x: torch.Tensor,
        stage: str,
        bounds: tuple[torch.Tensor, torch.Tensor, torch.Tensor | None],
        last: PlanIterate,
        t0: float,
    ) -> Iterator[PlanIterate | _Solved]:
        """The restoration step in up to :attr:`PlannerConfig.restore_rounds` rounds
        (:meth:`_restore_round`): a start still a near miss after a round (the 12 iterations
        left it a fraction of a millimetre outside the tolerance) gets another from where it
        ended, at the next penalty (``mu_initial * mu_growth``). A start made feasible in a
        round is not touched again. Streams the rounds' iterates, then the :class:`_Solved`
        batch (``restored``: made feasible by any round)."""
        c = self.config
        restored = torch.zeros(x.shape[0], dtype=torch.bool)
        al = c.restore_al
        for _ in range(max(1, c.restore_rounds)):
            last, solved = yield from _relay(
                self._restore_round(prob, x, stage, bounds, last, t0, al), last
            )
            assert solved is not None
            x = solved.x
            restored = restored | solved.restored
            left = near_misses(
                prob.violations(x), c.feasibility_tol, c.restore_length, c.restore_angle
            )
            if not bool(left.any()):
                break
            al = replace(al, mu_initial=al.mu_initial * al.mu_growth)
        yield _Solved(x, restored)

    def _restore_round(
        self,
        prob: _Problem,
        x: torch.Tensor,
        stage: str,
        bounds: tuple[torch.Tensor, torch.Tensor, torch.Tensor | None],
        last: PlanIterate,
        t0: float,
        al: ALConfig,
    ) -> Iterator[PlanIterate | _Solved]:
        """The restoration step: every start ``x (B, 15)`` that ends within ``restore_length``
        / ``restore_angle`` of feasibility (:func:`near_misses`) is projected onto the
        constraints: the nearest point in joint space that satisfies them (the objective
        ``||x - x_end||^2`` of the ``refine`` stage, every constraint of the stage, the same
        pinned grasp), solved with ``al`` (:attr:`PlannerConfig.restore_al` in the first
        round), a higher penalty than the main solve. A start keeps its restored point where that
        violates less. Each start's restoration depends on that start alone (the batch
        independence the joint and sequential methods rely on). Streams iterates of stage
        ``"restore"`` (the whole batch: the other starts as ``last`` left them), then the
        :class:`_Solved` batch."""
        c = self.config
        lo, hi, fixed = bounds
        before = prob.violations(x)
        rows = near_misses(before, c.feasibility_tol, c.restore_length, c.restore_angle)
        if not bool(rows.any()):
            yield _Solved(x, torch.zeros(x.shape[0], dtype=torch.bool))
            return
        idx = torch.nonzero(rows).squeeze(1)
        B = x.shape[0]
        xs = x[idx].clone()
        lo_s = lo.expand(B, x.shape[1])[idx]
        hi_s = hi.expand(B, x.shape[1])[idx]
        pinned = None if fixed is None else fixed[idx]
        problem = prob.problem("refine", lo_s, hi_s, x_ref=xs.clone(), grasp_fixed=pinned)
        cost = last.cost.copy()
        F, H = last.F.copy(), last.H.copy()
        violation, feasible = last.violation.copy(), last.feasible.copy()
        ix = idx.numpy()
        final = None
        for it in solve_augmented_lagrangian(problem, xs, al):
            final = it
            if it.done:
                break
            log_F, log_H, log_prior = it.report[:, 0], it.report[:, 1], it.report[:, 2]
            if stage == "joint":
                cs = -c.w_grasp * log_F - c.w_prior * log_prior - c.w_place * log_H
            elif stage == "place":
                cs = -c.w_place * log_H
            else:
                cs = it.objective
            cost[ix] = cs.numpy()
            F[ix], H[ix] = torch.exp(log_F).numpy(), torch.exp(log_H).numpy()
            violation[ix] = it.max_violation.numpy()
            # the result's tolerance, as the other stages stream it
            feasible[ix] = (it.max_violation <= c.feasibility_tol).numpy()
            key = np.where(feasible, cost, np.inf)
            b = int(np.argmin(key)) if bool(feasible.any()) else int(np.argmin(violation))
            xb = it.x[int(np.searchsorted(ix, b))] if rows[b] else x[b]
            yield PlanIterate(
                stage="restore",
                iteration=last.iteration + it.iteration,
                cost=cost.copy(),
                F=F.copy(),
                H=H.copy(),
                violation=violation.copy(),
                feasible=feasible.copy(),
                best=b,
                best_cost=float(cost[b]),
                best_F=float(F[b]),
                best_H=float(H[b]),
                best_x=xb.numpy().copy(),
                elapsed_s=time.perf_counter() - t0,
            )
        assert final is not None
        after = prob.violations(final.x)
        worst_before = torch.stack(list(before.values()), 1).amax(1)[idx]
        worst_after = torch.stack(list(after.values()), 1).amax(1)
        better = worst_after < worst_before
        x = x.clone()
        x[idx[better]] = final.x[better]
        restored = torch.zeros(B, dtype=torch.bool)
        restored[idx[better]] = worst_after[better] <= c.feasibility_tol
        yield _Solved(x, restored)

    def _stage_one(
        self, prob: _Problem, t0: float, timings: dict
    ) -> Generator[PlanIterate, None, tuple[torch.Tensor, int]]:
        """The grasp stage, timed: yields its iterates and returns the ranked grasps
        ``(G, 15)`` with the last iteration number."""
        ts = time.perf_counter()
        x_grasp, n_it = None, 0
        for item in self._grasp_stage(prob, t0):
            if isinstance(item, PlanIterate):
                n_it = item.iteration
                yield item
            else:
                x_grasp = item
        assert x_grasp is not None
        timings["grasp_stage"] = time.perf_counter() - ts
        return self._rank_grasps(prob, x_grasp), n_it

    @staticmethod
    def _pin_grasp(
        prob: _Problem, x0: torch.Tensor, rows: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-start bounds ``(lo, hi)`` that hold the grasp (first 8 variables) of ``rows`` at
        their values in ``x0``."""
        lo = prob.lo.expand(x0.shape[0], 15).clone()
        hi = prob.hi.expand(x0.shape[0], 15).clone()
        lo[rows, :8], hi[rows, :8] = x0[rows, :8], x0[rows, :8]
        return lo, hi

    def _joint(
        self, prob: _Problem, t0: float, timings: dict, ladder: tuple[_Problem, ...] = ()
    ) -> Iterator:
        """The joint method on ``prob``; with a ``ladder`` (``prob`` then is the problem at
        :attr:`PlannerConfig.objective_alpha`, ``ladder`` the joint problems along
        :func:`alpha_ladder`, the request's last), the solved batch is continued along it
        (:meth:`_continue`).

        Why: the plan at an alpha is the best feasible start of the batch by ``F * H`` at
        that alpha. If the candidates at alpha ``b`` are among those at alpha ``a > b`` (here:
        every start keeps the better of its point before and after each step, so the batch of
        a decade contains, start by start, candidates at least as good as every lower decade's
        batch), the plan at ``a`` is feasible wherever the one at ``b`` is, and ``log F(x_a) -
        a/2 ||e_a||^2 >= log F(x_b) - a/2 ||e_b||^2``: it is farther from the target only by
        what a higher F pays for at the higher alpha (and not at all when ``x_a`` is also a
        candidate at ``b``). At ``objective_alpha`` (the benchmark's 10) nothing changes."""
        c = self.config
        grasps, n_it = yield from self._stage_one(prob, t0, timings)
        ts = time.perf_counter()
        first = self._grasp_first_starts(prob, grasps[0])
        n_free = max(0, c.n_starts - first.shape[0])
        x0 = torch.cat([first, self._joint_starts(prob, grasps, n_free)], 0) if n_free else first
        fixed = torch.zeros(x0.shape[0], dtype=torch.bool)
        fixed[: first.shape[0]] = True
        yield self._snapshot(prob, x0, "starts", n_it, t0)
        timings["starts"] = time.perf_counter() - ts
        ts = time.perf_counter()
        lo, hi = self._pin_grasp(prob, x0, fixed)
        problem = prob.problem("joint", lo, hi, grasp_fixed=fixed)
        solved = None
        for item in self._solve(prob, problem, x0, "joint", t0, n_it, (lo, hi, fixed)):
            if isinstance(item, PlanIterate):
                n_it = item.iteration
                yield item
            else:
                solved = item
        assert solved is not None
        timings["solve"] = time.perf_counter() - ts
        if ladder:
            ts = time.perf_counter()
            solved = yield from self._continue(prob, ladder, solved, (lo, hi, fixed), t0, n_it)
            timings["continuation"] = time.perf_counter() - ts
        yield solved

    def _continue(
        self,
        ref: _Problem,
        ladder: tuple[_Problem, ...],
        solved: _Solved,
        bounds: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
        t0: float,
        n_it: int,
    ) -> Generator[PlanIterate, None, _Solved]:
        """The alpha continuation of the joint batch ``solved`` (solved on ``ref``, the
        problem at :attr:`PlannerConfig.objective_alpha`): for each problem of ``ladder`` (the
        joint problem at the alphas of :func:`alpha_ladder`, the request's last), the batch is
        solved on from where it is with :attr:`PlannerConfig.continuation_al` (and the
        restoration of its near misses), and every start keeps its point before the step or
        takes the one after it (:func:`_continued_rows`). Yields the iterates (stage
        ``joint``, then ``restore``) and returns the batch."""
        c = self.config
        lo, hi, fixed = bounds
        prev = ref
        for prob in ladder:
            problem = prob.problem("joint", lo, hi, grasp_fixed=fixed)
            stepped = None
            for item in self._solve(
                prob, problem, solved.x, "joint", t0, n_it, bounds, al=c.continuation_al
            ):
                if isinstance(item, PlanIterate):
                    n_it = item.iteration
                    yield item
                else:
                    stepped = item
            assert stepped is not None
            solved = _continued_rows(prev, prob, solved, stepped, c.feasibility_tol)
            prev = prob
        return solved

    def _sequential(self, prob: _Problem, t0: float, timings: dict) -> Iterator:
        grasps, n_it = yield from self._stage_one(prob, t0, timings)
        # Stage 2: the placement for the best grasp, fixed.
        ts = time.perf_counter()
        x1 = self._grasp_first_starts(prob, grasps[0])
        timings["starts"] = time.perf_counter() - ts
        ts = time.perf_counter()
        lo, hi = self._pin_grasp(prob, x1, torch.ones(x1.shape[0], dtype=torch.bool))
        fixed = torch.ones(x1.shape[0], dtype=torch.bool)
        problem = prob.problem("place", lo, hi)
        yield from self._solve(prob, problem, x1, "place", t0, n_it, (lo, hi, fixed))
        timings["solve"] = time.perf_counter() - ts

    def _sampling(self, prob: _Problem, t0: float, timings: dict) -> Iterator:
        c = self.config
        ts = time.perf_counter()
        q_g, s, _ = self._grasp_starts(prob)
        G = min(c.n_place_grasps, q_g.shape[0])
        cands = self._place_candidates(prob, q_g[:G], s[:G], c.n_starts)  # (G, n, 3)
        gen = torch.Generator().manual_seed(c.seed)
        gi = torch.randint(0, G, (c.n_starts,), generator=gen)
        pi = torch.randint(0, cands.shape[1], (c.n_starts,), generator=gen)
        xy = cands[gi, pi]
        q_p, _ = self._place_ik(prob, q_g[gi], xy)
        x0 = torch.cat([q_g[gi], s[gi, None], q_p], 1)
        yield self._snapshot(prob, x0, "starts", 0, t0)
        timings["starts"] = time.perf_counter() - ts
        ts = time.perf_counter()
        problem = prob.problem("refine", prob.lo, prob.hi, x_ref=x0.clone())
        yield from self._solve(prob, problem, x0, "refine", t0, 0, (prob.lo, prob.hi, None))
        timings["solve"] = time.perf_counter() - ts

    # -------------------------------------------------------------- the result

    def _infeasibility(
        self, prob: _Problem, request: PlanRequest, x: torch.Tensor, per: dict[str, float]
    ) -> Infeasibility:
        """The :class:`Infeasibility` of the start ``x (1, 15)`` whose violations are ``per``."""
        c = self.config
        name = max(per, key=per.get)
        at = _binding_side(prob, x, name)
        if at == "grasp":
            remedies: tuple[Remedy, ...] = ("another_pick",)
        elif request.alpha > 1.0 and request.method == "joint":
            # Only the joint method's solve sees alpha (the sequential placement and the
            # sampling refinement do not depend on it).
            remedies = ("target_elsewhere", "lower_alpha")
        else:
            remedies = ("target_elsewhere",)
        near = near_misses(
            {k: torch.tensor([v]) for k, v in per.items()},
            c.feasibility_tol,
            c.restore_length,
            c.restore_angle,
        )
        return Infeasibility(
            constraint=name,
            value=float(per[name]),
            threshold=c.feasibility_tol,
            unit="rad" if name in ANGULAR else "m",
            at=at,
            near_miss=bool(near[0]),
            remedies=remedies,
            violations={k: v for k, v in per.items() if v > c.feasibility_tol},
        )

    def _one_result(
        self,
        prob: _Problem,
        request: PlanRequest,
        x: torch.Tensor,
        t: dict[str, torch.Tensor],
        viol: dict[str, torch.Tensor],
        feasible: torch.Tensor,
        solved: _Solved,
        b: int,
    ) -> PlanResult:
        """The plan of start ``b`` of the solved batch ``x (B, 15)`` (its terms ``t`` and
        violations ``viol``), without iterations, timings, starts or alternatives."""
        c = self.config
        per = {k: float(v[b]) for k, v in viol.items()}
        ok = {k: v <= c.feasibility_tol for k, v in per.items()}
        is_feasible = bool(feasible[b])
        reason = ""
        why = None
        if not is_feasible:
            why = self._infeasibility(prob, request, x[b : b + 1], per)
            failed = [k for k, v in ok.items() if not v]
            reason = (
                "no feasible plan: "
                + "; ".join(f"{k} violated by {per[k]:.4f}" for k in failed)
                + f" (binding: {why.message})"
            )
        F = float(torch.exp(t["log_F"][b]))
        H = float(torch.exp(t["log_H"][b]))
        xb = x[b].detach().numpy()
        return PlanResult(
            method=request.method,
            feasible=is_feasible,
            reason=reason,
            grasp=GraspSolution(
                xb[:7].copy(),
                float(xb[7]),
                t["T_g"][b].numpy().copy(),
                float(t["open_flex"][b]),
            ),
            place=PlaceSolution(
                xb[8:].copy(), t["x_p"][b].numpy().copy(), t["T_p"][b].numpy().copy()
            ),
            p_grasp=F,
            p_place=H,
            p_joint=F * H,
            violations=per,
            constraint_ok=ok,
            iterations=0,
            timings={},
            T_move=t["T_move"][b].numpy().copy(),
            start_feasible=feasible.numpy().copy(),
            n_starts=int(x.shape[0]),
            restored=bool(solved.restored[b]),
            n_restored=int(solved.restored.sum()),
            infeasibility=why,
            cautions=plan_cautions(is_feasible, F, c),
            target=request.target,
            alpha=float(request.alpha),
        )

    def _result(
        self,
        prob: _Problem,
        request: PlanRequest,
        solved: _Solved,
        iterations: int,
        timings: dict[str, float],
    ) -> PlanResult:
        c = self.config
        x = solved.x
        viol = prob.violations(x)
        worst = torch.stack(list(viol.values()), 1).amax(1)
        feasible = worst <= c.feasibility_tol
        with torch.no_grad():
            t = prob.terms(x)
        log_joint = t["log_F"] + t["log_H"]
        if request.method == "sequential":
            # The grasp was fixed by stage 1; pick the best placement for it.
            score = t["log_H"]
        else:
            score = log_joint
        # Only an eligible start can be the plan (the alpha continuation's guard); the previous
        # alpha's plan always is, so a feasible batch keeps a plan.
        pick = feasible if solved.eligible is None else feasible & solved.eligible
        if not bool(pick.any()):
            pick = feasible
        score = torch.where(pick, score, torch.full_like(score, -torch.inf))
        b = int(torch.argmax(score)) if bool(feasible.any()) else int(torch.argmin(worst))
        best = self._one_result(prob, request, x, t, viol, feasible, solved, b)
        alternatives = []
        if bool(feasible[b]):
            palms = torch.stack([t["T_g"][:, :3, 3], t["T_p"][:, :3, 3]], 1)  # (B, 2, 3)
            kept = [b]
            for i in torch.argsort(score, descending=True).tolist():
                if len(alternatives) >= c.alternatives or not bool(pick[i]) or i in kept:
                    continue
                apart = (palms[i] - palms[kept]).norm(dim=-1)  # (kept, 2)
                if bool((apart < c.alternative_distinct_m).all(1).any()):
                    continue  # the same plan as one kept
                kept.append(i)
                alt = self._one_result(prob, request, x, t, viol, feasible, solved, i)
                alternatives.append(replace(alt, iterations=iterations, timings=dict(timings)))
        return replace(
            best,
            iterations=iterations,
            timings=dict(timings),
            alternatives=tuple(alternatives),
            starts=StartSolutions(
                T_world_palm_grasp=t["T_g"].detach().numpy().copy(),
                preshape=x[:, 7].detach().numpy().copy(),
                T_world_palm_place=t["T_p"].detach().numpy().copy(),
                p_grasp=torch.exp(t["log_F"]).detach().numpy().copy(),
                p_place=torch.exp(t["log_H"]).detach().numpy().copy(),
                feasible=feasible.numpy().copy(),
                open_flex=t["open_flex"].detach().numpy().copy(),
            ),
        )
