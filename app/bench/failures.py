"""Why a benchmark run failed: one failure kind per run, from the execution's typed facts.

Every run gets exactly one of :data:`FAILURE_KINDS`. A run that did not execute:

* ``infeasible``: no feasible plan (the planner found none, no start could be made, or the scene
  could not be perceived; an error while perceiving or planning counts here too);
* ``no_motion``: a feasible plan but no collision-free motion (or an error while building or
  starting the motion's execution).

An executed run is ``none`` when it succeeded (grasped, placed, collision-free, nothing else
moved: :attr:`app.sim.executor.ExecutionOutcome.success`); otherwise it is *the first thing that
went wrong in time*. The events and the time each is known at (seconds since the motion started):

* ``arm_collision`` / ``held_object_collision``: the first colliding contact
  (:attr:`~app.sim.executor.ExecutionOutcome.first_collision`, at its ``t_first``): a robot link
  (arm or hand) pressing on anything but the pick object, or the carried object touching
  anything, in the phases where that is a collision. A contact of the carried object with the
  table or the ground in the phase at whose end it was found out of the hand is where it fell,
  part of the drop, not a collision that came first;
* ``not_lifted``: the object did not rise ``lift_success_m`` by the end of lift;
  ``dropped_in_lift``: it rose but was not held near the palm at the end of lift (both at the end
  of the ``lift`` phase);
* ``dropped_in_transfer``: held after the lift, found out of the hand at the end of
  ``transfer`` or ``descend`` (the carry; at the end of that phase);
* ``toppled`` (tilt beyond tolerance), then ``placed_off_target`` (position, yaw or height
  beyond tolerance: an object the open hand did not let go of and carried off ends above its
  place, :attr:`~app.sim.executor.ExecutionOutcome.released`), then ``other_object_moved``
  (another object moved beyond tolerance): judged at the end, in this order (a toppled object
  is usually also off target; a neighbour's motion has no time of its own).

Whether a ``toppled`` or ``placed_off_target`` run is the *release's* (:func:`release_failure`):
the check that failed held when the hand began to open (upright:
:attr:`~app.sim.executor.ExecutionOutcome.upright_at_open`; position and yaw:
:attr:`~app.sim.executor.ExecutionOutcome.on_target_at_open`), so the opening fingers or the
retreat toppled or moved it (a finger stopped while opening, which the retreat's back-off did
not free, drags it off or lifts it: :attr:`~app.sim.executor.ExecutionOutcome.fingers_blocked`,
:attr:`~app.sim.executor.ExecutionOutcome.release_backoff`).

Events at the same time go in the order listed (a collision before the grasp verdict at the end
of lift). The facts are the outcome's fields, never its reason text.
"""

from __future__ import annotations

import math
from typing import Literal, get_args

from app.sim.executor import ExecutionOutcome

__all__ = ["FAILURE_KINDS", "FailureKind", "classify_failure", "release_failure", "run_failure"]

FailureKind = Literal[
    "none",
    "infeasible",
    "no_motion",
    "not_lifted",
    "dropped_in_lift",
    "dropped_in_transfer",
    "arm_collision",
    "held_object_collision",
    "placed_off_target",
    "toppled",
    "other_object_moved",
]
#: Every failure kind, in the order of a run's life (the report's column order).
FAILURE_KINDS: tuple[FailureKind, ...] = get_args(FailureKind)

#: Bodies a dropped object lands on.
_FLOOR_BODIES = ("table", "ground")
#: Phases whose drop counts as ``dropped_in_transfer`` (the carry).
_CARRY_PHASES = ("transfer", "descend")


def _phase_end(outcome: ExecutionOutcome, phase: str) -> float:
    for p in outcome.phases:
        if p.phase == phase:
            return float(p.sim_end_s)
    return math.inf


def classify_failure(outcome: ExecutionOutcome) -> FailureKind:
    """The failure kind of an executed run (``"none"`` when it succeeded); see the module
    docstring for the precedence."""
    if outcome.success:
        return "none"
    end = float(outcome.sim_time_s)
    # (time, rank among events at the same time, kind)
    events: list[tuple[float, int, FailureKind]] = []
    grasped = outcome.lifted and outcome.held_after_lift
    drop_phase = outcome.dropped_phase
    if not outcome.lifted:
        events.append((_phase_end(outcome, "lift"), 1, "not_lifted"))
    elif not outcome.held_after_lift or drop_phase == "lift":
        events.append((_phase_end(outcome, "lift"), 1, "dropped_in_lift"))
    elif drop_phase in _CARRY_PHASES:
        events.append((_phase_end(outcome, drop_phase), 1, "dropped_in_transfer"))
    for x in sorted(outcome.collisions, key=lambda x: x.t_first):
        fell = x.kind == "held_object" and x.phase == drop_phase and x.body in _FLOOR_BODIES
        if not fell:
            kind: FailureKind = (
                "held_object_collision" if x.kind == "held_object" else "arm_collision"
            )
            events.append((float(x.t_first), 0, kind))
            break
    if grasped and not outcome.upright:
        events.append((end, 2, "toppled"))
    elif grasped and not outcome.on_target:
        events.append((end, 3, "placed_off_target"))
    if not outcome.others_undisturbed:
        events.append((end, 4, "other_object_moved"))
    if not events:  # not a success, yet no failed check: the outcome contradicts itself
        raise ValueError("an unsuccessful outcome without any failed check")
    return min(events)[2]


def run_failure(status: str, outcome: ExecutionOutcome | None, stage: str) -> FailureKind:
    """The failure kind of a benchmark run from its status, its outcome (None unless it
    executed) and the stage it reached (``perceive``, ``plan``, ``motion``, ``simulate``)."""
    if outcome is not None:
        return classify_failure(outcome)
    if status in ("infeasible", "perception_failed"):
        return "infeasible"
    if status == "no_motion":
        return "no_motion"
    if status == "error":
        return "infeasible" if stage in ("perceive", "plan") else "no_motion"
    raise ValueError(f"a run with status {status!r} and no outcome")


def release_failure(
    failure: str, on_target_at_open: bool | None, upright_at_open: bool | None
) -> bool:
    """Whether a run's failure is the release's: it toppled although it was upright when the
    hand began to open, or ended off target although its position and yaw were on target then
    (None: no descent, never)."""
    if failure == "toppled":
        return bool(upright_at_open)
    return failure == "placed_off_target" and bool(on_target_at_open)
