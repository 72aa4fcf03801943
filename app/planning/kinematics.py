"""Batched, differentiable forward kinematics of the iiwa 14 + Reflex (pure torch).

Built with pytorch-kinematics from the URDF that :mod:`app.robot.urdf` generates, so it agrees
with SAPIEN (which loads the same model) and with the viewer. World = robot base frame
(``lbr_iiwa_link_0``). Every result is differentiable in the joint angles.

Example::

    kin = RobotKinematics()
    T_world_palm = kin.fk_palm(q)            # q (B, 7) -> (B, 4, 4)
    centres = kin.sphere_positions(q)        # (B, S, 3), radii kin.sphere_radii (S,)
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytorch_kinematics as pk
import torch

from app.robot import model as m

__all__ = ["KinematicsConfig", "RobotKinematics"]


@dataclass(frozen=True)
class KinematicsConfig:
    """Settings of :class:`RobotKinematics`.

    Attributes:
        dtype: torch dtype of every tensor (float64 by default).
        device: torch device.
        urdf_path: URDF to build from; None = ``app.robot.urdf.default_urdf_path(visuals=False)``.
        hand_spheres: include the hand links in the sphere model.
    """

    dtype: torch.dtype = torch.float64
    device: str = "cpu"
    urdf_path: Path | None = None
    hand_spheres: bool = True


class RobotKinematics:
    """Forward kinematics of the arm and hand.

    Attributes:
        arm_joint_names: the 7 arm joints, the column order of ``q``.
        hand_joint_names: the 8 hand joints, the column order of ``q_hand``
            (``app.robot.model.HAND_JOINT_NAMES``).
        link_names: every link of the model.
        q_min, q_max: ``(7,)`` arm position limits (rad).
        qd_max, qdd_max: ``(7,)`` arm velocity (rad/s) and acceleration (rad/s^2) limits.
        hand_q_min, hand_q_max: ``(8,)`` hand limits.
        sphere_radii: ``(S,)`` radii of the sphere model.
        sphere_links: ``S`` link names, the link of each sphere.
    """

    def __init__(self, config: KinematicsConfig | None = None) -> None:
        self.config = config or KinematicsConfig()
        c = self.config
        path = c.urdf_path
        if path is None:
            from app.robot.urdf import default_urdf_path

            path = default_urdf_path(visuals=False)
        self._chain = pk.build_chain_from_urdf(Path(path).read_text()).to(
            dtype=c.dtype, device=c.device
        )
        chain_joints = self._chain.get_joint_parameter_names()
        wanted = list(m.ARM_JOINT_NAMES + m.HAND_JOINT_NAMES)
        if sorted(chain_joints) != sorted(wanted):
            raise ValueError(f"URDF {path} has joints {chain_joints}, expected {wanted}")
        self._exact_offsets()
        # permutation: chain column j takes our column perm[j]
        self._perm = torch.tensor([wanted.index(n) for n in chain_joints], device=c.device)
        self.arm_joint_names: tuple[str, ...] = m.ARM_JOINT_NAMES
        self.hand_joint_names: tuple[str, ...] = m.HAND_JOINT_NAMES
        self._frame_index: dict[str, int] = dict(self._chain.frame_to_idx)
        self.link_names: tuple[str, ...] = tuple(
            sorted(self._frame_index, key=self._frame_index.__getitem__)
        )
        self._palm_index = self._frame_index[m.PALM_LINK]

        def t(x: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(np.asarray(x, dtype=np.float64), dtype=c.dtype, device=c.device)

        self.q_min = t(m.ARM_Q_MIN)
        self.q_max = t(m.ARM_Q_MAX)
        self.qd_max = t(m.ARM_VEL_LIMITS)
        self.qdd_max = t(m.ARM_ACC_LIMITS)
        self.hand_q_min = t(m.HAND_Q_MIN)
        self.hand_q_max = t(m.HAND_Q_MAX)

        from app.robot.spheres import link_spheres

        spheres = link_spheres(hand=c.hand_spheres)
        links, rows = [], []
        for link, arr in spheres.items():
            links += [link] * len(arr)
            rows.append(arr)
        table = np.vstack(rows)
        self.sphere_links: tuple[str, ...] = tuple(links)
        self._sphere_frame = torch.tensor(
            [self._frame_index[n] for n in links], dtype=torch.long, device=c.device
        )
        self._sphere_centres_link = t(table[:, :3])  # (S, 3)
        self.sphere_radii = t(table[:, 3])  # (S,)

    # ---------------------------------------------------------------- helpers

    def _exact_offsets(self) -> None:
        """pytorch-kinematics turns URDF rpy into rotations in float32 (~1e-7 error); replace
        each frame's static offset by the model's float64 joint origin (the generated URDF has
        no link origins, so a frame's offset is its parent joint's origin)."""
        by_child = {j.child: j for j in m.ARM_JOINTS + m.HAND_JOINTS}
        offsets = self._chain._static_offsets.clone()
        for name, idx in self._chain.frame_to_idx.items():
            T = np.eye(4) if name not in by_child else by_child[name].origin_matrix()
            exact = torch.as_tensor(T, dtype=offsets.dtype, device=offsets.device)
            if (exact - offsets[idx]).abs().max() > 1e-5:
                raise ValueError(f"the URDF's origin of {name!r} differs from app.robot.model's")
            offsets[idx] = exact
        self._chain._static_offsets = offsets

    @property
    def dtype(self) -> torch.dtype:
        return self.config.dtype

    def _full_q(self, q: torch.Tensor, q_hand: torch.Tensor | None) -> torch.Tensor:
        if q.ndim != 2 or q.shape[1] != 7:
            raise ValueError(f"q must be (B, 7), got {tuple(q.shape)}")
        q = q.to(dtype=self.dtype, device=self.config.device)
        if q_hand is None:
            q_hand = torch.zeros(q.shape[0], 8, dtype=self.dtype, device=q.device)
        else:
            if q_hand.ndim == 1:
                q_hand = q_hand.expand(q.shape[0], -1)
            if q_hand.shape != (q.shape[0], 8):
                raise ValueError(f"q_hand must be (B, 8) or (8,), got {tuple(q_hand.shape)}")
            q_hand = q_hand.to(dtype=self.dtype, device=q.device)
        return torch.cat([q, q_hand], dim=1)[:, self._perm]

    def _all_frames(self, q: torch.Tensor, q_hand: torch.Tensor | None) -> torch.Tensor:
        """``(F, B, 4, 4)`` every frame in the base frame."""
        return self._chain.forward_kinematics_tensor(self._full_q(q, q_hand))

    # ---------------------------------------------------------------- public

    def fk_palm(self, q: torch.Tensor) -> torch.Tensor:
        """``T_world_palm (B, 4, 4)`` of the ``reflex_palm`` tool frame for arm joints
        ``q (B, 7)``."""
        return self._all_frames(q, None)[self._palm_index]

    def link_poses(
        self,
        q: torch.Tensor,
        q_hand: torch.Tensor | None = None,
        links: tuple[str, ...] | list[str] | None = None,
    ) -> dict[str, torch.Tensor]:
        """``{link: T_world_link (B, 4, 4)}`` for arm joints ``q (B, 7)`` and hand joints
        ``q_hand (B, 8)`` or ``(8,)`` (open hand, all zeros, if None); all links by default."""
        frames = self._all_frames(q, q_hand)
        names = self.link_names if links is None else tuple(links)
        unknown = [n for n in names if n not in self._frame_index]
        if unknown:
            raise KeyError(f"unknown links {unknown}; known: {self.link_names}")
        return {n: frames[self._frame_index[n]] for n in names}

    def sphere_positions(self, q: torch.Tensor, q_hand: torch.Tensor | None = None) -> torch.Tensor:
        """``(B, S, 3)`` centres of the sphere model in the world frame (radii
        :attr:`sphere_radii`, ``(S,)``)."""
        frames = self._all_frames(q, q_hand)[self._sphere_frame]  # (S, B, 4, 4)
        R, p = frames[..., :3, :3], frames[..., :3, 3]
        world = torch.einsum("sbij,sj->sbi", R, self._sphere_centres_link) + p
        return world.transpose(0, 1)

    def within_limits(self, q: torch.Tensor, fraction: float = 1.0) -> torch.Tensor:
        """``(B,)`` bool: every joint of ``q (B, 7)`` inside ``fraction`` of its range (about
        the range's centre; the public code of the paper keeps to 0.9)."""
        mid = 0.5 * (self.q_min + self.q_max)
        half = 0.5 * (self.q_max - self.q_min) * fraction
        return ((q - mid).abs() <= half).all(dim=-1)
