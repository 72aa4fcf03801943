"""Clutter for the grasp trials: neighbour objects around a view's object that hide part of its
cloud from the camera and can block the hand.

A cluttered view (:attr:`app.sim.grasp_dataset.DatasetConfig.clutter`) places 1-3 other library
objects around the settled object, each a free gap away from its footprint, settles them with it,
renders the object's cloud with the neighbours in front of the camera (their pixels hide it, as in
a captured scene) and keeps only grasp candidates whose open hand clears the neighbours' perceived
points along the whole approach, as the planner's collision constraint would (it sees the same
points). A trial then runs with the neighbours on the table: a hand link pressing on one before the
carry fails it (``hit_neighbour``), so what the camera did not see of them still counts.

* :func:`place_neighbours`: neighbour poses around a footprint, a sampled gap away.
* :func:`settle_together`: the object and its neighbours settled on the trial's table.
* :func:`clear_of_points`: which candidates' open hand stays clear of given points.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from app.errors import InputError

__all__ = [
    "ClutterConfig",
    "Neighbour",
    "clear_of_points",
    "footprint",
    "place_neighbours",
    "settle_together",
]


@dataclass(frozen=True)
class ClutterConfig:
    """How often and how a view is cluttered (m).

    Attributes:
        share: probability that a view has neighbours (0: never, the views of the datasets made
            before clutter).
        neighbours: least and most neighbours of a cluttered view.
        gap_m: range of the free gap between the object's footprint and a neighbour's (the
            benchmark's scenes keep at least 8 cm around the pick; the trials go closer).
        neighbour_gap_m: least gap between two neighbours' footprint circles.
        clearance_m: a candidate whose open hand comes this close to a neighbour's perceived
            point anywhere on the approach is not tried (the planner would not plan it).
        approach_samples: palm poses checked along the approach (pre-grasp to grasp).
        candidate_factor: candidates sampled per wanted trial before the clearance filter.
    """

    share: float = 0.0
    neighbours: tuple[int, int] = (1, 3)
    gap_m: tuple[float, float] = (0.02, 0.12)
    neighbour_gap_m: float = 0.01
    clearance_m: float = 0.005
    approach_samples: int = 5
    candidate_factor: int = 4

    def __post_init__(self) -> None:
        if not 0.0 <= self.share <= 1.0:
            raise InputError("clutter.share", f"must be within [0, 1], got {self.share}")
        lo, hi = self.neighbours
        if not 1 <= lo <= hi <= 6:
            raise InputError("clutter.neighbours", f"need 1 <= least <= most <= 6, got {lo}, {hi}")
        if not 0.0 <= self.gap_m[0] <= self.gap_m[1]:
            raise InputError("clutter.gap_m", f"need 0 <= least <= most, got {self.gap_m}")
        if self.clearance_m < 0:
            raise InputError("clutter.clearance_m", f"must be >= 0, got {self.clearance_m}")
        if self.approach_samples < 2 or self.candidate_factor < 1:
            raise InputError("clutter", "approach_samples must be >= 2 and candidate_factor >= 1")


@dataclass
class Neighbour:
    """One neighbour object of a cluttered view.

    Attributes:
        name: its library preset.
        model: the built object (:class:`app.objects.library.ObjectModel`).
        T_world_obj: ``(4, 4)`` its pose (settled once :func:`settle_together` ran).
        friction: (static, dynamic).
    """

    name: str
    model: object
    T_world_obj: np.ndarray
    friction: tuple[float, float]


def footprint(visual_world) -> np.ndarray:
    """The ``(N, 2)`` world xy of a posed mesh's vertices (its footprint's support points)."""
    return np.asarray(visual_world.vertices, dtype=np.float64)[:, :2]


def _support(points_xy: np.ndarray, u: np.ndarray) -> float:
    return float((points_xy @ u).max())


def place_neighbours(
    pick_xy: np.ndarray,
    candidates: Sequence[tuple[str, object, np.ndarray, tuple[float, float]]],
    rng: np.random.Generator,
    config: ClutterConfig,
) -> list[Neighbour]:
    """Poses for neighbours around an object's footprint.

    Each candidate ``(name, model, T_rest_yawed, friction)`` (its rest pose turned by its yaw,
    at the origin of the table plane) is put in a random direction ``u`` from the object's
    footprint centre, so far that the two footprints' projections on ``u`` are a gap drawn from
    ``config.gap_m`` apart (so the footprints are at least that far apart). A candidate whose
    footprint circle comes closer than ``config.neighbour_gap_m`` to a placed neighbour's is
    tried in another direction, up to 12 times, then left out.

    Args:
        pick_xy: ``(N, 2)`` the object's footprint points (:func:`footprint`).
    Returns:
        The placed neighbours (poses not yet settled).
    """
    pick_xy = np.asarray(pick_xy, dtype=np.float64)
    centre = 0.5 * (pick_xy.min(axis=0) + pick_xy.max(axis=0))
    placed: list[tuple[np.ndarray, float]] = []  # (centre xy, footprint radius)
    out: list[Neighbour] = []
    for name, model, T_rest, friction in candidates:
        verts = np.asarray(model.visual.vertices, dtype=np.float64) @ T_rest[:3, :3].T
        local = verts[:, :2] + T_rest[:2, 3]
        box_mid = 0.5 * (local.min(axis=0) + local.max(axis=0))
        radius = float(np.linalg.norm(local - box_mid, axis=1).max())
        for _ in range(12):
            phi = rng.uniform(0.0, 2.0 * math.pi)
            u = np.array([math.cos(phi), math.sin(phi)])
            gap = rng.uniform(*config.gap_m)
            d = _support(pick_xy - centre, u) + _support(local, -u) + gap
            xy = centre + d * u
            mid = xy + box_mid
            if all(
                np.linalg.norm(mid - c) >= radius + r + config.neighbour_gap_m for c, r in placed
            ):
                T = np.array(T_rest, dtype=np.float64, copy=True)
                T[:2, 3] += xy
                placed.append((mid, radius))
                out.append(Neighbour(name, model, T, friction))
                break
    return out


def settle_together(
    pick: tuple[Sequence, np.ndarray, float, tuple[float, float]],
    neighbours: Sequence[Neighbour],
    seconds: float,
    trial,
) -> tuple[np.ndarray, list[np.ndarray]]:
    """Settle the object ``(convex_pieces, T_world_obj, density, friction)`` and its neighbours
    together on the trial's table (:class:`app.sim.grasp_trials.TrialConfig`).

    Returns:
        The object's ``(4, 4)`` pose and each neighbour's, settled.
    """
    from app.sim.physx import PhysxConfig, PhysxWorld

    world = PhysxWorld(
        PhysxConfig(
            timestep=trial.timestep,
            position_iterations=trial.position_iterations,
            velocity_iterations=trial.velocity_iterations,
        )
    )
    pieces, T_pick, density, friction = pick
    T_table = np.eye(4)
    T_table[2, 3] = trial.table_height - trial.table_half_size[2]
    T_table[:2, 3] = T_pick[:2, 3]
    world.add_static_box("table", trial.table_half_size, T_table, friction=trial.table_friction)
    body = world.add_rigid("object", pieces, T_pick, density=density, friction=friction)
    others = [
        world.add_rigid(
            f"neighbour_{i}",
            n.model.collision,
            n.T_world_obj,
            density=n.model.density,
            friction=n.friction,
        )
        for i, n in enumerate(neighbours)
    ]
    world.step(max(1, round(seconds / trial.timestep)))
    return world.body_pose(body), [world.body_pose(b) for b in others]


def clear_of_points(
    T_world_palm: np.ndarray,
    preshape: np.ndarray,
    open_flex: Sequence[float],
    points_world: np.ndarray,
    approach_m: float,
    config: ClutterConfig,
) -> np.ndarray:
    """Which candidates' open hand stays clear of ``points_world`` along the approach.

    The hand is the planner's gripper geometry (:func:`app.planning.arm.hand_points_palm`, each
    candidate's preshape and open flex, the distal joints straight), at ``config.
    approach_samples`` palm poses from ``approach_m`` back along the palm normal to the grasp
    pose; a candidate is clear when no hand point comes within ``config.clearance_m`` of a
    point.

    Args:
        T_world_palm: ``(B, 4, 4)``; preshape: ``(B,)``; open_flex: ``B`` proximal flexes (rad).
        points_world: ``(N, 3)`` the neighbours' perceived points (N may be 0: all clear).
    Returns:
        ``(B,)`` bool.
    """
    import torch
    from scipy.spatial import cKDTree

    from app.planning.arm import hand_points_palm

    T = np.asarray(T_world_palm, dtype=np.float64)
    B = len(T)
    pts = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
    if B == 0 or len(pts) == 0:
        return np.ones(B, dtype=bool)
    tree = cKDTree(pts)
    clear = np.ones(B, dtype=bool)
    back = np.linspace(approach_m, 0.0, config.approach_samples)
    for b in range(B):
        hand = hand_points_palm(
            torch.tensor([float(preshape[b])], dtype=torch.float64),
            proximal=float(open_flex[b]),
            distal=0.0,
        )[0].numpy()
        world = hand @ T[b, :3, :3].T + T[b, :3, 3]
        swept = (world[None] - back[:, None, None] * T[b, :3, 2]).reshape(-1, 3)
        d, _ = tree.query(swept, k=1, distance_upper_bound=config.clearance_m)
        clear[b] = bool(np.all(np.isinf(d)))
    return clear
