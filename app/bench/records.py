"""JSON-ready records of executions: the outcome summary and the replay recording.

Shared by ``pnp simulate`` (:mod:`app.cli_sim`) and the benchmark (:mod:`app.bench.runner`).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from app.bench.failures import classify_failure
from app.sim.executor import ExecutionOutcome, ExecutionRecording

__all__ = ["RECORDING_FORMAT", "outcome_summary", "recording_to_dict", "write_json_atomic"]

#: ``format`` field of a recording file.
RECORDING_FORMAT = "pnp-sim-recording/1"


def _f(x: float | None) -> float | None:
    """A JSON number: None for None and for a non-finite value."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def outcome_summary(outcome: ExecutionOutcome) -> dict[str, Any]:
    """The outcome as a flat JSON object (the ``--json`` of ``pnp simulate``).

    Fields: grasp_success, place_success, success, failure (:func:`app.bench.failures.
    classify_failure`), collision_free, others_undisturbed, lift_m, lifted, held_after_lift,
    dropped_phase, grasp_shift_m / grasp_shift_deg (the object's move in the hand from the
    approach's end to the transfer's, None when not held), on_target, upright, released /
    height_error_m (the hand let go of the object where it put it; the height's error),
    on_target_at_open / upright_at_open / release_shift_m / release_turn_deg / fingers_blocked
    (the release: was the object where planned and upright when the hand began to open, how
    far the opening and the retreat moved and turned it, the fingers stopped while opening),
    position_error_m, yaw_error_deg, tilt_deg, max_other_displacement_m, other_displacements_m,
    contacts (list of {phase, link, body, impulse, t_first, collision, kind}), phases (list of
    {phase, sim_start_s, sim_end_s, wall_s}), reason, sim_time_s, wall_time_s,
    real_time_factor, T_world_obj_pick/predicted/final (4x4 nested lists), T_world_others_start
    ({id: 4x4}, the other objects when the motion started).
    """
    return {
        "grasp_success": bool(outcome.grasp_success),
        "place_success": bool(outcome.place_success),
        "success": bool(outcome.success),
        "failure": classify_failure(outcome),
        "collision_free": bool(outcome.collision_free),
        "others_undisturbed": bool(outcome.others_undisturbed),
        "lift_m": _f(outcome.lift_m),
        "lifted": bool(outcome.lifted),
        "held_after_lift": bool(outcome.held_after_lift),
        "dropped_phase": outcome.dropped_phase,
        "grasp_shift_m": _f(outcome.grasp_shift_m),
        "grasp_shift_deg": _f(outcome.grasp_shift_deg),
        "on_target": bool(outcome.on_target),
        "upright": bool(outcome.upright),
        "released": bool(outcome.released),
        "height_error_m": _f(outcome.height_error_m),
        "on_target_at_open": outcome.on_target_at_open,
        "upright_at_open": outcome.upright_at_open,
        "release_shift_m": _f(outcome.release_shift_m),
        "release_turn_deg": _f(outcome.release_turn_deg),
        "fingers_blocked": list(outcome.fingers_blocked),
        "release_backoff": bool(outcome.release_backoff),
        "position_error_m": _f(outcome.position_error_m),
        "yaw_error_deg": _f(outcome.yaw_error_deg),
        "tilt_deg": _f(outcome.tilt_deg),
        "max_other_displacement_m": _f(outcome.max_other_displacement_m),
        "other_displacements_m": {k: _f(v) for k, v in outcome.other_displacements_m.items()},
        "contacts": [
            {
                "phase": c.phase,
                "link": c.link,
                "body": c.body,
                "impulse": _f(c.impulse),
                "t_first": _f(c.t_first),
                "collision": bool(c.collision),
                "kind": c.kind,
            }
            for c in outcome.contacts
        ],
        "phases": [
            {
                "phase": p.phase,
                "sim_start_s": _f(p.sim_start_s),
                "sim_end_s": _f(p.sim_end_s),
                "wall_s": _f(p.wall_s),
            }
            for p in outcome.phases
        ],
        "reason": outcome.reason,
        "sim_time_s": _f(outcome.sim_time_s),
        "wall_time_s": _f(outcome.wall_time_s),
        "real_time_factor": _f(outcome.real_time_factor),
        "T_world_obj_pick": np.asarray(outcome.T_world_obj_pick).tolist(),
        "T_world_obj_predicted": np.asarray(outcome.T_world_obj_predicted).tolist(),
        "T_world_obj_final": np.asarray(outcome.T_world_obj_final).tolist(),
        "T_world_others_start": {
            k: np.asarray(v).tolist() for k, v in outcome.T_world_others_start.items()
        },
    }


def recording_to_dict(rec: ExecutionRecording, **meta: Any) -> dict[str, Any]:
    """A recording as JSON for replay: ``{"format", **meta, "object_ids", "states": [{"t",
    "phase", "arm_q" (7,), "hand_q" (8,), "objects": {id: {"position" (3,), "quat_wxyz"
    (4,)}}}, ...]}``, states in time order."""
    from app.types import pose_from_matrix

    states = []
    for k in range(len(rec.t)):
        objects = {}
        for j, oid in enumerate(rec.object_ids):
            p, q = pose_from_matrix(rec.T_world_obj[k, j])
            objects[oid] = {"position": p.tolist(), "quat_wxyz": q.tolist()}
        states.append(
            {
                "t": float(rec.t[k]),
                "phase": rec.phase[k],
                "arm_q": np.asarray(rec.arm_q[k], dtype=np.float64).tolist(),
                "hand_q": np.asarray(rec.hand_q[k], dtype=np.float64).tolist(),
                "objects": objects,
            }
        )
    return {
        "format": RECORDING_FORMAT,
        **meta,
        "object_ids": list(rec.object_ids),
        "n_states": len(states),
        "states": states,
    }


def write_json_atomic(path: Path, obj: Any) -> Path:
    """Write ``obj`` as JSON to ``path`` through a temporary file and a rename (never a partial
    file, so an interrupted run leaves either the whole record or none)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(obj, indent=1), encoding="utf-8")
    os.replace(tmp, path)
    return path
