"""One simulated grasp trial: the robot's Reflex hand, floating, grasps an object on a table, lifts
it and carries it as the arm would.

The trial runs in a :class:`app.sim.physx.PhysxWorld` (CPU PhysX, TGS, dt 1/240, 20 position and
1 velocity iterations). The hand is the robot model's (:mod:`app.sim.grasp_hand`), with the
robot's hand drives (:data:`app.robot.model.HAND_DRIVES`); the palm moves as the executed motion
moves it (:data:`app.robot.model.CARRY_LIMITS`):

1. settle 0.25 s (object on the table, hand held at the pre-grasp pose, preshape set);
2. approach ``approach_m`` along the palm normal on the palm's line profile;
3. close the fingers (the closing ramp, then the squeeze: ``HAND_DRIVES.grip_s``), exactly as
   the executor does at the grasp;
4. lift ``lift_m`` straight up on the line profile (the motion's lift);
5. carry: move ``carry_m`` horizontally while turning by ``carry_turn`` about the vertical, at
   the carrying limits (speed, acceleration, angular speed and acceleration: what the executed
   transfer may reach), stop, hold ``carry_hold_s``;
6. release (a trial that held through the carry): put the object down (straight down by the lift,
   to ``release_height_m`` above where it was picked), open the hand from the fingers' measured
   flex to the release's open hand (``drives.proximal_release``, spread: the executor's
   release), retreat ``approach_m`` back along the approach axis, settle. A finger the object
   stopped while opening (``HandDrives.blocked``): every finger is held where it is, the palm backs
   off ``drives.release_backoff_m`` of the retreat and the hand opens again, as the executor does.

The hand is driven through its 6-DoF chain with stiff PD drives, velocity feedforward and
gravity compensation (as the executor compensates the arm and hand).

Outcome (:class:`GraspTrial`): a success is an object lifted more than ``success_rise_m`` and
still in the hand at the end of the carry, within ``slip_tol_m`` and ``slip_tol_deg`` of its
pose in the hand at the end of the lift, and within ``grasp_shift_tol_m`` and
``grasp_shift_tol_deg`` of the pose in the hand the grasp was planned with (the planned palm
pose against the object at rest): the placement is planned with that pose, so an object that
turns in the fingers while they close is placed off target even when it is held. Both changes
(translation of the object's centre and rotation, in the palm frame) are measured either way.
It must also be let go of: an object wedged between the open fingers is carried off by the
retreat (``not_released``: its centre rose more than the executor's ``place_height_tol_m`` from
where the open hand left it; before the release opened spread, objects wider than the straight
hand's aperture across the closing axis were), and left where it was put down (``knocked``: the
opening, the retreat or the settling moved its centre more than ``release_move_tol_m``
horizontally, or turned it more than ``release_turn_tol_deg``, from its pose when the hand began
to open: the executor judges the final pose, and a small object the opening fingers shove or
drag is placed off target even when it is let go of).
A trial whose approach pushed the object (more than ``push_limit_m`` horizontally before
closing), whose hand touched the object already at the pre-grasp pose, or whose hand hit the
table or a neighbour object before the carry is a failure; ``reason`` says which. Motion is
measured from pose differences (TGS body velocities are unreliable).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import trimesh

from app.errors import InputError
from app.planning.timing import trapezoid_profile
from app.robot.model import CARRY_LIMITS, HAND_DRIVES, CarryLimits, HandDrives
from app.sim.executor import ExecutorConfig
from app.sim.grasp_hand import (
    CHAIN_JOINTS,
    DISTAL_JOINTS,
    HELD_MARGIN_M,
    PALM_LINK,
    PRESHAPE_JOINTS,
    PROXIMAL_JOINTS,
    FloatingHandConfig,
    chain_angles,
    finger_targets,
    grip_targets,
    in_hand_change,
    make_room_to_open,
    release_start,
    set_hand_drives,
    set_open_stop,
    write_floating_hand_urdf,
)
from app.sim.physx import PhysxConfig, PhysxWorld
from app.sim.world import OBJECT_FRICTION, TABLE_FRICTION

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
    "hit_table",  # a hand link pressed on the table before the carry
    "not_lifted",  # the object did not rise success_rise_m
    "dropped",  # the object rose but was not held near the palm at the end of the lift
    "pregrasp_collision",  # the hand touched the object at the pre-grasp pose
    "unstable_object",  # the object moved by itself while settling (bad rest pose)
    "dropped_in_carry",  # held after the lift, out of the hand after the carry
    "slipped",  # still in the hand after the carry, but moved beyond the slip tolerance
    "hit_neighbour",  # a hand link pressed on another object before the carry
    "shifted",  # held through the carry, but moved in the hand from the grasp beyond tolerance
    "not_released",  # held and placed, but the open hand carried it off in the retreat
    "knocked",  # let go of, but the release moved or turned it beyond the release's tolerance
)


@dataclass(frozen=True)
class TrialConfig:
    """Physics and script of a grasp trial (s, m, rad, N).

    Attributes:
        timestep, position_iterations, velocity_iterations: PhysX solver settings.
        settle_s, approach_m, lift_m: the script's settle time and line lengths.
        carry_m, carry_turn: the carry's horizontal distance and its turn about the vertical.
        carry_hold_s: still time at the end of the carry before judging.
        release: run the release (step 6) for a trial that held through the carry; without it
            a trial ends after the carry (and ``released`` stays False).
        release_height_m: the object is put down this far above where it was picked (the
            planner's ``place_lift``).
        release_settle_s: still time after the retreat before the release is judged.
        release_height_tol_m: the object's centre may rise this much between the end of the
            opening and the end of the retreat (the executor's ``place_height_tol_m``).
        release_move_tol_m, release_turn_tol_deg: how far the release (opening, retreat,
            settling) may move the object's centre horizontally and turn it (the rotation
            angle, yaw and tilt together) from its pose when the hand began to open: the
            executor's place tolerances (3 cm; 15 deg, the smaller of yaw and tilt). The release
            alone may not use more than all of them; the small nudges of a release that lets go
            (up to about 1 cm and 10 deg for a slim box) stay successes.
        chain_stiffness, chain_damping, chain_force_limit: PD drives of the 6-DoF chain.
        drives: the hand's drives and gripper script (the robot's).
        carry: the palm's line profile and carrying limits (the executed motion's).
        object_friction: (static, dynamic) of the object unless a trial overrides it.
        table_friction: (static, dynamic) of the table.
        object_density: kg/m^3 unless a trial overrides it.
        table_half_size: half size of the table box; its top face is at z = table_height.
        table_height: world z of the table top.
        success_rise_m: the object must rise more than this during the lift.
        held_margin_m: the object's centre must be within (half its largest extent + this
            margin, about the finger length) of the palm origin to count as in the hand.
        slip_tol_m, slip_tol_deg: the largest change of the object's pose in the hand from the
            end of the lift to the end of the carry that is still a success.
        grasp_shift_tol_m, grasp_shift_tol_deg: the largest change of the object's pose in the
            hand from the planned grasp (planned palm pose, object at rest) to the end of the
            carry that is still a success: two thirds of the executor's place tolerance
            (:class:`app.sim.executor.ExecutorConfig`, 3 cm and 15 deg), the rest left to the
            transfer and the release.
        push_limit_m: horizontal object motion before closing that labels a trial "pushed".
        settle_limit_m: object motion while settling that labels it "unstable_object".
        table_impulse: contact impulse (N s) between a hand link and the table (or a
            neighbour) that counts as a hit.
        contact_check_every: check contacts every this many steps.
        early_exit: stop a trial as soon as its failure is certain (pushed, hit, pre-grasp
            collision, not lifted).
        hand: the chain that carries the floating hand.
    """

    # The executor's solver (its world's PhysxConfig defaults): a label is made as a carry runs.
    timestep: float = PhysxConfig.timestep
    position_iterations: int = PhysxConfig.position_iterations
    velocity_iterations: int = PhysxConfig.velocity_iterations
    settle_s: float = 0.25
    approach_m: float = 0.10
    lift_m: float = 0.15
    carry_m: float = 0.30
    carry_turn: float = math.radians(60.0)
    carry_hold_s: float = 0.5
    release: bool = True
    release_height_m: float = 0.005
    release_settle_s: float = 0.25
    release_height_tol_m: float = ExecutorConfig.place_height_tol_m
    release_move_tol_m: float = ExecutorConfig.place_position_tol_m
    release_turn_tol_deg: float = min(
        ExecutorConfig.place_yaw_tol_deg, ExecutorConfig.place_tilt_tol_deg
    )
    chain_stiffness: float = 1e5
    chain_damping: float = 2e3
    chain_force_limit: float = 1e3
    drives: HandDrives = HAND_DRIVES
    carry: CarryLimits = CARRY_LIMITS
    object_friction: tuple[float, float] = OBJECT_FRICTION
    table_friction: tuple[float, float] = TABLE_FRICTION
    object_density: float = 400.0
    table_half_size: tuple[float, float, float] = (0.6, 0.6, 0.02)
    table_height: float = 0.0
    success_rise_m: float = 0.05
    held_margin_m: float = HELD_MARGIN_M
    slip_tol_m: float = 0.01
    slip_tol_deg: float = 5.0
    grasp_shift_tol_m: float = 2.0 / 3.0 * ExecutorConfig.place_position_tol_m
    grasp_shift_tol_deg: float = (
        2.0 / 3.0 * min(ExecutorConfig.place_yaw_tol_deg, ExecutorConfig.place_tilt_tol_deg)
    )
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
        success: lifted more than ``success_rise_m`` and, after the carry, still in the hand
            within the slip tolerance of its pose in the hand at the end of the lift.
        reason: one of :data:`REASONS`; ``reason_code`` is its index.
        rise_m: object height gain at the end of the lift (m), relative to after settling.
        push_m: largest horizontal object displacement before closing (m).
        pushed: the approach pushed the object (``push_m > push_limit_m``).
        hit_table: a hand link pressed on the table before the carry.
        hit_neighbour: a hand link pressed on a neighbour object before the carry.
        held: the object's centre was near the palm at the end (of the carry, or of the lift
            when the trial stopped there).
        carried: the carry ran (the object was lifted and held at the end of the lift).
        slip_m: how far the object's centre moved in the palm frame from the end of the lift to
            the end (m); 0 when the carry did not run.
        slip_deg: the rotation of the object in the palm frame over the same time (deg).
        grasp_shift_m: how far the object's centre moved in the palm frame from the planned
            grasp (the planned palm pose against the object at rest) to the end (m); 0 when the
            carry did not run.
        grasp_shift_deg: the rotation of the object in the palm frame over the same time (deg).
        release_ran: the release ran (the trial held through the carry within tolerance).
        released: the release ran and the open hand left the object where it put it down.
        release_rise_m: how far the object's centre rose from the end of the opening to the end
            of the retreat (m): about 0 when let go, the retreat's rise when carried off; NaN
            when the release did not run.
        release_move_m, release_turn_deg: how far the release moved the object's centre
            horizontally (m) and turned it (deg) from its pose when the hand began to open; NaN
            when the release did not run.
        release_backoff_m: how far the palm backed off before the hand opened again (m):
            ``HAND_DRIVES.release_backoff_m`` when a finger was stopped while opening, else 0.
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
    hit_neighbour: bool = False
    carried: bool = False
    slip_m: float = 0.0
    slip_deg: float = 0.0
    grasp_shift_m: float = 0.0
    grasp_shift_deg: float = 0.0
    release_ran: bool = False
    released: bool = False
    release_rise_m: float = float("nan")
    release_move_m: float = float("nan")
    release_turn_deg: float = float("nan")
    release_backoff_m: float = 0.0


def pregrasp_pose(T_world_palm: np.ndarray, standoff_m: float) -> np.ndarray:
    """The palm pose ``standoff_m`` back along the palm normal from ``T_world_palm`` (4, 4)."""
    T = np.array(T_world_palm, dtype=np.float64, copy=True)
    T[:3, 3] -= standoff_m * T[:3, 2]
    return T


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
    carry_heading: float = 0.0,
    carry_turn_sign: float = 1.0,
    neighbours: Sequence[tuple[Sequence[trimesh.Trimesh], np.ndarray]] = (),
) -> GraspTrial:
    """Run one grasp trial.

    Args:
        convex_pieces: the object's convex collision pieces in its object frame.
        T_world_obj: ``(4, 4)`` object pose resting on the table (top at ``config.table_height``).
        T_world_palm: ``(4, 4)`` palm pose of the grasp (where the approach ends).
        preshape: finger spread in [0, pi/2].
        config: physics and script.
        object_friction, object_density: per-trial overrides of the config's values.
        carry_heading: direction of the carry's horizontal move (rad, about world z).
        carry_turn_sign: +1 turns the hand counter-clockwise (seen from above) during the
            carry, -1 clockwise.
        neighbours: other objects on the table, ``(convex_pieces, T_world_obj)`` each (a trial in
            clutter); a hand link pressing on one before the carry fails the trial. They stand
            until the end of the lift and are taken away for the carry and the release (the
            arm's transfer and place are planned around the scene; the trial's straight carry
            is not).

    Returns:
        :class:`GraspTrial`.
    """
    t0 = time.perf_counter()
    c = config
    T_world_obj = _check_pose(T_world_obj, "T_world_obj")
    T_world_palm = _check_pose(T_world_palm, "T_world_palm")
    if not 0.0 <= float(preshape) <= np.pi / 2 + 1e-9:
        raise InputError("preshape", f"must be in [0, pi/2], got {preshape}")
    if carry_turn_sign not in (-1.0, 1.0):
        raise InputError("carry_turn_sign", f"must be +1 or -1, got {carry_turn_sign}")
    preshape = float(min(preshape, np.pi / 2))
    d = c.drives

    world = PhysxWorld(
        PhysxConfig(
            timestep=c.timestep,
            position_iterations=c.position_iterations,
            velocity_iterations=c.velocity_iterations,
            static_friction=d.link_friction,
            dynamic_friction=d.link_friction,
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
    neighbour_names = set()
    neighbour_bodies = []
    for i, (pieces, T_n) in enumerate(neighbours):
        name = f"neighbour_{i}"
        body = world.add_rigid(
            name,
            pieces,
            _check_pose(T_n, f"neighbours[{i}]"),
            density=c.object_density,
            friction=c.object_friction,
        )
        neighbour_names.add(name)
        neighbour_bodies.append(body)
    verts = np.concatenate([np.asarray(p.vertices) for p in convex_pieces])
    centre_obj = 0.5 * (verts.min(axis=0) + verts.max(axis=0))
    half_extent = 0.5 * float(np.max(verts.max(axis=0) - verts.min(axis=0)))

    # The chain's base: world-aligned at the pre-grasp palm position; its revolute joints hold
    # the palm's orientation.
    T_pre = pregrasp_pose(T_world_palm, c.approach_m)
    T_base = np.eye(4)
    T_base[:3, 3] = T_pre[:3, 3]
    angles0 = chain_angles(T_world_palm[:3, :3])
    robot = world.load_robot(write_floating_hand_urdf(c.hand), T_base, fix_root=True)
    hand_links = {n for n in robot.link_names if n.startswith("reflex_")}
    robot.set_drive(c.chain_stiffness, c.chain_damping, c.chain_force_limit, CHAIN_JOINTS)
    set_hand_drives(robot, d)
    q_chain = np.r_[0.0, 0.0, 0.0, angles0]
    robot.set_qpos(q_chain, CHAIN_JOINTS)
    robot.set_qpos([preshape, preshape], PRESHAPE_JOINTS)
    robot.set_targets([preshape, preshape], joint_names=PRESHAPE_JOINTS)
    robot.set_targets(q_chain, np.zeros(6), CHAIN_JOINTS)
    robot.set_qpos(np.full(3, d.proximal_open), PROXIMAL_JOINTS)
    robot.set_targets(np.full(3, d.proximal_open), joint_names=PROXIMAL_JOINTS)
    robot.set_targets(np.zeros(3), joint_names=DISTAL_JOINTS)

    dt = c.timestep

    def steps(seconds: float) -> int:
        return max(1, round(seconds / dt))

    def step() -> None:
        robot.compensate_gravity()
        world.step()

    def set_fingers(prox, dist, prox_d=0.0, dist_d=0.0) -> None:
        """Flex targets of every finger: scalars, or ``(3,)`` per finger."""
        robot.set_targets(np.broadcast_to(prox, 3), np.broadcast_to(prox_d, 3), PROXIMAL_JOINTS)
        robot.set_targets(np.broadcast_to(dist, 3), np.broadcast_to(dist_d, 3), DISTAL_JOINTS)

    def hand_touches(others: set[str], min_impulse: float) -> bool:
        for a, b, imp in world.contact_pairs():
            if imp >= min_impulse and (
                (a in others and b in hand_links) or (b in others and a in hand_links)
            ):
                return True
        return False

    result: dict = {
        "hit_neighbour": False,
        "carried": False,
        "slip_m": 0.0,
        "slip_deg": 0.0,
        "grasp_shift_m": 0.0,
        "grasp_shift_deg": 0.0,
        "release_ran": False,
        "released": False,
        "release_rise_m": float("nan"),
        "release_move_m": float("nan"),
        "release_turn_deg": float("nan"),
        "release_backoff_m": 0.0,
    }

    def finish(reason: str, push_m: float, hit: bool, rise: float, held: bool) -> GraspTrial:
        return GraspTrial(
            success=reason == "success",
            reason=reason,
            reason_code=REASONS.index(reason),
            rise_m=float(rise),
            push_m=float(push_m),
            pushed=push_m > c.push_limit_m,
            hit_table=hit,
            held=held,
            T_world_obj_final=world.body_pose(obj),
            sim_s=world.time,
            wall_s=time.perf_counter() - t0,
            **result,
        )

    # 0. the open hand must not overlap the object at the pre-grasp pose (PhysX would eject it)
    step()
    for ct in world.contacts():
        pair = {ct.name_a, ct.name_b}
        if "object" in pair and pair & hand_links and ct.separation < -1e-3:
            return finish("pregrasp_collision", 0.0, False, 0.0, False)

    # 1. settle
    for _ in range(steps(c.settle_s) - 1):
        step()
    T_settled = world.body_pose(obj)
    p0 = T_settled[:3, 3]
    T_palm_obj_grasp = np.linalg.inv(T_world_palm) @ T_settled
    if hand_touches({"object"}, c.table_impulse):
        return finish("pregrasp_collision", 0.0, False, 0.0, False)
    if np.linalg.norm(p0 - T_world_obj[:3, 3]) > c.settle_limit_m:
        return finish("unstable_object", 0.0, False, 0.0, False)

    hit = False
    push_m = 0.0

    def track_push() -> float:
        dp = world.body_pose(obj)[:3, 3] - p0
        return float(np.hypot(dp[0], dp[1]))

    def check_hits() -> bool:
        nonlocal hit
        hit = hit or hand_touches({"table"}, c.table_impulse)
        if neighbour_names and not result["hit_neighbour"]:
            result["hit_neighbour"] = hand_touches(neighbour_names, c.table_impulse)
        return hit or result["hit_neighbour"]

    def hit_reason() -> str:
        return "hit_table" if hit else "hit_neighbour"

    def move_line(
        origin: np.ndarray,
        direction: np.ndarray,
        length: float,
        watch: bool,
        q_base: np.ndarray | None = None,
    ) -> bool:
        """The palm along a straight line on the line profile (its orientation that of
        ``q_base``, the chain's targets, default the grasp's); False when it stopped early."""
        nonlocal push_m
        _, s, sd, _ = trapezoid_profile(length, c.carry.line_speed, c.carry.line_accel, dt)
        q = (q_chain if q_base is None else q_base).copy()
        qd = np.zeros(6)
        for i in range(1, len(s)):
            q[:3] = origin + s[i] * direction
            qd[:3] = sd[i] * direction
            robot.set_targets(q, qd, CHAIN_JOINTS)
            step()
            if watch and (i % c.contact_check_every == 0 or i == len(s) - 1):
                push_m = max(push_m, track_push())
                if c.early_exit and (check_hits() or push_m > c.push_limit_m):
                    return False
        q[:3] = origin + length * direction
        robot.set_targets(q, np.zeros(6), CHAIN_JOINTS)
        return True

    # 2. approach along the palm normal
    approach = T_world_palm[:3, 2]
    move_line(np.zeros(3), approach, c.approach_m, watch=True)
    p_grasp = c.approach_m * approach
    if c.early_exit and push_m > c.push_limit_m:
        return finish("pushed", push_m, hit, 0.0, False)
    if c.early_exit and (hit or result["hit_neighbour"]):
        return finish(hit_reason(), push_m, hit, 0.0, False)

    # 3. close with the hand's ramp, then squeeze (the executor's close, step for step)
    closed = (d.proximal_close, d.distal_close)
    n = steps(d.grip_s)
    for i in range(n):
        set_fingers(*grip_targets((i + 1) * dt, d))
        step()
        if (i + 1) % c.contact_check_every == 0:
            check_hits()
    set_fingers(*closed)
    if c.early_exit and (hit or result["hit_neighbour"]):
        return finish(hit_reason(), push_m, hit, 0.0, False)

    def held_now() -> bool:
        T = world.body_pose(obj)
        centre_world = T[:3, :3] @ centre_obj + T[:3, 3]
        palm = robot.link_pose(PALM_LINK)[:3, 3]
        return bool(np.linalg.norm(centre_world - palm) < half_extent + c.held_margin_m)

    # 4. lift straight up on the line profile
    up = np.array([0.0, 0.0, 1.0])
    move_line(p_grasp, up, c.lift_m, watch=False)
    for _ in range(2):  # the drives settle onto the last target
        step()
    check_hits()
    T_lift = world.body_pose(obj)
    rise = float(T_lift[2, 3] - p0[2])
    held = held_now()
    if push_m > c.push_limit_m:
        return finish("pushed", push_m, hit, rise, held)
    if hit or result["hit_neighbour"]:
        return finish(hit_reason(), push_m, hit, rise, held)
    if rise <= c.success_rise_m:
        if c.early_exit:
            return finish("not_lifted", push_m, hit, rise, held)
    elif not held and c.early_exit:
        return finish("dropped", push_m, hit, rise, held)
    T_palm_obj_lift = np.linalg.inv(robot.link_pose(PALM_LINK)) @ T_lift
    # The neighbours stand for the scene up to the lift: the arm's transfer and place are
    # planned around the scene, the trial's straight carry and its put-down are not (they would
    # carry the object into a neighbour or set it down on one), so they go without them.
    for k, body in enumerate(neighbour_bodies):
        T_away = np.eye(4)
        T_away[:3, 3] = (1000.0 + 10.0 * k, 0.0, -1000.0)
        world.set_body_pose(body, T_away)

    # 5. carry: a horizontal move with a turn about the vertical, at the carrying limits, stop
    lim = c.carry
    length, turn = c.carry_m, c.carry_turn * carry_turn_sign
    # one path parameter for both (a straight path in (distance, yaw)): the fastest profile
    # within the linear and the angular limits
    speed = min(lim.speed / length, lim.angular_speed / abs(turn)) if turn else lim.speed / length
    accel = min(lim.accel / length, lim.angular_accel / abs(turn)) if turn else lim.accel / length
    _, u, ud, _ = trapezoid_profile(1.0, speed, accel, dt)
    heading = np.array([math.cos(carry_heading), math.sin(carry_heading), 0.0])
    p_lifted = p_grasp + c.lift_m * up
    q = q_chain.copy()
    qd = np.zeros(6)
    for i in range(1, len(u)):
        q[:3] = p_lifted + u[i] * length * heading
        q[3] = angles0[0] + u[i] * turn
        qd[:3] = ud[i] * length * heading
        qd[3] = ud[i] * turn
        robot.set_targets(q, qd, CHAIN_JOINTS)
        step()
    robot.set_targets(q, np.zeros(6), CHAIN_JOINTS)
    for _ in range(steps(c.carry_hold_s)):
        step()
    result["carried"] = True

    T_end = world.body_pose(obj)
    T_palm_obj_end = np.linalg.inv(robot.link_pose(PALM_LINK)) @ T_end
    result["slip_m"], result["slip_deg"] = in_hand_change(
        T_palm_obj_lift, T_palm_obj_end, centre_obj
    )
    result["grasp_shift_m"], result["grasp_shift_deg"] = in_hand_change(
        T_palm_obj_grasp, T_palm_obj_end, centre_obj
    )
    held_end = held_now()
    if rise <= c.success_rise_m:
        reason = "not_lifted"
    elif not held:
        reason = "dropped"
    elif not held_end:
        reason = "dropped_in_carry"
    elif result["slip_m"] > c.slip_tol_m or result["slip_deg"] > c.slip_tol_deg:
        reason = "slipped"
    elif (
        result["grasp_shift_m"] > c.grasp_shift_tol_m
        or result["grasp_shift_deg"] > c.grasp_shift_tol_deg
    ):
        reason = "shifted"
    else:
        reason = "success"
    if reason == "success" and c.release:
        # 6. release: down by the lift (to release_height_m above the pick), open from the
        # fingers' measured flex, retreat along the approach axis, settle
        p_carried = p_lifted + length * heading
        down = c.lift_m - c.release_height_m
        move_line(p_carried, -up, down, watch=False, q_base=q)
        q[:3] = p_carried - down * up
        qpos = robot.qpos()
        prox_i = [robot.joint_names.index(j) for j in PROXIMAL_JOINTS]
        dist_i = [robot.joint_names.index(j) for j in DISTAL_JOINTS]
        ramp_from = release_start(qpos[prox_i], qpos[dist_i])
        T_put = world.body_pose(obj)  # where the hand put it down, before it opens
        # to the release's open hand (spread), as the executor opens it
        opened = (d.proximal_release, 0.0)
        make_room_to_open(robot, d.proximal_release)

        def open_from(start: tuple) -> None:
            """The opening ramp from the fingers' flex ``start`` to the release's open hand."""
            for i in range(steps(d.open_s)):
                set_fingers(*finger_targets((i + 1) * dt, start, opened, d.open_s))
                step()
            set_fingers(*opened)

        open_from(ramp_from)
        set_open_stop(robot, d.proximal_release)

        def centre(T: np.ndarray) -> np.ndarray:
            return T[:3, :3] @ centre_obj + T[:3, 3]

        z_open = float(centre(world.body_pose(obj))[2])
        back = -robot.link_pose(PALM_LINK)[:3, 2]  # the approach axis, reversed
        # The retreat in two lines, as the motion's: the back-off, then the rest. A finger the
        # object stopped: every finger is held where it is during the back-off, and the hand
        # opens again at its end (the executor's release).
        qpos = robot.qpos()
        blocked = bool(d.blocked(qpos[prox_i], d.proximal_release))
        backoff = min(d.release_backoff_m, c.approach_m)
        if blocked:
            set_fingers(*release_start(qpos[prox_i], qpos[dist_i]))
        move_line(q[:3].copy(), back, backoff, watch=False, q_base=q)
        q[:3] = q[:3] + backoff * back
        if blocked:
            qpos = robot.qpos()
            open_from(release_start(qpos[prox_i], qpos[dist_i]))
        result["release_backoff_m"] = backoff if blocked else 0.0
        move_line(q[:3].copy(), back, c.approach_m - backoff, watch=False, q_base=q)
        for _ in range(steps(c.release_settle_s)):
            step()
        T_left = world.body_pose(obj)
        rise_release = float(centre(T_left)[2]) - z_open
        move = centre(T_left) - centre(T_put)
        _, turn = in_hand_change(T_put, T_left, centre_obj)  # world poses: the turn in the world
        result["release_ran"] = True
        result["release_rise_m"] = rise_release
        result["release_move_m"] = float(np.hypot(move[0], move[1]))
        result["release_turn_deg"] = turn
        result["released"] = rise_release <= c.release_height_tol_m
        if not result["released"]:
            reason = "not_released"
        elif (
            result["release_move_m"] > c.release_move_tol_m
            or result["release_turn_deg"] > c.release_turn_tol_deg
        ):
            reason = "knocked"
        held_end = held_now()
    return finish(reason, push_m, hit, rise, held_end)
