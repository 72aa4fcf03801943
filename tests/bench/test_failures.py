"""Tests of app/bench/failures.py: one failure kind per run, the first thing that went wrong.

The outcomes are built by hand from the executor's dataclasses (a real execution's kinds are
checked in tests/sim/test_executor.py).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from app.bench.failures import FAILURE_KINDS, classify_failure, release_failure, run_failure
from app.sim.executor import SETTLE_PHASE, ExecutionContact, ExecutionOutcome, PhaseTiming
from app.types import MOTION_PHASES

#: One second per phase, then half a second of settling.
PHASES = [PhaseTiming(p, float(i), float(i + 1), 0.1) for i, p in enumerate(MOTION_PHASES)]
PHASES.append(PhaseTiming(SETTLE_PHASE, float(len(MOTION_PHASES)), len(MOTION_PHASES) + 0.5, 0.1))


def _t(phase: str, frac: float = 0.5) -> float:
    """A time inside ``phase``."""
    p = next(p for p in PHASES if p.phase == phase)
    return p.sim_start_s + frac * (p.sim_end_s - p.sim_start_s)


def _end(phase: str) -> float:
    return next(p for p in PHASES if p.phase == phase).sim_end_s


def _good() -> ExecutionOutcome:
    """A successful execution."""
    return ExecutionOutcome(
        grasp_success=True,
        place_success=True,
        collision_free=True,
        others_undisturbed=True,
        lift_m=0.12,
        position_error_m=0.005,
        yaw_error_deg=1.0,
        tilt_deg=1.0,
        max_other_displacement_m=0.0,
        other_displacements_m={"tower": 0.0},
        contacts=[],
        phases=PHASES,
        T_world_obj_pick=np.eye(4),
        T_world_obj_predicted=np.eye(4),
        T_world_obj_final=np.eye(4),
        sim_time_s=PHASES[-1].sim_end_s,
        lifted=True,
        held_after_lift=True,
        on_target=True,
        upright=True,
    )


def _with(out: ExecutionOutcome, **kw) -> ExecutionOutcome:
    """``out`` with fields changed, the summary flags kept consistent with the facts."""
    out = dataclasses.replace(out, **kw)
    grasp = out.lifted and out.held_after_lift
    return dataclasses.replace(
        out,
        grasp_success=grasp,
        place_success=grasp and out.on_target and out.upright,
        collision_free=not any(c.collision for c in out.contacts),
    )


def _hit(phase: str, frac: float = 0.5, link: str = "lbr_iiwa_link_5", body: str = "tower"):
    return ExecutionContact(phase, link, body, 0.1, _t(phase, frac), True, "robot")


def _held_hit(phase: str, frac: float = 0.5, body: str = "tower"):
    return ExecutionContact(phase, "box", body, 0.1, _t(phase, frac), True, "held_object")


def _cases() -> dict[str, tuple[str, ExecutionOutcome]]:
    g = _good()
    not_lifted = _with(g, lifted=False, lift_m=0.01, on_target=False)
    return {
        "success": ("none", g),
        "not lifted": ("not_lifted", not_lifted),
        "not lifted, then a hit in transfer": (
            "not_lifted",
            _with(not_lifted, contacts=[_hit("transfer")]),
        ),
        "hit while approaching, then not lifted": (
            "arm_collision",
            _with(not_lifted, contacts=[_hit("approach")]),
        ),
        "a hand link hits the table during lift": (
            "arm_collision",
            _with(g, contacts=[_hit("lift", link="reflex_thumb_distal", body="table")]),
        ),
        "rose, not held at the end of lift": (
            "dropped_in_lift",
            _with(g, held_after_lift=False, dropped_phase="lift", on_target=False),
        ),
        "out of the hand at the end of transfer, fell on the table": (
            "dropped_in_transfer",
            _with(
                g,
                dropped_phase="transfer",
                on_target=False,
                contacts=[_held_hit("transfer", body="table")],
            ),
        ),
        "out of the hand at the end of descend": (
            "dropped_in_transfer",
            _with(g, dropped_phase="descend", on_target=False),
        ),
        "knocked out of the hand by a neighbour": (
            "held_object_collision",
            _with(g, dropped_phase="transfer", on_target=False, contacts=[_held_hit("transfer")]),
        ),
        "carried object scrapes the table, still held": (
            "held_object_collision",
            _with(g, contacts=[_held_hit("transfer", body="table")]),
        ),
        "toppled at the release (also off target)": (
            "toppled",
            _with(g, upright=False, tilt_deg=80.0, on_target=False, position_error_m=0.06),
        ),
        "off target": ("placed_off_target", _with(g, on_target=False, position_error_m=0.05)),
        "a neighbour moved": (
            "other_object_moved",
            _with(g, others_undisturbed=False, max_other_displacement_m=0.05),
        ),
        "off target and a neighbour moved": (
            "placed_off_target",
            _with(g, on_target=False, others_undisturbed=False),
        ),
        "placed, then the arm hits a neighbour while retreating": (
            "arm_collision",
            _with(g, contacts=[_hit("retreat")], others_undisturbed=False),
        ),
    }


@pytest.mark.parametrize("name", list(_cases()))
def test_classify_failure_takes_the_first_thing_that_went_wrong(name: str) -> None:
    want, outcome = _cases()[name]
    assert classify_failure(outcome) == want


def test_every_kind_has_a_case_and_kinds_are_fixed() -> None:
    assert FAILURE_KINDS == (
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
    )
    seen = {kind for kind, _ in _cases().values()}
    seen |= {run_failure("infeasible", None, "plan"), run_failure("no_motion", None, "motion")}
    assert seen == set(FAILURE_KINDS)


def test_a_collision_at_the_lift_verdict_comes_first() -> None:
    g = _good()
    # the hit is seen exactly when the lift ends: the collision is listed first
    hit = dataclasses.replace(_hit("lift"), t_first=_end("lift"))
    out = _with(g, lifted=False, contacts=[hit])
    assert classify_failure(out) == "arm_collision"
    # one step after the end of the lift the grasp verdict was first
    late = dataclasses.replace(hit, phase="transfer", t_first=_end("lift") + 1e-3)
    assert classify_failure(_with(g, lifted=False, contacts=[late])) == "not_lifted"


def test_non_colliding_contacts_do_not_count() -> None:
    touch = dataclasses.replace(_hit("close"), collision=False)
    assert classify_failure(_with(_good(), contacts=[touch])) == "none"
    g = _with(_good(), on_target=False, contacts=[touch])
    assert classify_failure(g) == "placed_off_target"


def test_runs_that_did_not_execute() -> None:
    assert run_failure("infeasible", None, "plan") == "infeasible"
    assert run_failure("perception_failed", None, "perceive") == "infeasible"
    assert run_failure("no_motion", None, "motion") == "no_motion"
    assert run_failure("error", None, "plan") == "infeasible"
    assert run_failure("error", None, "motion") == "no_motion"
    assert run_failure("error", None, "simulate") == "no_motion"
    assert run_failure("executed", _good(), "simulate") == "none"
    with pytest.raises(ValueError, match="no outcome"):
        run_failure("executed", None, "simulate")


def test_a_contradictory_outcome_is_refused() -> None:
    bad = dataclasses.replace(_good(), grasp_success=False)  # no failed check behind it
    with pytest.raises(ValueError, match="without any failed check"):
        classify_failure(bad)


@pytest.mark.parametrize(
    ("failure", "on_target_at_open", "upright_at_open", "expected"),
    [
        ("placed_off_target", True, True, True),  # put down on target, moved by the release
        ("placed_off_target", True, False, True),  # held tilted, landed upright, dragged off
        ("placed_off_target", False, True, False),  # already off target when the hand opened
        ("toppled", False, True, True),  # upright at the opening, toppled by the release
        ("toppled", True, False, False),  # already tilted in the hand
        ("toppled", None, None, False),  # no descent: nothing to say about a release
        ("not_lifted", True, True, False),
        ("none", True, True, False),
        ("other_object_moved", True, True, False),
    ],
)
def test_a_release_failure_is_a_check_that_failed_at_the_end_and_held_at_the_opening(
    failure: str, on_target_at_open: bool | None, upright_at_open: bool | None, expected: bool
) -> None:
    assert release_failure(failure, on_target_at_open, upright_at_open) is expected
