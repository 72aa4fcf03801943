"""The plan file (JSON, ``format: "pnp-plan/2"``): what a plan is, for the later stages.

Fields::

    format          "pnp-plan/2" (1: before the open hand's flex was a plan's own)
    scene           scene name;  scene_kind  "simulated" | "recorded"
    capture_digest  sha256 of the capture's sensor data (app.pipeline.capture_digest)
    pick_id         the object to move, when known (capture truth / scene file), else null
    request         {"method", "target": [x, y, yaw], "alpha"}
    result          PlanResult.summary()
    T_move          4x4 nested list: the rigid motion applied to the object
    motion          {"segments": [{"phase", "gripper", "preshape", "open_flex", "t", "q", "qd",
                    "qdd"}]}
                    or null; motion_reason says why when null
    created         ISO 8601 UTC timestamp
    content_hash    sha256 of the canonical JSON of every other field

The canonical JSON is ``json.dumps(doc, sort_keys=True, separators=(",", ":"),
allow_nan=False)`` of the document without ``content_hash``. :func:`read_plan` refuses a file
whose content no longer matches its hash ("modified"), so a plan cannot be edited between the
simulation that approved it and the robot.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from app.errors import InputError
from app.robot.model import check_open_flex
from app.types import (
    MOTION_PHASES,
    SE2,
    JointTrajectory,
    MotionSegment,
    PickPlaceMotion,
)

__all__ = ["PLAN_FORMAT", "PlanFile", "content_hash", "plan_document", "read_plan", "write_plan"]

PLAN_FORMAT = "pnp-plan/2"
GRIPPER_COMMANDS = ("open", "close", "hold")
_KEYS = (
    "format",
    "scene",
    "scene_kind",
    "capture_digest",
    "pick_id",
    "request",
    "result",
    "T_move",
    "motion",
    "motion_reason",
    "created",
    "content_hash",
)


@dataclass
class PlanFile:
    """A plan file read back.

    Attributes:
        scene, scene_kind, capture_digest, pick_id: where the plan comes from.
        method, target, alpha: the request.
        result: the plan's summary (:meth:`PlanResult.summary`).
        T_move: ``(4, 4)`` the object motion.
        motion: the motion, or None (``motion_reason`` says why).
        created: ISO timestamp; content_hash: its sha256.
        path: the file it was read from.
    """

    scene: str
    scene_kind: str
    capture_digest: str
    pick_id: str | None
    method: str
    target: SE2
    alpha: float
    result: dict
    T_move: np.ndarray
    motion: PickPlaceMotion | None
    motion_reason: str
    created: str
    content_hash: str
    path: Path | None = None

    @property
    def feasible(self) -> bool:
        return bool(self.result.get("feasible", False))


def _canonical(doc: dict) -> bytes:
    body = {k: v for k, v in doc.items() if k != "content_hash"}
    return json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def content_hash(doc: dict) -> str:
    """sha256 hex of the canonical JSON of ``doc`` without its ``content_hash``."""
    return hashlib.sha256(_canonical(doc)).hexdigest()


def _motion_doc(motion: PickPlaceMotion) -> dict:
    return {
        "segments": [
            {
                "phase": s.phase,
                "gripper": s.gripper,
                "preshape": float(s.preshape),
                "open_flex": float(s.open_flex),
                "t": np.asarray(s.trajectory.t, dtype=np.float64).tolist(),
                "q": np.asarray(s.trajectory.q, dtype=np.float64).tolist(),
                "qd": np.asarray(s.trajectory.qd, dtype=np.float64).tolist(),
                "qdd": np.asarray(s.trajectory.qdd, dtype=np.float64).tolist(),
                **({} if s.backoff_t is None else {"backoff_t": float(s.backoff_t)}),
            }
            for s in motion.segments
        ]
    }


def plan_document(
    *,
    scene: str,
    scene_kind: str,
    capture_digest: str,
    pick_id: str | None,
    result,
    motion: PickPlaceMotion | None,
    motion_reason: str = "",
    created: str | None = None,
) -> dict:
    """The plan file's JSON document (with its ``content_hash``) for a ``PlanResult``."""
    summary = result.summary()
    doc = {
        "format": PLAN_FORMAT,
        "scene": str(scene),
        "scene_kind": str(scene_kind),
        "capture_digest": str(capture_digest),
        "pick_id": None if pick_id is None else str(pick_id),
        "request": {
            "method": result.method,
            "target": [float(result.target.x), float(result.target.y), float(result.target.yaw)],
            "alpha": float(result.alpha),
        },
        "result": summary,
        "T_move": np.asarray(result.T_move, dtype=np.float64).tolist(),
        "motion": None if motion is None else _motion_doc(motion),
        "motion_reason": "" if motion is not None else (motion_reason or "no motion built"),
        "created": created or datetime.now(UTC).isoformat(timespec="seconds"),
    }
    doc["content_hash"] = content_hash(doc)
    return doc


def write_plan(
    path: str | Path,
    *,
    scene: str,
    scene_kind: str,
    capture_digest: str,
    pick_id: str | None,
    result,
    motion: PickPlaceMotion | None,
    motion_reason: str = "",
) -> PlanFile:
    """Write the plan file (atomically: a temporary file renamed into place) and return it as
    :func:`read_plan` would."""
    path = Path(path)
    doc = plan_document(
        scene=scene,
        scene_kind=scene_kind,
        capture_digest=capture_digest,
        pick_id=pick_id,
        result=result,
        motion=motion,
        motion_reason=motion_reason,
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".plan-", suffix=".json", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(doc, f, indent=1, allow_nan=False)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return _from_doc(doc, path)


def read_plan(path: str | Path) -> PlanFile:
    """Read and check a plan file.

    Raises:
        InputError: ``path`` (missing, not JSON), ``format`` (another version), a missing key
            (named), ``content_hash`` (the content changed after writing: "modified"), or a
            field of the wrong shape or type (named, e.g. ``motion.segments[2].q``).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("path", f"no plan file at {path}")
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError("path", f"{path} is not a JSON plan file: {exc}") from exc
    if not isinstance(doc, dict):
        raise InputError("path", f"{path} is not a plan file (expected a JSON object)")
    if doc.get("format") != PLAN_FORMAT:
        raise InputError(
            "format",
            f"{path}: format {doc.get('format')!r} is not {PLAN_FORMAT!r}; re-plan with this "
            "version (`pnp plan`)",
        )
    for k in _KEYS:
        if k not in doc:
            raise InputError(k, f"{path}: the plan file has no {k!r}")
    if content_hash(doc) != doc["content_hash"]:
        raise InputError(
            "content_hash",
            f"{path}: the plan file was modified after it was written (its content no longer "
            "matches content_hash); re-plan instead of editing it",
        )
    return _from_doc(doc, path)


def _array(value, shape: tuple, field: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(field, f"expected numbers of shape {shape}: {exc}") from exc
    ok = arr.ndim == len(shape) and all(
        s is None or a == s for a, s in zip(arr.shape, shape, strict=False)
    )
    if not ok:
        want = "x".join("N" if s is None else str(s) for s in shape)
        raise InputError(field, f"expected shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(field, "contains non-finite numbers")
    return arr


def _from_doc(doc: dict, path: Path | None) -> PlanFile:
    req = doc["request"]
    if not isinstance(req, dict):
        raise InputError("request", "expected an object {method, target, alpha}")
    for k in ("method", "target", "alpha"):
        if k not in req:
            raise InputError(f"request.{k}", "missing")
    target = _array(req["target"], (3,), "request.target")
    T_move = _array(doc["T_move"], (4, 4), "T_move")
    if not isinstance(doc["result"], dict):
        raise InputError("result", "expected an object (the plan's summary)")
    motion = None
    if doc["motion"] is not None:
        m = doc["motion"]
        if not isinstance(m, dict) or not isinstance(m.get("segments"), list):
            raise InputError("motion.segments", "expected a list of segments")
        segments = []
        for i, s in enumerate(m["segments"]):
            f = f"motion.segments[{i}]"
            if not isinstance(s, dict):
                raise InputError(f, "expected an object")
            for k in ("phase", "gripper", "preshape", "open_flex", "t", "q", "qd", "qdd"):
                if k not in s:
                    raise InputError(f"{f}.{k}", "missing")
            if s["phase"] not in MOTION_PHASES:
                raise InputError(f"{f}.phase", f"unknown phase {s['phase']!r}; {MOTION_PHASES}")
            if s["gripper"] not in GRIPPER_COMMANDS:
                raise InputError(f"{f}.gripper", f"expected one of {GRIPPER_COMMANDS}")
            t = _array(s["t"], (None,), f"{f}.t")
            n = t.shape[0]
            arrays = [_array(s[k], (n, 7), f"{f}.{k}") for k in ("q", "qd", "qdd")]
            preshape = float(_array(s["preshape"], (), f"{f}.preshape"))
            open_flex = check_open_flex(
                _array(s["open_flex"], (), f"{f}.open_flex"), f"{f}.open_flex"
            )
            backoff_t = s.get("backoff_t")
            if backoff_t is not None:
                backoff_t = float(_array(backoff_t, (), f"{f}.backoff_t"))
                if not 0.0 <= backoff_t <= float(t[-1]):
                    raise InputError(
                        f"{f}.backoff_t",
                        f"must be within the segment's [0, {float(t[-1]):.3f}] s, got {backoff_t}",
                    )
            segments.append(
                MotionSegment(
                    s["phase"],
                    JointTrajectory(t, *arrays),
                    s["gripper"],
                    preshape,
                    open_flex,
                    backoff_t,
                )
            )
        motion = PickPlaceMotion(segments)
    return PlanFile(
        scene=str(doc["scene"]),
        scene_kind=str(doc["scene_kind"]),
        capture_digest=str(doc["capture_digest"]),
        pick_id=None if doc["pick_id"] is None else str(doc["pick_id"]),
        method=str(req["method"]),
        target=SE2(*(float(v) for v in target)),
        alpha=float(req["alpha"]),
        result=doc["result"],
        T_move=T_move,
        motion=motion,
        motion_reason=str(doc["motion_reason"]),
        created=str(doc["created"]),
        content_hash=str(doc["content_hash"]),
        path=path,
    )
