"""Where the grasp gap opens: a benchmark's executed grasps replayed as floating-hand trials.

For every executed run of a benchmark folder (``OUT/runs/*.json``) the planned palm pose and
preshape (the record's ``plan.grasp``) are run again

* (a) ``alone``: as a floating-hand grasp trial (:func:`app.sim.grasp_trials.run_trial`) on the
  pick object alone, at its true pose when the arm's motion began (``outcome.T_world_obj_pick``);
* (b) ``in_scene``: the same trial with the other objects of the scene at their true poses
  (``outcome.T_world_others_start``: ``run_trial``'s ``neighbours``, a list of
  ``(convex_pieces, T_world_obj)``);

and (c) ``arm`` is the run's own executed grasp (``grasp_success``, lifted and held at the end of
the lift); ``arm_carried`` also needs the object still in the hand after the transfer and the
descent (what a trial's success, held through its carry, corresponds to). The trials carry in the
direction of the run's planned transfer (from the grasp's palm position toward the place's) and
turn the way it turns. :func:`summarize_replay` gives each one's success rate with its Wilson
interval and the cross-tabs; the script ``scripts/replay_grasps.py`` runs it all on a benchmark
folder.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from app.bench.stats import wilson_interval
from app.robot.model import HAND_DRIVES

__all__ = [
    "ReplayCase",
    "ReplayResult",
    "TrialSummary",
    "carry_direction",
    "replay_cases",
    "replay_markdown",
    "replay_one",
    "summarize_replay",
]


@dataclass(frozen=True)
class ReplayCase:
    """One executed run's grasp, as the replay needs it.

    Attributes:
        run: the run file's name; scene, method, pick: the record's.
        scene_file: the scene file the run was made from.
        T_world_palm: ``(4, 4)`` the planned palm pose of the grasp; preshape: its spread (rad).
        T_world_obj: ``(4, 4)`` the pick object's true pose when the arm's motion began.
        neighbours: the other objects' true poses then (id -> ``(4, 4)``).
        arm_grasp_success: the executed grasp (c); arm_carried: grasped and still in the hand
            after the transfer and the descent; arm_failure: the run's failure kind.
        p_grasp: the plan's predicted grasp probability F.
        open_flex: the open hand's proximal flex of the plan's grasp (rad; records made before
            plans had their own are the straight hand's).
        carry_heading: direction (rad, about world z) of the planned transfer, grasp palm to
            place palm; carry_turn_sign: +1 when the palm turns counter-clockwise (from above)
            on the way, -1 clockwise.
    """

    run: str
    scene: str
    method: str
    pick: str
    scene_file: Path
    T_world_palm: np.ndarray = field(repr=False)
    preshape: float
    T_world_obj: np.ndarray = field(repr=False)
    neighbours: dict[str, np.ndarray] = field(repr=False)
    arm_grasp_success: bool
    arm_carried: bool
    arm_failure: str
    p_grasp: float | None
    carry_heading: float = 0.0
    carry_turn_sign: float = 1.0
    open_flex: float = HAND_DRIVES.proximal_open


@dataclass(frozen=True)
class TrialSummary:
    """What a floating-hand trial said: success, its reason (``grasp_trials.REASONS``), the
    object's rise (m), the slip in the hand over the carry (m, deg; None when the trial
    reports none) and how far the release moved and turned the object (m, deg; None when the
    release did not run or the record is older)."""

    success: bool
    reason: str
    rise_m: float
    slip_m: float | None = None
    slip_deg: float | None = None
    release_move_m: float | None = None
    release_turn_deg: float | None = None


@dataclass(frozen=True)
class ReplayResult:
    """(a), (b) and (c) of one run; ``in_scene`` is None when the trial takes no neighbours."""

    run: str
    scene: str
    method: str
    alone: TrialSummary
    in_scene: TrialSummary | None
    arm: bool
    arm_carried: bool
    arm_failure: str
    p_grasp: float | None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @staticmethod
    def from_dict(d: dict[str, Any]) -> ReplayResult:
        b = d.get("in_scene")
        return ReplayResult(
            run=d["run"],
            scene=d["scene"],
            method=d["method"],
            alone=TrialSummary(**d["alone"]),
            in_scene=None if b is None else TrialSummary(**b),
            arm=bool(d["arm"]),
            arm_carried=bool(d["arm_carried"]),
            arm_failure=d["arm_failure"],
            p_grasp=d.get("p_grasp"),
        )


def _scene_file(out: Path, rec: dict[str, Any]) -> Path:
    """The run's scene file: as recorded, else ``OUT/scenes/<scene>.yaml`` (a moved folder)."""
    p = Path(rec["scene_file"])
    if p.is_file():
        return p
    q = out / "scenes" / f"{rec['scene']}.yaml"
    if q.is_file():
        return q
    raise FileNotFoundError(f"{rec['scene']}: neither {p} nor {q} exists")


def replay_cases(out: Path, methods: Sequence[str] | None = None) -> list[ReplayCase]:
    """The executed runs of the benchmark folder ``out`` (sorted by run file), optionally of
    ``methods`` only. Runs of another record format are skipped."""
    from app.bench.runner import RUN_FORMAT, RUNS_DIR

    out = Path(out)
    cases = []
    for f in sorted((out / RUNS_DIR).glob("*.json")):
        rec = json.loads(f.read_text(encoding="utf-8"))
        if rec.get("format") != RUN_FORMAT or rec.get("status") != "executed":
            continue
        if methods is not None and rec["method"] not in methods:
            continue
        o, g, pl = rec["outcome"], rec["plan"]["grasp"], rec["plan"]["place"]
        heading, turn = carry_direction(
            np.asarray(g["T_world_palm"], dtype=np.float64),
            np.asarray(pl["T_world_palm"], dtype=np.float64),
        )
        cases.append(
            ReplayCase(
                run=f.name,
                scene=rec["scene"],
                method=rec["method"],
                pick=rec["pick"],
                scene_file=_scene_file(out, rec),
                T_world_palm=np.asarray(g["T_world_palm"], dtype=np.float64),
                preshape=float(g["preshape"]),
                open_flex=float(g.get("open_flex", HAND_DRIVES.proximal_open)),
                T_world_obj=np.asarray(o["T_world_obj_pick"], dtype=np.float64),
                neighbours={
                    k: np.asarray(v, dtype=np.float64) for k, v in o["T_world_others_start"].items()
                },
                arm_grasp_success=bool(rec["grasp_success"]),
                arm_carried=bool(rec["grasp_success"])
                and o["dropped_phase"] not in ("transfer", "descend"),
                arm_failure=rec["failure"],
                p_grasp=rec["p_grasp"],
                carry_heading=heading,
                carry_turn_sign=turn,
            )
        )
    return cases


def carry_direction(T_grasp: np.ndarray, T_place: np.ndarray) -> tuple[float, float]:
    """Heading of the palm's horizontal move and the sign of its turn about world z."""
    d = T_place[:2, 3] - T_grasp[:2, 3]
    heading = math.atan2(float(d[1]), float(d[0])) if np.hypot(*d) > 1e-6 else 0.0
    R = T_place[:3, :3] @ T_grasp[:3, :3].T  # the world-frame rotation of the palm
    turn = math.atan2(float(R[1, 0]), float(R[0, 0]))
    return heading, -1.0 if turn < 0.0 else 1.0


def trial_config_for(case: ReplayCase, base=None):
    """The trial settings of a case: ``base`` (default ``TrialConfig()``) on the scene's table
    height, the hand opening to the case's ``open_flex``."""
    from app.scenes.spec import load_scene
    from app.sim.grasp_trials import TrialConfig

    spec = load_scene(case.scene_file)
    c = base or TrialConfig()
    drives = replace(c.drives, proximal_open=float(case.open_flex))
    return replace(c, table_height=float(spec.table.height), drives=drives)


def case_key(case: ReplayCase, config) -> str:
    """A digest of what a case's trials depend on (its inputs and the trial settings), for the
    per-run cache."""
    h = hashlib.sha256()
    h.update(case.run.encode())
    for a in (case.T_world_palm, case.T_world_obj, *case.neighbours.values()):
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    h.update(
        repr(
            (case.preshape, case.carry_heading, case.carry_turn_sign, sorted(case.neighbours))
        ).encode()
    )
    h.update(repr(config).encode())
    return h.hexdigest()[:16]


def replay_one(case: ReplayCase, config=None, in_scene: bool = True) -> ReplayResult:
    """Run (a) and, unless ``in_scene`` is False, (b) of ``case``; (c) is the record's.

    The objects are the scene file's library objects (their convex pieces and density, as the
    executor builds them).
    """
    from app.objects.library import build_object
    from app.scenes.spec import load_scene
    from app.sim.grasp_trials import run_trial

    spec = load_scene(case.scene_file)
    c = config or trial_config_for(case)
    base_dir = None if spec.source is None else spec.source.parent
    models = {o.id: build_object(o.spec, base_dir=base_dir) for o in spec.objects}
    pick = models[case.pick]

    def trial(neighbours=()) -> TrialSummary:
        t = run_trial(
            pick.collision,
            case.T_world_obj,
            case.T_world_palm,
            case.preshape,
            c,
            object_density=pick.density,
            carry_heading=case.carry_heading,
            carry_turn_sign=case.carry_turn_sign,
            neighbours=neighbours,
        )
        ran = bool(t.release_ran)
        return TrialSummary(
            bool(t.success),
            str(t.reason),
            float(t.rise_m),
            float(t.slip_m),
            float(t.slip_deg),
            float(t.release_move_m) if ran else None,
            float(t.release_turn_deg) if ran else None,
        )

    alone = trial()
    b = None
    if in_scene:
        b = trial([(models[k].collision, T) for k, T in sorted(case.neighbours.items())])
    return ReplayResult(
        run=case.run,
        scene=case.scene,
        method=case.method,
        alone=alone,
        in_scene=b,
        arm=case.arm_grasp_success,
        arm_carried=case.arm_carried,
        arm_failure=case.arm_failure,
        p_grasp=case.p_grasp,
    )


# --------------------------------------------------------------------------------------------
# Summary
# --------------------------------------------------------------------------------------------


def _rate(xs: Sequence[bool]) -> dict[str, Any]:
    k, n = sum(bool(x) for x in xs), len(xs)
    return {"n": n, "successes": k, "rate": k / n if n else None, "ci95": wilson_interval(k, n)}


def _crosstab(xs: Sequence[bool], ys: Sequence[bool]) -> dict[str, dict[str, int]]:
    """``{x: {y: count}}`` with keys ``success`` / ``failure``."""
    out = {a: {b: 0 for b in ("success", "failure")} for a in ("success", "failure")}
    for x, y in zip(xs, ys, strict=True):
        out["success" if x else "failure"]["success" if y else "failure"] += 1
    return out


def _group(results: Sequence[ReplayResult]) -> dict[str, Any]:
    a = [r.alone.success for r in results]
    c = [r.arm for r in results]
    with_b = [r for r in results if r.in_scene is not None]
    d: dict[str, Any] = {
        "runs": len(results),
        "alone": _rate(a),
        "in_scene": _rate([r.in_scene.success for r in with_b]) if with_b else None,
        "arm": _rate(c),
        "arm_carried": _rate([r.arm_carried for r in results]),
        "alone_x_arm": _crosstab(a, c),
        "alone_x_arm_carried": _crosstab(a, [r.arm_carried for r in results]),
    }
    if with_b:
        b = [r.in_scene.success for r in with_b]
        d["in_scene_x_arm"] = _crosstab(b, [r.arm for r in with_b])
        d["alone_x_in_scene"] = _crosstab([r.alone.success for r in with_b], b)
    # the executed failures: what the lone hand said about each; and every executed run (the
    # grasp held or not), where a trial's release and the arm's placement can be compared
    d["arm_failure_x_alone_reason"] = _kind_x_reason(r for r in results if not r.arm)
    d["failure_x_alone_reason"] = _kind_x_reason(results)
    return d


def _kind_x_reason(results: Iterable[ReplayResult]) -> dict[str, dict[str, int]]:
    """``{the run's failure kind: {the lone trial's reason: count}}``."""
    t: dict[str, dict[str, int]] = {}
    for r in results:
        row = t.setdefault(r.arm_failure, {})
        row[r.alone.reason] = row.get(r.alone.reason, 0) + 1
    return t


def summarize_replay(results: Iterable[ReplayResult]) -> dict[str, Any]:
    """Per method and for all runs: the success rates of (a) ``alone``, (b) ``in_scene`` (None
    when not run), (c) ``arm`` and ``arm_carried`` (``{n, successes, rate, ci95}``), the
    cross-tabs ``alone_x_arm``, ``alone_x_arm_carried``, ``in_scene_x_arm``,
    ``alone_x_in_scene`` (``{row: {column: count}}``, rows the first), and for the executed
    grasp failures (``arm_failure_x_alone_reason``) and for every executed run
    (``failure_x_alone_reason``) the run's failure kind against the lone trial's reason."""
    results = list(results)
    methods = sorted({r.method for r in results})
    return {
        "all": _group(results),
        "methods": {m: _group([r for r in results if r.method == m]) for m in methods},
    }


def _fmt_rate(d: dict[str, Any] | None) -> str:
    if d is None:
        return "not run"
    if not d["n"]:
        return "-"
    lo, hi = d["ci95"]
    return f"{d['successes']}/{d['n']} = {100 * d['rate']:.0f} % [{100 * lo:.0f}, {100 * hi:.0f}]"


def _fmt_tab(name_x: str, name_y: str, t: dict[str, dict[str, int]]) -> list[str]:
    return [
        f"| {name_x} \\ {name_y} | success | failure |",
        "|---|---:|---:|",
        f"| success | {t['success']['success']} | {t['success']['failure']} |",
        f"| failure | {t['failure']['success']} | {t['failure']['failure']} |",
        "",
    ]


def _fmt_kinds(title: str, t: dict[str, dict[str, int]]) -> list[str]:
    """A ``## title`` table of ``{failure kind: {trial reason: count}}`` (nothing when empty)."""
    if not t:
        return []
    reasons = sorted({k for row in t.values() for k in row})
    lines = [
        f"## {title}",
        "",
        "| failure kind | " + " | ".join(reasons) + " |",
        "|---|" + "---:|" * len(reasons),
    ]
    for kind, row in sorted(t.items()):
        lines.append(f"| {kind} | " + " | ".join(str(row.get(k, 0)) for k in reasons) + " |")
    return [*lines, ""]


def replay_markdown(summary: dict[str, Any]) -> str:
    """The replay's report: the rates table with Wilson 95 % intervals and the cross-tabs."""
    lines = [
        "# Executed grasps replayed as floating-hand trials",
        "",
        "(a) the same palm pose and preshape as a floating-hand trial on the object alone, "
        "(b) the same in its scene (neighbours at their true poses), (c) executed by the arm "
        "(lifted and held at the end of the lift), (c') the arm's grasp still in the hand after "
        "the transfer and the descent. A trial's success is held through its carry. "
        "Brackets: Wilson 95 % intervals.",
        "",
        "| runs | (a) alone | (b) in scene | (c) arm | (c') arm, carried |",
        "|---|---:|---:|---:|---:|",
    ]
    groups = {"all": summary["all"], **summary["methods"]}
    for name, g in groups.items():
        lines.append(
            f"| {name} ({g['runs']}) | {_fmt_rate(g['alone'])} | {_fmt_rate(g['in_scene'])} | "
            f"{_fmt_rate(g['arm'])} | {_fmt_rate(g['arm_carried'])} |"
        )
    g = summary["all"]
    lines += ["", "## Cross-tabs (all runs; rows the first, columns the second)", ""]
    lines += _fmt_tab("(a) alone", "(c) arm", g["alone_x_arm"])
    lines += _fmt_tab("(a) alone", "(c') arm, carried", g["alone_x_arm_carried"])
    if "in_scene_x_arm" in g:
        lines += _fmt_tab("(b) in scene", "(c) arm", g["in_scene_x_arm"])
        lines += _fmt_tab("(a) alone", "(b) in scene", g["alone_x_in_scene"])
    lines += _fmt_kinds(
        "Executed grasp failures: the run's failure kind against the lone trial's reason",
        g["arm_failure_x_alone_reason"],
    )
    lines += _fmt_kinds(
        "Every executed run: its failure kind against the lone trial's reason",
        g.get("failure_x_alone_reason", {}),
    )
    return "\n".join(lines)
