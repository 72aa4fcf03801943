"""One simulated grasp trial: a floating Reflex hand grasps and lifts one object off a table.

The trial runs in a :class:`app.sim.physx.PhysxWorld` (CPU PhysX, TGS, dt 1/240, 20 position and
1 velocity iterations) and follows the script of ``shared/notes/sapien.md``:

1. settle 0.25 s (object on the table, hand held at the pre-grasp pose, preshape set);
2. approach 0.10 m along the palm normal in 0.6 s;
3. close the fingers with ramped drive targets in 0.6 s, then squeeze 0.3 s;
4. lift 0.15 m (world +z) in 1.0 s, hold 0.5 s.

The hand is driven through its 6-DoF chain with stiff PD drives and velocity feedforward; the
chain's base frame is the pre-grasp palm pose, so approach and lift are prismatic targets.

Outcome (:class:`GraspTrial`): success when the object rose more than ``success_rise_m`` and is
still near the palm at the end. A trial whose approach pushed the object (more than
``push_limit_m`` horizontally before closing), whose hand touched the object already at the
pre-grasp pose, or whose hand hit the table before the lift is a failure; ``reason`` says which.
Motion is measured from pose differences (TGS body velocities are unreliable).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import trimesh

from app.errors import InputError
from app.sim.grasp_hand import (
    CHAIN_JOINTS,
    DISTAL_JOINTS,
    PALM_LINK,
    PRESHAPE_JOINTS,
    PROXIMAL_JOINTS,
    FloatingHandConfig,
    set_hand_drives,
    write_floating_hand_urdf,
)
from app.sim.physx import PhysxConfig, PhysxWorld

__all__ = [
    "REASONS",
    "GraspTrial",
    "TrialConfig",
    "pregrasp_pose",
    "run_trial",
]

#: Outcome reason codes (index = the code stored in datasets).
REASONS: tuple[str, ...] = (
    "success",
    "pushed",  # the approach moved the object more than push_limit_m horizontally
    "hit_table",  # a hand link pressed on the table before the lift
    "not_lifted",  # the object did not rise success_rise_m
    "dropped",  # the object rose but was not held near the palm at the end
    "pregrasp_collision",  # the hand touched the object at the pre-grasp pose
    "unstable_object",  # the object moved by itself while settling (bad rest pose)
)


@dataclass(frozen=True)
class TrialConfig:
    """Physics and script of a grasp trial (s, m, rad, N, N·m).

    Attributes:
        timestep, position_iterations, velocity_iterations: PhysX solver settings.
        settle_s, approach_m, approach_s, close_s, squeeze_s, lift_m, lift_s, hold_s: the script.
        chain_stiffness, chain_damping, chain_force_limit: PD drives of the 6-DoF chain.
        finger_stiffness, finger_damping: flexion drives.
        finger_force_limit, thumb_force_limit: flexion torque limits of fingers 1+2 and of the
            thumb (higher: fingers 1 and 2 otherwise overpower it).
        distal_force_scale: distal torque limits as a fraction of the proximal ones.
        proximal_close, distal_close: flexion targets at the end of the closing ramp.
        preshape_stiffness, preshape_damping, preshape_force_limit: swivel drives.
        finger_friction: friction (static = dynamic) of every hand link (the default material
            of the trial's world).
        object_friction: (static, dynamic) of the object unless a trial overrides it.
        table_friction: (static, dynamic) of the table.
        object_density: kg/m^3 unless a trial overrides it.
        table_half_size: half size of the table box; its top face is at z = table_height.
        table_height: world z of the table top.
        success_rise_m: the object must rise more than this.
        held_margin_m: at the end the object's centre must be within (half its largest extent +
            this margin, about the finger length) of the palm origin.
        push_limit_m: horizontal object motion before closing that labels a trial "pushed".
        settle_limit_m: object motion while settling that labels it "unstable_object".
        table_impulse: contact impulse (N s) between a hand link and the table that counts as a
            hit.
        contact_check_every: check table contacts every this many steps.
        early_exit: stop a trial as soon as its failure is certain (pushed, hit, pre-grasp
            collision).
        hand: geometry of the floating hand.
    """

    timestep: float = 1.0 / 240.0
    position_iterations: int = 20
    velocity_iterations: int = 1
    settle_s: float = 0.25
    approach_m: float = 0.10
    approach_s: float = 0.6
    close_s: float = 0.6
    squeeze_s: float = 0.3
    lift_m: float = 0.15
    lift_s: float = 1.0
    hold_s: float = 0.5
    chain_stiffness: float = 1e5
    chain_damping: float = 2e3
    chain_force_limit: float = 1e3
    finger_stiffness: float = 3e3
    finger_damping: float = 5.0
    finger_force_limit: float = 2.0
    thumb_force_limit: float = 4.0
    distal_force_scale: float = 0.5
    proximal_close: float = 1.9
    distal_close: float = 1.4
    preshape_stiffness: float = 1e4
    preshape_damping: float = 20.0
    preshape_force_limit: float = 10.0
    finger_friction: float = 1.5
    object_friction: tuple[float, float] = (0.8, 0.7)
    table_friction: tuple[float, float] = (0.6, 0.5)
    object_density: float = 400.0
    table_half_size: tuple[float, float, float] = (0.5, 0.5, 0.02)
    table_height: float = 0.0
    success_rise_m: float = 0.05
    held_margin_m: float = 0.15
    push_limit_m: float = 0.02
    settle_limit_m: float = 0.01
    table_impulse: float = 1e-3
    contact_check_every: int = 3
    early_exit: bool = True
    hand: FloatingHandConfig = field(default_factory=FloatingHandConfig)


@dataclass(frozen=True)
class GraspTrial:
    """Outcome of one trial.

    Attributes:
        success: the object rose more than ``success_rise_m`` and is held near the palm.
        reason: one of :data:`REASONS`; ``reason_code`` is its index.
        rise_m: object height gain at the end (m), relative to after settling.
        push_m: largest horizontal object displacement before closing (m).
        pushed: the approach pushed the object (``push_m > push_limit_m``).
        hit_table: a hand link pressed on the table before the lift.
        held: the object's centre was near the palm at the end.
        T_world_obj_final: ``(4, 4)`` object pose at the end of the trial.
        sim_s: simulated seconds; wall_s: wall-clock seconds including the scene build.
    """

    success: bool
    reason: str
    reason_code: int
    rise_m: float
    push_m: float
    pushed: bool
    hit_table: bool
    held: bool
    T_world_obj_final: np.ndarray
    sim_s: float
    wall_s: float


def pregrasp_pose(T_world_palm: np.ndarray, standoff_m: float) -> np.ndarray:
    """The palm pose ``standoff_m`` back along the palm normal from ``T_world_palm`` (4, 4)."""
    T = np.array(T_world_palm, dtype=np.float64, copy=True)
    T[:3, 3] -= standoff_m * T[:3, 2]
    return T


def _smooth(s: float) -> tuple[float, float]:
    """Smoothstep value and derivative on [0, 1]."""
    s = min(max(s, 0.0), 1.0)
    return 3 * s * s - 2 * s * s * s, 6 * s - 6 * s * s


def _check_pose(T: np.ndarray, field_name: str) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InputError(field_name, f"expected a finite (4, 4) transform, got shape {T.shape}")
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-5 or np.linalg.det(R) < 0:
        raise InputError(field_name, "the rotation part is not a rotation matrix")
    return T


def run_trial(
    convex_pieces: Sequence[trimesh.Trimesh],
    T_world_obj: np.ndarray,
    T_world_palm: np.ndarray,
    preshape: float,
    config: TrialConfig = TrialConfig(),
    *,
    object_friction: tuple[float, float] | None = None,
    object_density: float | None = None,
) -> GraspTrial:
    """Run one grasp trial.

    Args:
        convex_pieces: the object's convex collision pieces in its object frame.
        T_world_obj: ``(4, 4)`` object pose resting on the table (top at ``config.table_height``).
        T_world_palm: ``(4, 4)`` palm pose of the grasp (where the approach ends).
        preshape: finger spread in [0, pi/2].
        config: physics and script.
        object_friction, object_density: per-trial overrides of the config's values.

    Returns:
        :class:`GraspTrial`.
    """
    t0 = time.perf_counter()
    c = config
    T_world_obj = _check_pose(T_world_obj, "T_world_obj")
    T_world_palm = _check_pose(T_world_palm, "T_world_palm")
    if not 0.0 <= float(preshape) <= np.pi / 2 + 1e-9:
        raise InputError("preshape", f"must be in [0, pi/2], got {preshape}")
    preshape = float(min(preshape, np.pi / 2))

    world = PhysxWorld(
        PhysxConfig(
            timestep=c.timestep,
            position_iterations=c.position_iterations,
            velocity_iterations=c.velocity_iterations,
            static_friction=c.finger_friction,
            dynamic_friction=c.finger_friction,
        )
    )
    T_table = np.eye(4)
    T_table[2, 3] = c.table_height - c.table_half_size[2]
    T_table[:2, 3] = T_world_obj[:2, 3]
    world.add_static_box("table", c.table_half_size, T_table, friction=c.table_friction)
    obj = world.add_rigid(
        "object",
        convex_pieces,
        T_world_obj,
        density=c.object_density if object_density is None else object_density,
        friction=c.object_friction if object_friction is None else object_friction,
    )
    verts = np.concatenate([np.asarray(p.vertices) for p in convex_pieces])
    centre_obj = 0.5 * (verts.min(axis=0) + verts.max(axis=0))
    half_extent = 0.5 * float(np.max(verts.max(axis=0) - verts.min(axis=0)))

    T_base = pregrasp_pose(T_world_palm, c.approach_m)
    robot = world.load_robot(write_floating_hand_urdf(c.hand), T_base, fix_root=True)
    hand_links = {n for n in robot.link_names if n.startswith("reflex_")}
    robot.set_drive(c.chain_stiffness, c.chain_damping, c.chain_force_limit, CHAIN_JOINTS)
    set_hand_drives(robot, c)
    robot.set_qpos([preshape, preshape], PRESHAPE_JOINTS)
    robot.set_targets([preshape, preshape], joint_names=PRESHAPE_JOINTS)
    robot.set_targets(np.zeros(6), joint_names=CHAIN_JOINTS)
    robot.set_targets(np.zeros(3), joint_names=PROXIMAL_JOINTS)
    robot.set_targets(np.zeros(3), joint_names=DISTAL_JOINTS)

    dt = c.timestep
    R_base = T_base[:3, :3]
    lift_dir_base = R_base.T @ np.array([0.0, 0.0, 1.0])

    def steps(seconds: float) -> int:
        return max(1, round(seconds / dt))

    def hand_touches(other: str, min_impulse: float) -> bool:
        for a, b, imp in world.contact_pairs():
            if imp >= min_impulse and (
                (a == other and b in hand_links) or (b == other and a in hand_links)
            ):
                return True
        return False

    def finish(reason: str, push_m: float, hit: bool, rise: float, held: bool) -> GraspTrial:
        code = REASONS.index(reason)
        return GraspTrial(
            success=reason == "success",
            reason=reason,
            reason_code=code,
            rise_m=float(rise),
            push_m=float(push_m),
            pushed=push_m > c.push_limit_m,
            hit_table=hit,
            held=held,
            T_world_obj_final=world.body_pose(obj),
            sim_s=world.time,
            wall_s=time.perf_counter() - t0,
        )

    # 0. the open hand must not overlap the object at the pre-grasp pose (PhysX would eject it)
    world.step()
    for ct in world.contacts():
        pair = {ct.name_a, ct.name_b}
        if "object" in pair and pair & hand_links and ct.separation < -1e-3:
            return finish("pregrasp_collision", 0.0, False, 0.0, False)

    # 1. settle
    world.step(steps(c.settle_s) - 1)
    T_settled = world.body_pose(obj)
    p0 = T_settled[:3, 3]
    if hand_touches("object", c.table_impulse):
        return finish("pregrasp_collision", 0.0, False, 0.0, False)
    if np.linalg.norm(p0 - T_world_obj[:3, 3]) > c.settle_limit_m:
        return finish("unstable_object", 0.0, False, 0.0, False)

    hit = False
    push_m = 0.0

    def track_push() -> float:
        d = world.body_pose(obj)[:3, 3] - p0
        return float(np.hypot(d[0], d[1]))

    # 2. approach along the base z (the palm normal)
    n = steps(c.approach_s)
    for i in range(n):
        s, ds = _smooth((i + 1) / n)
        q = np.array([0.0, 0.0, c.approach_m * s, 0.0, 0.0, 0.0])
        qd = np.array([0.0, 0.0, c.approach_m * ds / c.approach_s, 0.0, 0.0, 0.0])
        robot.set_targets(q, qd, CHAIN_JOINTS)
        world.step()
        if (i + 1) % c.contact_check_every == 0 or i == n - 1:
            push_m = max(push_m, track_push())
            hit = hit or hand_touches("table", c.table_impulse)
            if c.early_exit and (hit or push_m > c.push_limit_m):
                break
    q_grasp = np.array([0.0, 0.0, c.approach_m, 0.0, 0.0, 0.0])
    robot.set_targets(q_grasp, np.zeros(6), CHAIN_JOINTS)
    if c.early_exit and push_m > c.push_limit_m:
        return finish("pushed", push_m, hit, 0.0, False)
    if c.early_exit and hit:
        return finish("hit_table", push_m, hit, 0.0, False)

    # 3. close with ramped targets, then squeeze
    n = steps(c.close_s)
    for i in range(n):
        s, ds = _smooth((i + 1) / n)
        robot.set_targets(
            np.full(3, c.proximal_close * s),
            np.full(3, c.proximal_close * ds / c.close_s),
            PROXIMAL_JOINTS,
        )
        robot.set_targets(
            np.full(3, c.distal_close * s),
            np.full(3, c.distal_close * ds / c.close_s),
            DISTAL_JOINTS,
        )
        world.step()
        if (i + 1) % c.contact_check_every == 0:
            hit = hit or hand_touches("table", c.table_impulse)
    robot.set_targets(np.full(3, c.proximal_close), np.zeros(3), PROXIMAL_JOINTS)
    robot.set_targets(np.full(3, c.distal_close), np.zeros(3), DISTAL_JOINTS)
    n = steps(c.squeeze_s)
    for i in range(n):
        world.step()
        if (i + 1) % c.contact_check_every == 0:
            hit = hit or hand_touches("table", c.table_impulse)
    if c.early_exit and hit:
        return finish("hit_table", push_m, hit, 0.0, False)

    # 4. lift along world +z, hold
    n = steps(c.lift_s)
    for i in range(n):
        s, ds = _smooth((i + 1) / n)
        q = q_grasp.copy()
        q[:3] += lift_dir_base * c.lift_m * s
        qd = np.zeros(6)
        qd[:3] = lift_dir_base * c.lift_m * ds / c.lift_s
        robot.set_targets(q, qd, CHAIN_JOINTS)
        world.step()
    q = q_grasp.copy()
    q[:3] += lift_dir_base * c.lift_m
    robot.set_targets(q, np.zeros(6), CHAIN_JOINTS)
    world.step(steps(c.hold_s))

    T_end = world.body_pose(obj)
    rise = float(T_end[2, 3] - p0[2])
    centre_world = T_end[:3, :3] @ centre_obj + T_end[:3, 3]
    palm = robot.link_pose(PALM_LINK)[:3, 3]
    held = bool(np.linalg.norm(centre_world - palm) < half_extent + c.held_margin_m)
    if push_m > c.push_limit_m:
        reason = "pushed"
    elif hit:
        reason = "hit_table"
    elif rise <= c.success_rise_m:
        reason = "not_lifted"
    elif not held:
        reason = "dropped"
    else:
        reason = "success"
    return finish(reason, push_m, hit, rise, held)
