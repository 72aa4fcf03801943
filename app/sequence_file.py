"""The task file (what to rearrange) and the sequence plan file (JSON, ``format:
"pnp-sequence/2"``), with the commit gate of a sequence.

Task file (YAML or JSON)::

    order: auto            # or given (optional, default auto)
    tasks:
      - {pick: {index: 2}, target: [0.55, -0.20, 0.0], alpha: 10}
      - {pick: {point: [0.60, 0.10, 0.05]}, target: [0.50, 0.15, 1.57], alpha: 10}

Sequence plan fields::

    format          "pnp-sequence/2"
    scene, scene_kind, capture_digest, seed
    request         the task file's document (tasks, order)
    order           the task numbers in planning order; needed_order, conflicts, dependencies
    steps           per planned task, in order: {step, task, pick, pick_id, request, result,
                    T_move, motion | null, motion_reason}
    feasible        every task has a feasible plan and a motion
    created         ISO 8601 UTC timestamp
    content_hash    sha256 of the canonical JSON of every other field (as a plan file's)

The commit gate: :func:`check_commit` accepts a sequence only when its content still matches
its hash and a simulation of exactly that hash (:class:`SequenceSimulation`) succeeded;
:func:`commit_sequence` then runs it task by task on the driver with the limit guard
(:func:`app.drivers.base.execute_sequence`). A sequence that changed in any field (a task, the
order, a motion) has another hash and is refused.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from app.errors import InputError, PnpError
from app.plan_file import _motion_doc, content_hash

__all__ = [
    "SEQUENCE_FORMAT",
    "SequenceCommitRefused",
    "SequenceSimulation",
    "check_commit",
    "commit_sequence",
    "read_sequence",
    "read_task_file",
    "sequence_document",
    "sequence_motions",
    "write_sequence",
]

SEQUENCE_FORMAT = "pnp-sequence/2"


class SequenceCommitRefused(PnpError):
    """The sequence may not go to the robot (no passed simulation of this exact content)."""


def read_task_file(path: str | Path, config=None):
    """Read and validate a task file (``.yaml`` / ``.yml`` / ``.json``) ->
    :class:`app.planning.rearrange.TaskSequence`.

    Raises:
        InputError: unreadable file, bad YAML/JSON, or the first invalid field (``tasks[i]...``).
    """
    from app.planning.rearrange import parse_sequence

    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise InputError("tasks", f"cannot read task file {p}: {exc.strerror}") from None
    if p.suffix.lower() == ".json":
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InputError(
                "tasks", f"{p} is not valid JSON: {exc.msg} (line {exc.lineno})"
            ) from None
    elif p.suffix.lower() in (".yaml", ".yml"):
        import yaml

        try:
            doc = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise InputError("tasks", f"{p} is not valid YAML: {exc}".splitlines()[0]) from None
    else:
        raise InputError("tasks", f"a task file ends in .yaml, .yml or .json, got {p.name!r}")
    return parse_sequence(doc, config)


def sequence_document(
    *,
    scene: str,
    scene_kind: str,
    capture_digest: str,
    seed: int,
    sequence,
    plan,
    pick_ids: list[str | None],
    created: str | None = None,
) -> dict:
    """The sequence plan file's document (with ``content_hash``).

    Args:
        sequence: the :class:`~app.planning.rearrange.TaskSequence` asked for.
        plan: its :class:`~app.planning.rearrange.SequencePlan`.
        pick_ids: per perceived object, the scene object id (:func:`app.pipeline.object_ids`).
    """
    steps = []
    for s in plan.steps:
        r = s.result
        if r is None:
            steps.append(
                {
                    "step": int(s.step),
                    "task": int(s.task),
                    "pick": int(s.request.pick),
                    "pick_id": pick_ids[s.request.pick],
                    "request": None,
                    "result": None,
                    "T_move": None,
                    "motion": None,
                    "motion_reason": s.reason,
                }
            )
            continue
        motion_ok = s.motion is not None and bool(s.motion.success)
        steps.append(
            {
                "step": int(s.step),
                "task": int(s.task),
                "pick": int(s.request.pick),
                "pick_id": pick_ids[s.request.pick],
                "request": {
                    "method": r.method,
                    "target": [float(r.target.x), float(r.target.y), float(r.target.yaw)],
                    "alpha": float(r.alpha),
                },
                "result": r.summary(),
                "T_move": np.asarray(s.T_move, dtype=np.float64).tolist(),
                "motion": _motion_doc(s.motion.motion) if motion_ok else None,
                "motion_reason": ""
                if motion_ok
                else (s.motion.reason if s.motion is not None else r.reason or "no motion built"),
            }
        )
    summary = plan.summary()
    doc = {
        "format": SEQUENCE_FORMAT,
        "scene": str(scene),
        "scene_kind": str(scene_kind),
        "capture_digest": str(capture_digest),
        "seed": int(seed),
        "request": sequence.to_dict(),
        "order": summary["order"],
        "needed_order": summary["needed_order"],
        "dependencies": summary["dependencies"],
        "conflicts": summary["conflicts"],
        "steps": steps,
        "feasible": bool(plan.feasible),
        "created": created or datetime.now(UTC).isoformat(timespec="seconds"),
    }
    doc["content_hash"] = content_hash(doc)
    return doc


def write_sequence(path: str | Path, doc: dict) -> Path:
    """Write ``doc`` (from :func:`sequence_document`) as JSON atomically; the path."""
    from app.bench.records import write_json_atomic

    return write_json_atomic(Path(path), doc)


def read_sequence(path: str | Path) -> dict:
    """Read a sequence plan file; refuse another format or a content that no longer matches
    its hash ("modified").

    Raises:
        InputError: unreadable, not a sequence plan, or modified (``content_hash``).
    """
    p = Path(path)
    try:
        doc = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError("sequence", f"cannot read sequence plan {p}: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != SEQUENCE_FORMAT:
        raise InputError("format", f"{p} is not a {SEQUENCE_FORMAT} sequence plan")
    if content_hash(doc) != doc.get("content_hash"):
        raise InputError(
            "content_hash",
            f"{p} was modified after it was written (its content no longer matches "
            "content_hash); plan the sequence again instead of editing it",
        )
    return doc


def sequence_motions(doc: Mapping) -> list:
    """The steps' motions (:class:`app.types.PickPlaceMotion`), in order.

    Raises:
        InputError: a step without a motion (``steps[k].motion``, with its reason).
    """
    from app.plan_file import PLAN_FORMAT, _from_doc

    out = []
    for k, s in enumerate(doc.get("steps", [])):
        if s.get("motion") is None:
            raise InputError(
                f"steps[{k}].motion",
                f"task {s.get('task')} has no motion: {s.get('motion_reason')}",
            )
        # The plan file's reader validates a motion document; reuse it on a one-step plan.
        plan = _from_doc(
            {
                "format": PLAN_FORMAT,
                "scene": doc.get("scene"),
                "scene_kind": doc.get("scene_kind"),
                "capture_digest": doc.get("capture_digest"),
                "pick_id": s.get("pick_id"),
                "request": s["request"],
                "result": s["result"],
                "T_move": s["T_move"],
                "motion": s["motion"],
                "motion_reason": "",
                "created": doc.get("created", ""),
                "content_hash": "",
            },
            None,
        )
        out.append(plan.motion)
    return out


@dataclass(frozen=True)
class SequenceSimulation:
    """A finished simulation of a sequence: the content hash it ran and whether it succeeded
    (:attr:`app.sim.executor.SequenceOutcome.success`)."""

    content_hash: str
    success: bool


def check_commit(doc: Mapping, simulations: Iterable[SequenceSimulation]) -> str:
    """The commit gate: ``doc``'s content hash when that exact content passed a simulation.

    Raises:
        SequenceCommitRefused: the content does not match its hash (modified), the sequence is
            not feasible, or no simulation of this hash succeeded (the message says which).
    """
    h = content_hash(dict(doc))
    if h != doc.get("content_hash"):
        raise SequenceCommitRefused(
            "commit refused: the sequence's content does not match its content_hash (it was "
            "modified after planning); plan and simulate it again"
        )
    if not doc.get("feasible"):
        raise SequenceCommitRefused(
            f"commit refused: sequence {h[:12]} is not feasible (a task has no plan or motion)"
        )
    sims = [s for s in simulations if s.content_hash == h]
    if not any(s.success for s in sims):
        why = "its simulation did not succeed" if sims else "it has not passed a simulation"
        raise SequenceCommitRefused(
            f"commit refused: sequence {h[:12]} cannot go to the robot because {why}; simulate "
            "exactly this sequence first and commit only after a success"
        )
    return h


def commit_sequence(
    driver,
    doc: Mapping,
    simulations: Iterable[SequenceSimulation],
    on_progress=None,
    *,
    guard=None,
):
    """Gate ``doc`` (:func:`check_commit`), then run its motions task by task on ``driver``
    with the limit guard (:func:`app.drivers.base.execute_sequence`) -> the DriverResults.

    Raises:
        SequenceCommitRefused: the gate refused (nothing moved).
        LimitViolation / InputError: a motion breaks a limit (nothing moved).
    """
    from app.drivers.base import execute_sequence

    check_commit(doc, simulations)
    return execute_sequence(driver, sequence_motions(doc), on_progress, guard=guard)
