"""An independent re-check of a returned plan: every constraint, with code the solver does not use.

:func:`verify_plan` recomputes each constraint of a :class:`~app.planning.planner.PlanResult`
from its joint values alone, with the reference kinematics
(:class:`app.planning.kinematics.RobotKinematics`, pytorch-kinematics, the model that agrees with
SAPIEN) instead of the solver's fast :class:`~app.planning.arm.ArmKinematics`:

* palm poses at the grasp and the placement, compared with the plan's (``grasp_pose``,
  ``place_pose``), and the object's rigid motion ``T_move = T_world_palm_place @
  inv(T_world_palm_grasp)`` (``object_motion``);
* ``upright`` (the object's up axis stays world z), ``height`` (released ``place_lift`` above
  its pick height);
* ``x_p``: the moved cloud's centroid (every point of ``Z_O`` moved, not a subsample) and the
  yaw of the grasp model's object frame plus the move's yaw, compared with the plan's; and
  ``place_region`` (x_p inside the region);
* ``object_clearance``: every moved object point clear of the other objects
  (``sdf.query(include_table=False)``);
* ``gripper_clearance`` (at the placement, objects only) and ``grasp_clearance`` (at the grasp,
  objects and table): the hand's surface points placed by the reference FK's link poses of the
  hand base and the six finger links (hand joints ``hand_q(preshape, 0.35, 0.35)``, the
  planner's loosely closed hand), sampled on their collision boxes (the faces' centre lines of
  each finger box, the contact face and back of the palm box, the planner's point layout);
* ``arm_above_table``: the reference sphere model (every link but the base and link 1, the rigid
  hand base; fingers are covered by the hand points) above the table at both configurations;
* ``arm_clearance``: the same spheres clear of the other objects (``include_table=False``) by
  ``arm_clearance`` at both configurations (radii capped below the SDF truncation);
* ``reach``: the far ends of the motion's straight lines (approach, lift, descent, retreat)
  within the arm's reach: the wrist centre, moved with the palm, inside the shoulder distance
  range the elbow allows (from the reference FK of the straight and the bent arm);
* ``line_clearance``: the open fingers' distal links clear of the other objects where the
  motion moves the hand open: at the grasp and at ``StraightLines.sweep_fractions`` of the
  approach (the plan's ``open_flex``; of the table too), at the placement and at those of the
  retreat (the release's, ``HAND_DRIVES.proximal_release``);
* ``joint_limits``: both arm configurations inside ``limit_fraction`` of the range, the preshape
  inside its range.

Each check reports its value, its threshold and whether it holds. Thresholds are the planner's
(:class:`~app.planning.planner.PlannerConfig`), loosened by its ``feasibility_tol`` exactly as
the planner decides feasibility; the pose comparisons use ``pose_tol``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from app.planning.grasp_model import object_frame
from app.planning.kinematics import RobotKinematics
from app.planning.planner import PlannerConfig, PlanningScene, PlanResult
from app.planning.sdf import SceneSDF
from app.robot import model as m
from app.robot.urdf import hand_link_shapes

__all__ = ["VerifyCheck", "VerifyReport", "verify_plan"]

#: Flex (rad) of every finger joint in the hand geometry the planner checks (its loosely closed
#: hand, :func:`app.planning.arm.hand_points_palm`'s defaults).
HAND_FLEX = 0.35


@dataclass(frozen=True)
class VerifyCheck:
    """One re-checked constraint.

    Attributes:
        name: the constraint.
        value: the measured value (m or rad).
        threshold: the bound it is compared with.
        comparison: ``"<="`` (value must not exceed the threshold) or ``">="``.
        ok: the comparison holds.
        detail: what was measured, for people.
    """

    name: str
    value: float
    threshold: float
    comparison: str
    ok: bool
    detail: str = ""

    def to_dict(self) -> dict:
        return {
            "value": float(self.value),
            "threshold": float(self.threshold),
            "comparison": self.comparison,
            "ok": bool(self.ok),
            "detail": self.detail,
        }


@dataclass
class VerifyReport:
    """Result of :func:`verify_plan`.

    Attributes:
        ok: every check holds.
        checks: per name, its :class:`VerifyCheck`.
        x_p: ``(3,)`` the recomputed placement (x, y, yaw).
        T_move: ``(4, 4)`` the recomputed object motion.
    """

    ok: bool
    checks: dict[str, VerifyCheck]
    x_p: np.ndarray = field(default_factory=lambda: np.zeros(3))
    T_move: np.ndarray = field(default_factory=lambda: np.eye(4))

    @property
    def failed(self) -> list[str]:
        """Names of the checks that do not hold."""
        return [k for k, c in self.checks.items() if not c.ok]

    def summary(self) -> dict:
        return {
            "ok": bool(self.ok),
            "failed": self.failed,
            "checks": {k: c.to_dict() for k, c in self.checks.items()},
        }


_SHOULDER, _WRIST = "lbr_iiwa_link_2", "lbr_iiwa_link_6"


def _reach_check(
    kin: RobotKinematics, q: torch.Tensor, T_g: np.ndarray, T_p: np.ndarray, c: PlannerConfig
) -> VerifyCheck:
    """The far ends of the straight lines (approach start, lift end, descent start, retreat
    end): the wrist centre (joint 6) moved with the palm, its distance to the shoulder centre
    (joint 2) inside the range the elbow allows, by the reference FK: the straight arm gives the
    largest distance, the elbow at ``limit_fraction`` of its limit the smallest."""
    L = c.lines
    q4 = c.limit_fraction * float(max(abs(kin.q_min[3]), abs(kin.q_max[3])))
    q_ref = torch.zeros(2, 7, dtype=torch.float64)
    q_ref[1, 3] = q4
    with torch.no_grad():
        ref = kin.link_poses(q_ref, links=[_SHOULDER, _WRIST])
        at = kin.link_poses(q, links=[_SHOULDER, _WRIST])
    span = (ref[_WRIST][:, :3, 3] - ref[_SHOULDER][:, :3, 3]).norm(dim=-1).numpy()
    r_lo, r_hi = span[1] + L.reach_margin, span[0] - L.reach_margin
    S = at[_SHOULDER][:, :3, 3].numpy()
    W = at[_WRIST][:, :3, 3].numpy()
    up = np.array([0.0, 0.0, 1.0])
    ends = [
        W[0] - L.standoff * T_g[:3, 2] - S[0],
        W[0] + L.lift * up - S[0],
        W[1] + L.descend * up - S[1],
        W[1] - L.retreat * T_p[:3, 2] - S[1],
    ]
    r = np.linalg.norm(np.stack(ends), axis=1)
    margin = float(np.min(np.minimum(r - r_lo, r_hi - r)))
    return _check(
        "reach",
        margin,
        -c.feasibility_tol,
        ">=",
        f"the wrist centre at the ends of the approach, lift, descent and retreat lines inside "
        f"{r_lo:.3f}..{r_hi:.3f} m of the shoulder (least margin)",
    )


def _line_clearance_check(
    kin: RobotKinematics,
    q: torch.Tensor,
    preshape: float,
    open_flex: float,
    T_g: np.ndarray,
    T_p: np.ndarray,
    sdf: SceneSDF,
    c: PlannerConfig,
) -> VerifyCheck:
    """The open fingers' distal links (reference FK) clear of the other objects at the grasp
    and along the approach (the plan's open hand ``open_flex``), and at the placement and along
    the retreat (the release's, ``HAND_DRIVES.proximal_release``), at the
    ``StraightLines.sweep_fractions``."""
    L = c.lines
    samples = {
        k: v for k, v in _hand_points_links(L.sweep_points_per_link).items() if "distal" in k
    }
    q_open = torch.as_tensor(
        np.stack(
            [
                m.hand_q(preshape, open_flex, 0.0),
                m.hand_q(preshape, m.HAND_DRIVES.proximal_release, 0.0),
            ]
        )
    )
    with torch.no_grad():
        poses = kin.link_poses(q, q_open, links=list(samples))
    pts = np.concatenate(
        [
            np.einsum("bij,pj->bpi", poses[k][:, :3, :3].numpy(), v)
            + poses[k][:, None, :3, 3].numpy()
            for k, v in samples.items()
        ],
        axis=1,
    )  # (2, Q, 3)
    at_g = np.concatenate([pts[0] - f * L.standoff * T_g[:3, 2] for f in L.sweep_fractions])
    at_p = np.concatenate([pts[1] - f * L.retreat * T_p[:3, 2] for f in L.sweep_fractions])
    d_objects = sdf.query(torch.as_tensor(np.concatenate([at_g, at_p])), include_table=False)
    # the approach's open fingertips clear of the table too
    d = min(float(d_objects.min()), float(at_g[:, 2].min()) - sdf.table_height)
    return _check(
        "line_clearance",
        d,
        L.sweep_clearance - c.feasibility_tol,
        ">=",
        "least SDF of the open fingers at the grasp and the placement and along the approach "
        "and the retreat from them (the objects; along the approach, the table too)",
    )


def _check(name: str, value: float, threshold: float, comparison: str, detail: str) -> VerifyCheck:
    value = float(value)
    ok = value <= threshold if comparison == "<=" else value >= threshold
    return VerifyCheck(
        name, value, float(threshold), comparison, bool(ok and math.isfinite(value)), detail
    )


def _pose_error(A: np.ndarray, B: np.ndarray) -> float:
    """Position error (m) plus rotation angle (rad) between two transforms."""
    dp = float(np.linalg.norm(A[:3, 3] - B[:3, 3]))
    R = A[:3, :3].T @ B[:3, :3]
    ang = math.acos(max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0)))
    return dp + ang


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _hand_points_links(points_per_link: int, palm_grid: int = 5) -> dict[str, np.ndarray]:
    """Per hand link, ``(K, 3)`` sample points in the link frame on its collision box: the box's
    centre line and the centre lines of its four long faces (fingers), the top and bottom face
    grids (hand base box)."""
    out: dict[str, np.ndarray] = {}
    for link, shapes in hand_link_shapes().items():
        pts = []
        for kind, dims, centre in shapes:
            if kind != "box":
                continue
            sx, sy, sz = dims
            cx, cy, cz = centre
            if link == m.HAND_BASE_LINK:
                g = np.linspace(-0.5, 0.5, palm_grid)
                gx, gy = np.meshgrid(g * sx, g * sy, indexing="ij")
                for z in (cz - sz / 2, cz + sz / 2):
                    pts.append(
                        np.stack([gx.ravel() + cx, gy.ravel() + cy, np.full(gx.size, z)], axis=1)
                    )
            else:
                t = np.linspace(cz - sz / 2, cz + sz / 2, points_per_link)
                for ox, oy in (
                    (0.0, 0.0),
                    (sx / 2, 0.0),
                    (-sx / 2, 0.0),
                    (0.0, sy / 2),
                    (0.0, -sy / 2),
                ):
                    pts.append(np.stack([np.full_like(t, cx + ox), np.full_like(t, cy + oy), t], 1))
        if pts:
            out[link] = np.vstack(pts)
    return out


def verify_plan(
    result: PlanResult,
    scene: PlanningScene,
    config: PlannerConfig | None = None,
    *,
    pose_tol: float = 1e-4,
    kinematics: RobotKinematics | None = None,
) -> VerifyReport:
    """Re-check every constraint of ``result`` in ``scene`` (see the module docstring).

    Args:
        result: the plan (feasible or not).
        scene: the planning scene it was planned in (``scene.sdf`` built).
        config: the planner settings it was planned with (thresholds, ``place_lift``).
        pose_tol: tolerance of the pose and placement comparisons (m + rad).
        kinematics: a reference model to reuse (built when None).
    """
    c = config or PlannerConfig()
    if scene.sdf is None:
        raise ValueError("scene.sdf is not built: use PlanningScene.build")
    kin = kinematics or RobotKinematics()
    tol = c.feasibility_tol
    sdf = scene.sdf
    h = float(scene.table_height)
    q_g = np.asarray(result.grasp.q, dtype=np.float64)
    q_p = np.asarray(result.place.q, dtype=np.float64)
    s = float(result.grasp.preshape)
    q = torch.as_tensor(np.stack([q_g, q_p]))
    q_hand = torch.as_tensor(m.hand_q(s, HAND_FLEX, HAND_FLEX))
    checks: dict[str, VerifyCheck] = {}

    def add(ch: VerifyCheck) -> None:
        checks[ch.name] = ch

    with torch.no_grad():
        samples = _hand_points_links(c.hand_points_per_link)
        poses = kin.link_poses(q, q_hand, links=[*samples, m.PALM_LINK])
        T_g = poses[m.PALM_LINK][0].numpy()
        T_p = poses[m.PALM_LINK][1].numpy()
        hand = np.concatenate(
            [
                np.einsum("bij,pj->bpi", poses[k][:, :3, :3].numpy(), v)
                + poses[k][:, None, :3, 3].numpy()
                for k, v in samples.items()
            ],
            axis=1,
        )  # (2, P, 3): at the grasp, at the placement
        centres = kin.sphere_positions(q, q_hand).numpy()
    keep = [
        i
        for i, n in enumerate(kin.sphere_links)
        if n not in ("lbr_iiwa_link_0", "lbr_iiwa_link_1")
        and (n in m.ARM_LINK_NAMES or n == m.HAND_BASE_LINK)
    ]
    radii = kin.sphere_radii.numpy()[keep]

    add(
        _check(
            "grasp_pose",
            _pose_error(T_g, np.asarray(result.grasp.T_world_palm)),
            pose_tol,
            "<=",
            "reference FK of q_g vs the plan's grasp palm pose (m + rad)",
        )
    )
    add(
        _check(
            "place_pose",
            _pose_error(T_p, np.asarray(result.place.T_world_palm)),
            pose_tol,
            "<=",
            "reference FK of q_p vs the plan's place palm pose (m + rad)",
        )
    )
    T_move = T_p @ np.linalg.inv(T_g)
    add(
        _check(
            "object_motion",
            _pose_error(T_move, np.asarray(result.T_move)),
            pose_tol,
            "<=",
            "T_world_palm_place @ inv(T_world_palm_grasp) vs the plan's T_move (m + rad)",
        )
    )
    add(
        _check(
            "upright",
            float(np.abs(T_move[:2, 2]).max()),
            tol,
            "<=",
            "largest x/y component of the object's up axis after the move",
        )
    )
    add(
        _check(
            "height",
            abs(float(T_move[2, 3]) - c.place_lift),
            tol,
            "<=",
            f"|vertical move - place_lift {c.place_lift:.3f} m|",
        )
    )

    Z_O = np.asarray(scene.Z_O, dtype=np.float64)
    moved = Z_O @ T_move[:3, :3].T + T_move[:3, 3]
    T_obj, _ = object_frame(Z_O)
    yaw = math.atan2(T_obj[1, 0], T_obj[0, 0]) + math.atan2(T_move[1, 0], T_move[0, 0])
    x_p = np.array([moved[:, 0].mean(), moved[:, 1].mean(), _wrap(yaw)])
    plan_x_p = np.asarray(result.place.x_p, dtype=np.float64)
    err = float(np.linalg.norm(x_p[:2] - plan_x_p[:2])) + abs(_wrap(x_p[2] - plan_x_p[2]))
    add(_check("x_p", err, pose_tol, "<=", "recomputed placement vs the plan's x_p (m + rad)"))
    reg = scene.place_region
    margin = min(x_p[0] - reg.min[0], x_p[1] - reg.min[1], reg.max[0] - x_p[0], reg.max[1] - x_p[1])
    add(
        _check(
            "place_region",
            margin,
            -tol,
            ">=",
            f"distance of x_p ({x_p[0]:.3f}, {x_p[1]:.3f}) inside the place region's nearest edge",
        )
    )
    d_obj = float(sdf.query(torch.as_tensor(moved), include_table=False).min())
    add(
        _check(
            "object_clearance",
            d_obj,
            c.object_clearance - tol,
            ">=",
            f"least SDF over all {len(Z_O)} moved object points (objects only)",
        )
    )
    d_grip = float(sdf.query(torch.as_tensor(hand[1]), include_table=False).min())
    add(
        _check(
            "gripper_clearance",
            d_grip,
            c.gripper_clearance - tol,
            ">=",
            "least SDF over the hand's points at the placement (objects only)",
        )
    )
    d_grasp = float(sdf.query(torch.as_tensor(hand[0]), include_table=True).min())
    add(
        _check(
            "grasp_clearance",
            d_grasp,
            c.grasp_clearance - tol,
            ">=",
            "least SDF over the hand's points at the grasp (objects and table)",
        )
    )
    above = float((centres[:, keep, 2] - radii - h).min())
    add(
        _check(
            "arm_above_table",
            above,
            -tol,
            ">=",
            "lowest arm sphere's clearance above the table at the grasp and the placement",
        )
    )
    # Arm spheres clear of the other objects, radii capped as the planner caps them (just below
    # the SDF's truncation distance, which no larger clearance can be read from).
    cap = sdf.config.truncation_outside - c.arm_clearance - 0.005
    r_clear = np.minimum(radii, cap)
    d_arm = sdf.query(torch.as_tensor(centres[:, keep]), include_table=False).numpy()
    arm_clear = float((d_arm - r_clear).min())
    add(
        _check(
            "arm_clearance",
            arm_clear,
            c.arm_clearance - tol,
            ">=",
            "least clearance of an arm sphere to the other objects at the grasp and the placement",
        )
    )
    add(_reach_check(kin, q, T_g, T_p, c))
    add(_line_clearance_check(kin, q, s, float(result.grasp.open_flex), T_g, T_p, sdf, c))
    q_min, q_max = kin.q_min.numpy(), kin.q_max.numpy()
    mid, half = 0.5 * (q_min + q_max), 0.5 * (q_max - q_min) * c.limit_fraction
    excess = float(np.max(np.abs(np.stack([q_g, q_p]) - mid) - half))
    lo, hi = m.HAND.preshape_range
    excess = max(excess, lo - s, s - hi)
    add(
        _check(
            "joint_limits",
            max(excess, 0.0),
            tol,
            "<=",
            f"largest excursion beyond {c.limit_fraction:.0%} of a joint range (or the preshape "
            "range)",
        )
    )
    ok = all(ch.ok for ch in checks.values())
    return VerifyReport(ok=ok, checks=checks, x_p=x_p, T_move=T_move)
