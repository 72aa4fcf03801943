"""Shared plain types of the product.

Conventions (see docs/ARCHITECTURE.md):

* World frame = robot base frame, z up, metres, radians.
* Rigid transforms are ``(4, 4)`` float64 homogeneous matrices named ``T_<to>_<from>``:
  ``T_world_obj @ p_obj = p_world``.
* Quaternions are ``wxyz`` everywhere. scipy's ``as_quat()`` is ``xyzw``: convert only through
  :func:`quat_wxyz_from_matrix` / :func:`matrix_from_quat_wxyz`.
* Camera frames follow the OpenCV/RealSense optical convention: x right, y down, z forward.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from app.robot.model import HAND_DRIVES

__all__ = [
    "MOTION_PHASES",
    "SE2",
    "CameraIntrinsics",
    "Capture",
    "JointTrajectory",
    "MotionSegment",
    "PickPlaceMotion",
    "PickSelector",
    "PlaceRegion",
    "PoseCorrection",
    "SceneTask",
    "matrix_from_pose",
    "matrix_from_quat_wxyz",
    "nearest_rotation",
    "orthonormality_error",
    "pose_from_matrix",
    "quat_wxyz_from_matrix",
    "se2_to_matrix",
]


# --------------------------------------------------------------------------------------------
# Poses
# --------------------------------------------------------------------------------------------


def quat_wxyz_from_matrix(R: np.ndarray) -> np.ndarray:
    """Rotation matrix ``(..., 3, 3)`` to unit quaternion ``(..., 4)`` in wxyz order, w >= 0."""
    xyzw = Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_quat()
    wxyz = np.concatenate([xyzw[..., 3:4], xyzw[..., 0:3]], axis=-1)
    sign = np.where(wxyz[..., 0:1] < 0.0, -1.0, 1.0)
    return wxyz * sign


def matrix_from_quat_wxyz(q: np.ndarray) -> np.ndarray:
    """Quaternion ``(..., 4)`` wxyz to rotation matrix ``(..., 3, 3)``."""
    q = np.asarray(q, dtype=np.float64)
    xyzw = np.concatenate([q[..., 1:4], q[..., 0:1]], axis=-1)
    return Rotation.from_quat(xyzw).as_matrix()


def matrix_from_pose(position: np.ndarray, quat_wxyz: np.ndarray) -> np.ndarray:
    """Position ``(3,)`` and quaternion wxyz ``(4,)`` to a ``(4, 4)`` transform."""
    T = np.eye(4)
    T[:3, :3] = matrix_from_quat_wxyz(quat_wxyz)
    T[:3, 3] = np.asarray(position, dtype=np.float64)
    return T


def pose_from_matrix(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(4, 4)`` transform to ``(position (3,), quaternion wxyz (4,))``."""
    T = np.asarray(T, dtype=np.float64)
    return T[:3, 3].copy(), quat_wxyz_from_matrix(T[:3, :3])


def orthonormality_error(R: np.ndarray) -> float:
    """``max |R^T R - I|`` of a ``(3, 3)`` matrix: 0 for an exact rotation (or reflection)."""
    R = np.asarray(R, dtype=np.float64)
    return float(np.abs(R.T @ R - np.eye(3)).max())


def nearest_rotation(R: np.ndarray) -> np.ndarray:
    """The rotation nearest to ``(3, 3)`` ``R`` in the Frobenius norm (``U diag(1, 1, d) V^T``
    of its SVD, ``d = det(U V^T)``): the orthonormal polar factor of a nearly orthonormal R."""
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=np.float64))
    d = 1.0 if np.linalg.det(U @ Vt) > 0.0 else -1.0
    return U @ np.diag([1.0, 1.0, d]) @ Vt


@dataclass(frozen=True)
class PoseCorrection:
    """A nearly orthonormal rotation that was replaced by its nearest rotation.

    Attributes:
        field: where the pose came from (``camera.json.T_world_camera``).
        orthonormality_error: ``max |R^T R - I|`` of the rotation as given.
        max_change: the largest change of one rotation entry (``max |R' - R|``).
        tolerance: the largest ``orthonormality_error`` that is corrected (beyond it the pose is
            refused).
    """

    field: str
    orthonormality_error: float
    max_change: float
    tolerance: float

    def describe(self) -> str:
        return (
            f"{self.field}: the rotation was orthonormal only to {self.orthonormality_error:.2g} "
            f"(max |R^T R - I|; corrected up to {self.tolerance:g}): replaced by the nearest "
            f"rotation (largest entry change {self.max_change:.2g})"
        )

    def to_dict(self) -> dict[str, float | str]:
        return {
            "field": self.field,
            "orthonormality_error": self.orthonormality_error,
            "max_change": self.max_change,
            "tolerance": self.tolerance,
            "message": self.describe(),
        }


@dataclass(frozen=True)
class SE2:
    """A planar pose on the table: ``x``, ``y`` in metres, ``yaw`` in radians about world z."""

    x: float
    y: float
    yaw: float

    def as_array(self) -> np.ndarray:
        return np.array([self.x, self.y, self.yaw], dtype=np.float64)


def se2_to_matrix(x: float, y: float, yaw: float, z: float = 0.0) -> np.ndarray:
    """SE(2) pose (plus a height ``z``) to a ``(4, 4)`` transform rotating about world z."""
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = [x, y, z]
    return T


# --------------------------------------------------------------------------------------------
# Sensor data
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of a depth image (OpenCV convention, no distortion).

    ``depth_scale`` is metres per depth unit (0.001 for uint16 millimetres).
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    depth_scale: float = 0.001

    def matrix(self) -> np.ndarray:
        """The ``(3, 3)`` camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class PlaceRegion:
    """Axis-aligned rectangle on the table, world x/y in metres."""

    min: tuple[float, float]
    max: tuple[float, float]

    def contains(self, x: float, y: float) -> bool:
        return self.min[0] <= x <= self.max[0] and self.min[1] <= y <= self.max[1]


@dataclass(frozen=True)
class PickSelector:
    """Which observed object is the one to move. Exactly one of the fields is set.

    * ``mask``: ``(H, W)`` bool pixel mask in the depth image.
    * ``point``: world ``(3,)`` point; the cluster nearest to it is picked.
    * ``region``: world ``((xmin, ymin), (xmax, ymax))``; the cluster whose centroid lies inside.
    """

    mask: np.ndarray | None = None
    point: tuple[float, float, float] | None = None
    region: tuple[tuple[float, float], tuple[float, float]] | None = None


@dataclass(frozen=True)
class SceneTask:
    """What the operator wants done in a scene: which object, where it may go, the target."""

    pick: PickSelector
    place_region: PlaceRegion
    target: SE2


@dataclass
class Capture:
    """One RealSense-like capture, everything the planner is allowed to see.

    Attributes:
        depth: ``(H, W)`` uint16 depth in units of ``intrinsics.depth_scale``; 0 = invalid.
        color: ``(H, W, 3)`` uint8 RGB registered to the depth image, or None.
        intrinsics: pinhole intrinsics of ``depth``.
        T_world_camera: ``(4, 4)`` camera pose in the world (optical frame).
        name: a human-readable name.
        task: the operator's task for this scene, when known.
        labels: ``(H, W)`` uint16 per-pixel object ids, 0 = none: ground truth of simulated
            captures only, used by tests and the benchmark, never by the planner.
        truth: ground-truth metadata of simulated captures (object ids, poses), never read by the
            planner.
        pose_correction: set when ``T_world_camera`` as read was only nearly orthonormal and
            its rotation was replaced by the nearest rotation (what was measured and changed).
    """

    depth: np.ndarray
    intrinsics: CameraIntrinsics
    T_world_camera: np.ndarray
    color: np.ndarray | None = None
    name: str = "capture"
    task: SceneTask | None = None
    labels: np.ndarray | None = None
    truth: dict | None = field(default=None, repr=False)
    pose_correction: PoseCorrection | None = None


# --------------------------------------------------------------------------------------------
# Motion
# --------------------------------------------------------------------------------------------

#: The phases of a pick-and-place motion, in order.
MOTION_PHASES: tuple[str, ...] = (
    "pre_grasp",
    "approach",
    "close",
    "lift",
    "transfer",
    "descend",
    "open",
    "retreat",
)


@dataclass
class JointTrajectory:
    """A time-parameterised arm trajectory.

    Attributes:
        t: ``(T,)`` seconds from the start of this trajectory, increasing, ``t[0] == 0``.
        q: ``(T, 7)`` arm joint positions (rad).
        qd: ``(T, 7)`` joint velocities (rad/s).
        qdd: ``(T, 7)`` joint accelerations (rad/s^2).
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray

    @property
    def duration(self) -> float:
        return float(self.t[-1]) if len(self.t) else 0.0

    def then(self, other: JointTrajectory) -> JointTrajectory:
        """This trajectory followed by ``other``, which starts where this one ends (its first
        sample is this one's last, dropped)."""
        t = np.concatenate([self.t, np.asarray(other.t[1:], dtype=np.float64) + self.duration])
        return JointTrajectory(
            t,
            *(
                np.vstack([np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)[1:]])
                for a, b in ((self.q, other.q), (self.qd, other.qd), (self.qdd, other.qdd))
            ),
        )

    def split(self, t: float) -> tuple[JointTrajectory, JointTrajectory]:
        """The trajectory up to ``t`` and from it (the second re-timed from 0), both with the
        linearly interpolated sample at ``t`` (clamped to the trajectory)."""
        ts = np.asarray(self.t, dtype=np.float64)
        t = float(min(max(t, ts[0]), ts[-1]))
        cols = [np.asarray(a, dtype=np.float64) for a in (self.q, self.qd, self.qdd)]
        at = [np.array([np.interp(t, ts, a[:, j]) for j in range(a.shape[1])]) for a in cols]
        before, after = ts < t - 1e-12, ts > t + 1e-12
        first = JointTrajectory(
            np.append(ts[before], t),
            *(np.vstack([a[before], v]) for a, v in zip(cols, at, strict=True)),
        )
        second = JointTrajectory(
            np.insert(ts[after], 0, t) - t,
            *(np.vstack([v, a[after]]) for a, v in zip(cols, at, strict=True)),
        )
        return first, second

    @staticmethod
    def hold(q: np.ndarray, duration: float, dt: float = 0.02) -> JointTrajectory:
        """Stand still at ``q (7,)`` for ``duration`` seconds."""
        n = max(2, int(np.ceil(duration / dt)) + 1)
        t = np.linspace(0.0, duration, n)
        qs = np.repeat(np.asarray(q, dtype=np.float64)[None], n, axis=0)
        return JointTrajectory(t=t, q=qs, qd=np.zeros_like(qs), qdd=np.zeros_like(qs))


@dataclass
class MotionSegment:
    """One phase of a pick-and-place motion.

    Attributes:
        phase: one of :data:`MOTION_PHASES`.
        trajectory: the arm motion of this phase (a hold for pure gripper phases).
        gripper: the hand command during this phase: ``"open"`` (preshaped, fingers open),
            ``"close"`` or ``"hold"`` (keep closed).
        preshape: the finger spread (rad) during this phase.
        open_flex: the proximal flex of the open fingers (rad): ``HAND_DRIVES.proximal_open``
            (straight) or ``HAND_DRIVES.proximal_spread`` (spread); the plan's grasp's up to the
            release, ``HAND_DRIVES.proximal_release`` from it.
        backoff_t: the retreat's: seconds into it at which the palm has backed off
            ``HAND_DRIVES.release_backoff_m`` along the line. When a finger was stopped while
            the hand opened, the fingers are held where they are until then, and the hand opens
            again there before the retreat goes on (None: no back-off on this segment).
    """

    phase: str
    trajectory: JointTrajectory
    gripper: str
    preshape: float
    open_flex: float = HAND_DRIVES.proximal_open
    backoff_t: float | None = None


@dataclass
class PickPlaceMotion:
    """The whole motion of a plan: phases in :data:`MOTION_PHASES` order."""

    segments: list[MotionSegment]

    @property
    def duration(self) -> float:
        return float(sum(s.trajectory.duration for s in self.segments))

    def phase(self, name: str) -> MotionSegment:
        for s in self.segments:
            if s.phase == name:
                return s
        raise KeyError(name)
