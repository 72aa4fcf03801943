"""Fast batched kinematics for the solver: arm FK, palm Jacobian, arm spheres, hand points, IK.

:class:`app.planning.kinematics.RobotKinematics` (pytorch-kinematics) is the reference model, the
one that agrees with SAPIEN; this module re-expresses the same :mod:`app.robot.model` joint specs
as a handful of batched matrix products, which is an order of magnitude faster for the small
batches of the optimiser (tests check both agree to 1e-9).

Shapes: ``q (B, 7)``; transforms ``(B, 4, 4)``; ``T_world_palm`` is the ``reflex_palm`` tool
frame in the world (robot base) frame.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import torch

from app.robot import model as m

__all__ = [
    "ArmKinematics",
    "IKConfig",
    "IKResult",
    "hand_points_palm",
    "open_flex_for",
    "pose_error",
    "solve_ik",
    "straight_finger_depth",
    "with_unseen_side",
]


def _t(x, dtype=torch.float64) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x, dtype=np.float64), dtype=dtype)


def _rot_z(q: torch.Tensor) -> torch.Tensor:
    """``(..., 4, 4)`` rotation about z by ``q (...)``."""
    c, s = torch.cos(q), torch.sin(q)
    o, z = torch.ones_like(q), torch.zeros_like(q)
    return torch.stack(
        [
            torch.stack([c, -s, z, z], -1),
            torch.stack([s, c, z, z], -1),
            torch.stack([z, z, o, z], -1),
            torch.stack([z, z, z, o], -1),
        ],
        -2,
    )


def _rot_axis(axis: np.ndarray, q: torch.Tensor) -> torch.Tensor:
    """``(..., 4, 4)`` rotation about a unit ``axis (3,)`` by ``q (...)`` (Rodrigues)."""
    k = _t(axis, q.dtype)
    K = torch.zeros(3, 3, dtype=q.dtype)
    K[0, 1], K[0, 2], K[1, 0], K[1, 2], K[2, 0], K[2, 1] = -k[2], k[1], k[2], -k[0], -k[1], k[0]
    s, c = torch.sin(q)[..., None, None], torch.cos(q)[..., None, None]
    R = torch.eye(3, dtype=q.dtype) + s * K + (1 - c) * (K @ K)
    T = torch.zeros(*q.shape, 4, 4, dtype=q.dtype)
    T[..., :3, :3] = R
    T[..., 3, 3] = 1.0
    return T


class _ChainFrames(torch.autograd.Function):
    """Every frame of the serial chain and the sphere centres on it in one call, with a
    closed-form backward.

    Forward: ``q (B, 7)`` -> ``frames (B, 9, 4, 4)`` (the base, links 1..7, the palm), each
    joint's local transform ``O_i Rz(q_i) = cos(q_i) P_i + sin(q_i) Q_i + R_i`` for all seven at
    once, then the product down the chain; and ``centres (B, S, 3)`` of the points ``local (S,
    4)`` (homogeneous, in the frame of their link, ``onehot (S, 9)``). Backward: joint ``j``
    turns every frame ``k >= j`` by the world twist ``Xi_j = T_j K T_j^-1`` (``K`` the
    generator of a turn about z), so ``dT_k / dq_j = Xi_j T_k`` and, for the incoming gradient
    ``G_k = dL / dT_k``, ``dL / dq_j = <Xi_j, sum_{k >= j} M_k>`` with ``M_k = G_k T_k^T``
    (a point ``c = T_k l`` with gradient ``g`` adds ``g c^T``); with ``Xi_j = [[skew(z_j), p_j
    x z_j], [0, 0]]`` (``z_j``, ``p_j`` the axis and origin of frame ``j``) that is ``z_j .
    vee(A - A^T) + (p_j x z_j) . a`` for the suffix sum's rotation block ``A`` and translation
    column ``a``: a handful of batched ops instead of the backward of every product."""

    @staticmethod
    def forward(ctx, q, P, Q, R, T7_palm, onehot, local, link):  # type: ignore[override]
        ctx.set_materialize_grads(False)
        c, s = torch.cos(q)[..., None, None], torch.sin(q)[..., None, None]
        local_T = c * P + s * Q + R  # (B, 7, 4, 4)
        frames = [torch.eye(4, dtype=q.dtype).expand(q.shape[0], 4, 4), local_T[:, 0]]
        T = local_T[:, 0]
        for i in range(1, 7):
            T = T @ local_T[:, i]
            frames.append(T)
        frames.append(T @ T7_palm)
        out = torch.stack(frames, 1)
        if link.numel():
            centres = (out[:, link, :3, :] @ local[:, :, None])[..., 0]  # (B, S, 3)
        else:
            centres = out.new_zeros(q.shape[0], 0, 3)
        ctx.save_for_backward(out, centres, onehot)
        return out, centres

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, G, G_centres):  # type: ignore[override]
        frames, centres, onehot = ctx.saved_tensors
        B = frames.shape[0]
        if G is None:
            M = frames.new_zeros(B, 9, 4, 4)
        else:
            M = G @ frames.transpose(-1, -2)  # (B, 9, 4, 4): G_k T_k^T
        if G_centres is not None:
            c_h = torch.cat([centres, centres.new_ones(B, centres.shape[1], 1)], 2)
            outer = (G_centres[..., :, None] * c_h[..., None, :]).reshape(B, -1, 12)
            M = M.clone() if G is None else M
            M[:, :, :3, :] += (onehot.T @ outer).view(B, 9, 3, 4)
        S = torch.flip(torch.cumsum(torch.flip(M[:, 1:], (1,)), 1), (1,))[:, :7]
        z, p = frames[:, 1:8, :3, 2], frames[:, 1:8, :3, 3]
        A, a = S[..., :3, :3], S[..., :3, 3]
        w = torch.stack(
            [A[..., 2, 1] - A[..., 1, 2], A[..., 0, 2] - A[..., 2, 0], A[..., 1, 0] - A[..., 0, 1]],
            -1,
        )
        dq = (z * w).sum(-1) + (torch.linalg.cross(p, z, dim=-1) * a).sum(-1)
        return dq, None, None, None, None, None, None, None


@dataclass(frozen=True)
class SphereSet:
    """Constants of :meth:`ArmKinematics.frames_and_spheres` for a subset of the spheres
    (``indices (K,)`` into :attr:`ArmKinematics.sphere_radii`): the chain's ``(P, Q, R,
    T7_palm)``, each sphere's link ``onehot (K, 9)`` and index ``link (K,)``, its centre
    ``local (K, 4)`` (homogeneous, in its link's frame)."""

    indices: torch.Tensor
    chain: tuple[torch.Tensor, ...]
    onehot: torch.Tensor
    local: torch.Tensor
    link: torch.Tensor


class ArmKinematics:
    """Batched FK of the iiwa chain and the rigidly mounted palm, its Jacobian and arm spheres.

    Attributes:
        q_min, q_max: ``(7,)`` joint limits (rad).
        sphere_radii: ``(S,)`` radii of the arm + palm sphere model (fingers excluded: they are
            covered by :func:`hand_points_palm`).
        sphere_links: ``S`` link names.
    """

    def __init__(self, dtype: torch.dtype = torch.float64) -> None:
        self.dtype = dtype
        self._origins = torch.stack([_t(j.origin_matrix(), dtype) for j in m.ARM_JOINTS])
        self._T7_palm = _t(m.T_LINK7_PALM, dtype)
        # O_i Rz(q) = cos(q) O_i Cz + sin(q) O_i Sz + O_i Ez (Cz, Sz, Ez: the parts of Rz).
        Cz, Sz, Ez = (torch.zeros(4, 4, dtype=dtype) for _ in range(3))
        Cz[0, 0] = Cz[1, 1] = 1.0
        Sz[0, 1], Sz[1, 0] = -1.0, 1.0
        Ez[2, 2] = Ez[3, 3] = 1.0
        self._chain_P = self._origins @ Cz
        self._chain_Q = self._origins @ Sz
        self._chain_R = self._origins @ Ez
        self.q_min = _t(m.ARM_Q_MIN, dtype)
        self.q_max = _t(m.ARM_Q_MAX, dtype)
        from app.robot.spheres import link_spheres

        spheres = link_spheres(hand=True)
        rigid_hand = {m.HAND_BASE_LINK, m.PALM_LINK}
        # Frames of the rigid hand links in link 7.
        T7 = {"lbr_iiwa_link_7": np.eye(4)}
        for j in m.HAND_JOINTS:
            if j.fixed and j.parent in T7:
                T7[j.child] = T7[j.parent] @ j.origin_matrix()
        link_index, centres, radii, names = [], [], [], []
        for link, arr in spheres.items():
            if link in m.ARM_LINK_NAMES:
                idx = m.ARM_LINK_NAMES.index(link)  # 0 = base
                local = arr[:, :3]
            elif link in rigid_hand:
                idx = 7
                local = (T7[link][:3, :3] @ arr[:, :3].T).T + T7[link][:3, 3]
            else:
                continue
            link_index += [idx] * len(arr)
            centres.append(local)
            radii.append(arr[:, 3])
            names += [link] * len(arr)
        self._sphere_link = torch.tensor(link_index, dtype=torch.long)
        self._sphere_local = _t(np.vstack(centres), dtype)
        self.sphere_radii = _t(np.concatenate(radii), dtype)
        self.sphere_links: tuple[str, ...] = tuple(names)

    def sphere_set(self, spheres: torch.Tensor, dtype: torch.dtype | None = None) -> SphereSet:
        """The constants of :meth:`frames_and_spheres` for the spheres ``spheres (K,)``
        (indices into :attr:`sphere_radii`), built once by the caller."""
        dt = dtype or self.dtype
        spheres = torch.as_tensor(spheres, dtype=torch.long)
        link = self._sphere_link[spheres]
        local = self._sphere_local[spheres].to(dt)
        return SphereSet(
            indices=spheres,
            chain=(
                *(t.to(dt) for t in (self._chain_P, self._chain_Q, self._chain_R)),
                self._T7_palm.to(dt),
            ),
            onehot=torch.nn.functional.one_hot(link, 9).to(dt),
            local=torch.cat([local, torch.ones(local.shape[0], 1, dtype=dt)], 1),
            link=link,
        )

    def frames_and_spheres(
        self, q: torch.Tensor, spheres: SphereSet
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(frames (B, 9, 4, 4), centres (B, K, 3))``: :meth:`link_frames` and the world
        centres of the spheres of ``spheres`` (:meth:`sphere_set`) in one call with one
        closed-form backward (:class:`_ChainFrames`); the centres agree with
        ``spheres_from_frames(link_frames(q))[:, indices]``."""
        return _ChainFrames.apply(q, *spheres.chain, spheres.onehot, spheres.local, spheres.link)

    def link_frames(self, q: torch.Tensor) -> torch.Tensor:
        """``(B, 9, 4, 4)``: link_0 (identity), link_1 .. link_7, then the palm: the plain
        product of the joints' transforms (autograd through every product). The IK, the motion
        and the planner's start generation use it; the solver's evaluations use
        :meth:`frames_and_spheres`, which tests check against it (values and gradients)."""
        B = q.shape[0]
        T = torch.eye(4, dtype=q.dtype).expand(B, 4, 4)
        frames = [T]
        Rz = _rot_z(q)  # (B, 7, 4, 4)
        for i in range(7):
            T = T @ self._origins[i].to(q.dtype) @ Rz[:, i]
            frames.append(T)
        frames.append(T @ self._T7_palm.to(q.dtype))
        return torch.stack(frames, 1)

    #: Frame indices (in :meth:`link_frames`) of the shoulder centre (joint 2, where axes 1-3
    #: meet) and the wrist centre (joint 6, where axes 5-7 meet).
    SHOULDER, WRIST = 2, 6

    def wrist_reach(self, limit_fraction: float) -> tuple[float, float]:
        """``(r_min, r_max)``: the range of the shoulder-to-wrist-centre distance. It depends on
        the elbow (joint 4) alone, ``r^2 = a^2 + b^2 + 2 a b cos(q4)``: ``r_max`` with the arm
        straight, ``r_min`` with the elbow at ``limit_fraction`` of its limit. A wrist centre
        outside the range has no IK solution, whatever the orientation."""
        F = self.link_frames(torch.zeros(1, 7, dtype=self.dtype))[0]
        a = float(torch.linalg.norm(F[4, :3, 3] - F[self.SHOULDER, :3, 3]))
        b = float(torch.linalg.norm(F[self.WRIST, :3, 3] - F[4, :3, 3]))
        q4 = limit_fraction * float(max(abs(self.q_min[3]), abs(self.q_max[3])))
        return float(np.sqrt(a * a + b * b + 2 * a * b * np.cos(q4))), a + b

    def fk_palm(self, q: torch.Tensor) -> torch.Tensor:
        """``T_world_palm (B, 4, 4)`` for ``q (B, 7)``."""
        return self.link_frames(q)[:, -1]

    def jacobian_palm(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(T_world_palm (B, 4, 4), J (B, 6, 7))``: the geometric Jacobian of the palm origin
        in the world frame, rows ``[v (3); omega (3)]``."""
        F = self.link_frames(q)
        p = F[:, -1, :3, 3]
        z = F[:, 1:8, :3, 2]  # joint i rotates about z of link i's frame
        o = F[:, 1:8, :3, 3]
        Jv = torch.cross(z, p[:, None, :] - o, dim=-1)
        J = torch.cat([Jv, z], dim=-1).transpose(1, 2)
        return F[:, -1], J

    def spheres(self, q: torch.Tensor) -> torch.Tensor:
        """``(B, S, 3)`` world centres of the arm + palm spheres (radii ``sphere_radii``)."""
        return self.spheres_from_frames(self.link_frames(q))

    def spheres_from_frames(self, frames: torch.Tensor) -> torch.Tensor:
        """:meth:`spheres` from :meth:`link_frames` output ``(B, 9, 4, 4)``."""
        F = frames[:, self._sphere_link]  # (B, S, 4, 4)
        local = self._sphere_local.to(frames.dtype)
        return (F[..., :3, :3] @ local[None, :, :, None])[..., 0] + F[..., :3, 3]


@functools.lru_cache(maxsize=8)
def _hand_constants(dtype: torch.dtype, points_per_link: int, palm_grid: int) -> dict:
    """Constant parts of :func:`hand_points_palm` (joint origins, link sample points)."""
    h = m.HAND
    joints = {j.name: j for j in m.HAND_JOINTS}
    T_base_palm = _t(joints["reflex_palm_joint"].origin_matrix(), dtype)
    sx, sy, sz = h.palm_size
    g = torch.linspace(-0.5, 0.5, palm_grid, dtype=dtype)
    gx, gy = torch.meshgrid(g * sx, g * sy, indexing="ij")
    face = torch.stack([gx.reshape(-1), gy.reshape(-1)], -1)
    palm = torch.cat(
        [torch.cat([face, torch.full((face.shape[0], 1), z, dtype=dtype)], 1) for z in (0.0, -sz)],
        0,
    )
    t = torch.linspace(0.0, 1.0, points_per_link, dtype=dtype)
    offsets = [(0.0, 0.0), (h.finger_thickness / 2, 0.0), (-h.finger_thickness / 2, 0.0)]
    offsets += [(0.0, h.finger_width / 2), (0.0, -h.finger_width / 2)]

    def link_points(length: float) -> torch.Tensor:
        rows = [
            torch.stack(
                [torch.full_like(t, ox), torch.full_like(t, oy), t * length, torch.ones_like(t)], -1
            )
            for ox, oy in offsets
        ]
        return torch.cat(rows, 0)  # (K, 4) homogeneous in the link frame

    fingers = []
    for i in (1, 2, 3):
        swivel = joints.get(f"reflex_preshape_{i}")
        fingers.append(
            {
                "swivel_origin": None if swivel is None else _t(swivel.origin_matrix(), dtype),
                "swivel_axis": None if swivel is None else np.asarray(swivel.axis),
                "flex_origin": _t(joints[f"reflex_proximal_{i}"].origin_matrix(), dtype),
                "flex_axis": np.asarray(joints[f"reflex_proximal_{i}"].axis),
                "distal_origin": _t(joints[f"reflex_distal_{i}"].origin_matrix(), dtype),
                "distal_axis": np.asarray(joints[f"reflex_distal_{i}"].axis),
            }
        )
    return {
        "T_palm_base": torch.linalg.inv(T_base_palm),
        "palm": palm,
        "proximal": link_points(h.proximal_length),
        "distal": link_points(h.distal_length),
        "fingers": fingers,
    }


@functools.lru_cache(maxsize=16)
def _hand_affine(
    dtype: torch.dtype, proximal: float, distal: float, points_per_link: int, palm_grid: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(A, S, C)``, each ``(P, 3)``: the hand points in the palm frame are
    ``A + sin(s) S + (1 - cos(s)) C`` for a preshape ``s`` (the swivel is a rotation about a fixed
    axis, Rodrigues' formula; everything after it is constant for a fixed flex)."""
    k = _hand_constants(torch.float64, points_per_link, palm_grid)
    one = torch.ones(1, dtype=torch.float64)
    R_prox = _rot_axis(k["fingers"][0]["flex_axis"], one * proximal)[0]
    R_dist = _rot_axis(k["fingers"][0]["distal_axis"], one * distal)[0]
    T_pb = k["T_palm_base"]
    A, S, C = [k["palm"]], [torch.zeros_like(k["palm"])], [torch.zeros_like(k["palm"])]
    for f in k["fingers"]:
        T_prox = f["flex_origin"] @ R_prox
        T_dist = T_prox @ f["distal_origin"] @ R_dist
        Y = torch.cat([T_prox @ k["proximal"].T, T_dist @ k["distal"].T], 1)  # (4, K)
        if f["swivel_origin"] is None:
            A.append((T_pb @ Y)[:3].T)
            S.append(torch.zeros(Y.shape[1], 3, dtype=torch.float64))
            C.append(torch.zeros(Y.shape[1], 3, dtype=torch.float64))
            continue
        ax = torch.as_tensor(np.asarray(f["swivel_axis"], dtype=np.float64))
        K = torch.zeros(4, 4, dtype=torch.float64)
        K[0, 1], K[0, 2], K[1, 0], K[1, 2], K[2, 0], K[2, 1] = (
            -ax[2],
            ax[1],
            ax[2],
            -ax[0],
            -ax[1],
            ax[0],
        )
        M = T_pb @ f["swivel_origin"]
        A.append((M @ Y)[:3].T)
        S.append((M @ K @ Y)[:3].T)
        C.append((M @ K @ K @ Y)[:3].T)
    return tuple(torch.cat(v, 0).to(dtype) for v in (A, S, C))


def hand_points_palm(
    preshape: torch.Tensor,
    proximal: float = 0.35,
    distal: float = 0.35,
    points_per_link: int = 6,
    palm_grid: int = 5,
) -> torch.Tensor:
    """Surface points of the Reflex hand in the palm frame, the gripper geometry ``R_G`` of
    Eq. (4e), differentiable in the preshape.

    Args:
        preshape: ``(B,)`` finger spread (rad).
        proximal, distal: flex of every finger (rad); the default is a loosely closed hand.
        points_per_link: points along each finger link (on its two closing faces and sides).
        palm_grid: points per side of the palm's contact face and back.
    Returns:
        ``(B, P, 3)`` points in the palm frame.
    """
    A, S, C = _hand_affine(
        preshape.dtype, float(proximal), float(distal), int(points_per_link), int(palm_grid)
    )
    sin = torch.sin(preshape)[:, None, None]
    vers = (1.0 - torch.cos(preshape))[:, None, None]
    return A + sin * S + vers * C


#: How deep (m) the grasped object's perceived points must reach into a straight open finger's
#: cross-section for the grasp to open spread (:func:`open_flex_for`). Measured on the
#: benchmark's executed grasps, straight against spread (``scripts/open_hand_depth.py``; README,
#: "The open hand"): up to 2 mm the two hands place alike, from 2 mm on the straight one fails
#: most grasps and the spread one holds them.
OPEN_SPREAD_DEPTH_M = 0.002

#: How far beyond its observed points the open-hand choice takes the grasped object to reach
#: (m, along the camera rays; :func:`with_unseen_side`). The camera sees an object's near side:
#: the far rim of a mug seen from the front is perceived up to 5 mm short of the true rim
#: (README, "The open hand"), and a straight finger chosen on the perceived points lands on it.
OPEN_UNSEEN_DEPTH_M = 0.01


def straight_finger_depth(points_palm: torch.Tensor, preshape: torch.Tensor) -> torch.Tensor:
    """How deep the object reaches into a straight open finger (every flex 0).

    A straight finger stands along the palm normal over its flex axis (fingers 1 and 2 at
    ``(finger_x, +-swivel_separation / 2)``, turned by the preshape about it; the thumb at
    ``(-finger_x, 0)``), its cross-section ``finger_thickness`` along its closing direction and
    ``finger_width`` across it; the approach moves the hand along the palm normal, so the finger
    passes through every point of its column, from the palm up to its tip.

    Args:
        points_palm: ``(B, N, 3)`` the grasped object's perceived points in each grasp's palm
            frame.
        preshape: ``(B,)`` each grasp's finger spread (rad).
    Returns:
        ``(B,)`` metres: the largest depth of a point inside a finger's cross-section within its
        column (the smaller of its two distances to the section's edges), negative: the
        clearance of the nearest point (``-inf`` without any point at the fingers' height).
    """
    h = m.HAND
    sections, column = _straight_finger_sections(points_palm, preshape)
    depth = torch.stack(
        [
            torch.minimum(0.5 * h.finger_thickness - along, 0.5 * h.finger_width - across)
            for along, across in sections
        ]
    ).amax(0)
    return depth.masked_fill(~column, -torch.inf).amax(dim=1)


def _straight_finger_sections(
    points_palm: torch.Tensor, preshape: torch.Tensor
) -> tuple[list[tuple[torch.Tensor, torch.Tensor]], torch.Tensor]:
    """Where each point lies against the straight open fingers' cross-sections: per finger
    (1, 2, the thumb) its ``(B, N)`` distances from the finger's axis along its closing
    direction and across it (absolute), and ``(B, N)`` bool, the point within the fingers'
    height (the column from the palm to the tips)."""
    h = m.HAND
    y0 = h.swivel_separation / 2
    c, s = torch.cos(preshape)[:, None], torch.sin(preshape)[:, None]
    x, y, z = points_palm.unbind(-1)  # (B, N) each
    # Fingers 1 / 2 at (finger_x, +-y0) close along (-cos s, -+sin s): toward the thumb at
    # s = 0, toward each other at pi/2; the thumb at (-finger_x, 0) along +x.
    sections = []
    for ay, sy in ((y0, s), (-y0, -s)):
        dx, dy = x - h.finger_x, y - ay
        sections.append(((dx * c + dy * sy).abs(), (dy * c - dx * sy).abs()))
    sections.append(((x + h.finger_x).abs(), y.abs()))
    tip = h.flex_height + h.proximal_length + h.distal_length
    return sections, (z > 0.0) & (z < tip)


def _reaches_into_straight_finger_world(
    T_world_palm: torch.Tensor, preshape: torch.Tensor, points_world: torch.Tensor, depth_m: float
) -> torch.Tensor:
    """``straight_finger_depth(p, preshape) > depth_m`` (``(B,)`` bool) of world points ``(N,
    3)`` shared by every grasp ``T_world_palm (B, 4, 4)`` (``p`` their palm-frame points), in
    comparisons rather than depths (the planner takes it at every evaluation). The palm frame
    and each finger's section coordinates are affine in the world point, so all seven (the
    height, then along and across for fingers 1, 2 and the thumb, as in
    :func:`_straight_finger_sections`) come from one ``(B * 7, 4) @ (4, N)`` product."""
    h = m.HAND
    dt = T_world_palm.dtype
    B = T_world_palm.shape[0]
    y0, fx = h.swivel_separation / 2, h.finger_x
    c, s = torch.cos(preshape), torch.sin(preshape)
    one, zero = torch.ones_like(c), torch.zeros_like(c)
    # Rows: the palm-frame x, y, z and 1; columns: z, then (along, across) per finger.
    F = torch.stack(
        [
            torch.stack([zero, c, -s, c, s, one, zero], 1),
            torch.stack([zero, s, c, -s, c, zero, one], 1),
            torch.stack([one, zero, zero, zero, zero, zero, zero], 1),
            torch.stack(
                [
                    zero,
                    -fx * c - y0 * s,
                    fx * s - y0 * c,
                    -fx * c - y0 * s,
                    y0 * c - fx * s,
                    fx * one,
                    zero,
                ],
                1,
            ),
        ],
        1,
    )  # (B, 4, 7)
    R = T_world_palm[:, :3, :3]
    H = torch.zeros(B, 4, 4, dtype=dt)
    H[:, :3, :3] = R
    H[:, 3, :3] = -(T_world_palm[:, None, :3, 3] @ R)[:, 0]
    H[:, 3, 3] = 1.0
    # (B * 7, 4) @ (4, N): each grasp's seven coordinates of every point, point-contiguous.
    M = (H @ F).transpose(1, 2).reshape(B * 7, 4)
    w = torch.cat([points_world.to(dt), torch.ones(points_world.shape[0], 1, dtype=dt)], 1)
    Y = (M @ w.T).view(B, 7, w.shape[0])
    limit = torch.tensor(
        [0.5 * h.finger_thickness - depth_m, 0.5 * h.finger_width - depth_m] * 3, dtype=dt
    )
    near = Y[:, 1:].abs() < limit[:, None]  # (B, 6, N)
    inside = (near[:, 0] & near[:, 1]) | (near[:, 2] & near[:, 3]) | (near[:, 4] & near[:, 5])
    z = Y[:, 0]
    tip = h.flex_height + h.proximal_length + h.distal_length
    return (inside & (z > 0.0) & (z < tip)).any(dim=1)


def with_unseen_side(
    points_world: torch.Tensor,
    camera_origin: torch.Tensor | None,
    depth_m: float = OPEN_UNSEEN_DEPTH_M,
    steps: int = 2,
) -> torch.Tensor:
    """The observed points and, behind each, ``steps`` points up to ``depth_m`` farther along its
    camera ray (the object's unseen side as far as it may reach), none lower than the lowest
    observed point (the object stands on it).

    Args:
        points_world: ``(N, 3)`` an object's observed points; camera_origin: ``(3,)`` the
            camera's position (None: the points alone).
    Returns:
        ``(N * (1 + steps), 3)`` points (``(N, 3)`` without a camera or with ``depth_m <= 0``).
    """
    if camera_origin is None or depth_m <= 0.0 or steps < 1:
        return points_world
    ray = points_world - camera_origin.to(points_world)
    ray = ray / ray.norm(dim=1, keepdim=True).clamp_min(1e-9)
    t = depth_m * torch.arange(1, steps + 1, dtype=points_world.dtype) / steps
    behind = (points_world[None] + t[:, None, None] * ray[None]).reshape(-1, 3)
    behind = behind[behind[:, 2] >= points_world[:, 2].min()]
    return torch.cat([points_world, behind], 0)


def open_flex_for(
    T_world_palm: torch.Tensor,
    preshape: torch.Tensor,
    points_world: torch.Tensor,
    drives: m.HandDrives = m.HAND_DRIVES,
    depth_m: float = OPEN_SPREAD_DEPTH_M,
) -> torch.Tensor:
    """The open hand of each grasp: straight (``drives.proximal_open``) unless the object
    reaches more than ``depth_m`` into a straight finger (:func:`straight_finger_depth`), then
    spread (``drives.proximal_spread``).

    Args:
        T_world_palm: ``(B, 4, 4)`` grasp palm poses; preshape: ``(B,)`` their spreads (rad).
        points_world: ``(N, 3)`` the grasped object's perceived points.
    Returns:
        ``(B,)`` proximal flex of the open hand (rad).
    """
    # In comparisons rather than depths, every point's coordinates against the three fingers
    # in one product: the planner takes the choice at every evaluation, on every perceived
    # point and its unseen side.
    spread = _reaches_into_straight_finger_world(T_world_palm, preshape, points_world, depth_m)
    dt = T_world_palm.dtype
    return torch.where(
        spread,
        torch.tensor(drives.proximal_spread, dtype=dt),
        torch.tensor(drives.proximal_open, dtype=dt),
    )


def _hand_points_palm_chain(
    preshape: torch.Tensor,
    proximal: float = 0.35,
    distal: float = 0.35,
    points_per_link: int = 6,
    palm_grid: int = 5,
) -> torch.Tensor:
    """:func:`hand_points_palm` by composing the finger joints' transforms (the reference the
    closed form is tested against)."""
    dtype = preshape.dtype
    B = preshape.shape[0]
    k = _hand_constants(dtype, points_per_link, palm_grid)
    q_flex_p = torch.full((B,), proximal, dtype=dtype)
    q_flex_d = torch.full((B,), distal, dtype=dtype)
    R_prox = _rot_axis(k["fingers"][0]["flex_axis"], q_flex_p)
    R_dist = _rot_axis(k["fingers"][0]["distal_axis"], q_flex_d)
    pts = []
    for f in k["fingers"]:
        if f["swivel_origin"] is not None:
            T = f["swivel_origin"] @ _rot_axis(f["swivel_axis"], preshape)
        else:
            T = torch.eye(4, dtype=dtype).expand(B, 4, 4)
        T = T @ f["flex_origin"] @ R_prox
        pts.append(T @ k["proximal"].T)
        T = T @ f["distal_origin"] @ R_dist
        pts.append(T @ k["distal"].T)
    base_pts = (k["T_palm_base"] @ torch.cat(pts, 2))[:, :3].transpose(1, 2)  # (B, K, 3)
    return torch.cat([k["palm"].expand(B, -1, -1), base_pts], 1)


def pose_error(T: torch.Tensor, T_target: torch.Tensor) -> torch.Tensor:
    """``(B, 6)`` error ``[p_target - p; log(R_target R^T)]`` (world frame)."""
    dp = T_target[:, :3, 3] - T[:, :3, 3]
    R_err = T_target[:, :3, :3] @ T[:, :3, :3].transpose(1, 2)
    # Rotation vector of R_err (robust near 0; near pi the axis from the symmetric part).
    cos = ((R_err.diagonal(dim1=1, dim2=2).sum(-1) - 1) / 2).clamp(-1.0, 1.0)
    angle = torch.acos(cos)
    v = torch.stack(
        [
            R_err[:, 2, 1] - R_err[:, 1, 2],
            R_err[:, 0, 2] - R_err[:, 2, 0],
            R_err[:, 1, 0] - R_err[:, 0, 1],
        ],
        -1,
    )
    s = torch.sin(angle)
    scale = torch.where(s > 1e-6, angle / (2 * s.clamp(min=1e-12)), torch.full_like(s, 0.5))
    w = v * scale[:, None]
    near_pi = angle > np.pi - 1e-3
    if bool(near_pi.any()):
        S = (R_err[near_pi] + torch.eye(3, dtype=T.dtype)) / 2
        axis = S[:, :, torch.argmax(S.diagonal(dim1=1, dim2=2), -1)[0]]
        axis = axis / axis.norm(dim=-1, keepdim=True)
        w = w.clone()
        w[near_pi] = axis * angle[near_pi][:, None]
    return torch.cat([dp, w], -1)


@dataclass(frozen=True)
class IKConfig:
    """Damped-least-squares IK settings.

    Attributes:
        iterations: DLS iterations.
        damping: lambda of ``J^T (J J^T + lambda^2 I)^-1``.
        restarts: random seeds per target (besides the given seed).
        limit_fraction: keep to this fraction of each joint range (the paper's code: 0.9).
        position_tol, rotation_tol: success thresholds (m, rad).
        max_step: largest joint step per iteration (rad).
        seed: RNG seed for restarts.
        stop_tol: stop iterating once every row's pose error is below this in every component
            (m and rad); 0 always runs ``iterations`` (the random restarts of a solve rarely
            all converge, so this is for seeded solves).
    """

    iterations: int = 60
    damping: float = 0.05
    restarts: int = 8
    limit_fraction: float = 0.9
    position_tol: float = 1e-3
    rotation_tol: float = 1e-2
    max_step: float = 0.4
    seed: int = 0
    stop_tol: float = 0.0


@dataclass
class IKResult:
    """Per-target IK result.

    Attributes:
        q: ``(B, 7)`` best joints found for each target.
        success: ``(B,)`` bool, within both tolerances and the joint limits.
        position_error: ``(B,)`` metres.
        rotation_error: ``(B,)`` radians.
    """

    q: torch.Tensor
    success: torch.Tensor
    position_error: torch.Tensor
    rotation_error: torch.Tensor


def solve_ik(
    arm: ArmKinematics,
    T_target: torch.Tensor,
    q_seed: torch.Tensor | None = None,
    config: IKConfig = IKConfig(),
) -> IKResult:
    """Batched IK for palm poses ``T_target (B, 4, 4)`` with random restarts.

    Every target is solved from ``q_seed`` (if given) and ``config.restarts`` random seeds at
    once; the best solution per target is returned. Joints are clamped to
    ``limit_fraction`` of their ranges.
    """
    dtype = arm.dtype
    T_target = T_target.to(dtype)
    B = T_target.shape[0]
    gen = torch.Generator().manual_seed(config.seed)
    mid = 0.5 * (arm.q_min + arm.q_max)
    half = 0.5 * (arm.q_max - arm.q_min) * config.limit_fraction
    lo, hi = mid - half, mid + half
    seeds = []
    if q_seed is not None:
        seeds.append(q_seed.to(dtype).reshape(B, 7))
    R = config.restarts
    if R > 0:
        rnd = lo + (hi - lo) * torch.rand(R, B, 7, generator=gen, dtype=dtype)
        seeds += list(rnd)
    S = len(seeds)
    q = torch.cat(seeds, 0).clamp(lo, hi)  # (S * B, 7)
    target = T_target.repeat(S, 1, 1)
    eye = torch.eye(6, dtype=dtype)
    lam2 = config.damping**2
    with torch.no_grad():
        for _ in range(config.iterations):
            T, J = arm.jacobian_palm(q)
            e = pose_error(T, target)
            if config.stop_tol > 0.0 and float(e.abs().amax()) < config.stop_tol:
                break
            JJt = J @ J.transpose(1, 2) + lam2 * eye
            dq = (J.transpose(1, 2) @ torch.linalg.solve(JJt, e[..., None]))[..., 0]
            dq = dq.clamp(-config.max_step, config.max_step)
            q = (q + dq).clamp(lo, hi)
        T = arm.fk_palm(q)
        e = pose_error(T, target)
    pos = e[:, :3].norm(dim=-1).reshape(S, B)
    rot = e[:, 3:].norm(dim=-1).reshape(S, B)
    score = pos + 0.1 * rot
    best = torch.argmin(score, dim=0)
    idx = torch.arange(B)
    q_best = q.reshape(S, B, 7)[best, idx]
    pos_b, rot_b = pos[best, idx], rot[best, idx]
    ok = (pos_b <= config.position_tol) & (rot_b <= config.rotation_tol)
    return IKResult(q=q_best, success=ok, position_error=pos_b, rotation_error=rot_b)
