"""The benchmark end to end on 3 generated scenes (small planner budget, 1 worker), resume."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from app.bench.failures import FAILURE_KINDS
from app.bench.runner import (
    RUN_FORMAT,
    BenchConfig,
    RunTimes,
    confidence_split,
    executed_hold,
    load_scene_dir,
    run_benchmark,
    run_file,
    run_time_summary,
    summarize,
    write_scenes,
)
from app.bench.scenes import generate_scenes
from app.cli import main as pnp_main
from app.errors import InputError, PnpError
from app.planning.grasp_model import GraspModel
from app.planning.optim import ALConfig, LBFGSConfig
from app.planning.planner import PlannerConfig
from app.sim.grasp_trials import REASONS, TrialConfig

METHODS = ("joint", "sequential", "sampling")
SUMMARY_FIELDS = {
    "runs",
    "grasp_success_rate",
    "place_success_rate",
    "success_rate",
    "mean_p_place",
    "mean_p_place_success",
    "median_plan_time_s",
    "n_feasible",
    "n_motion",
    "n_executed",
    "n_errors",
    "failures",
    "grasp_success_ci95",
    "place_success_ci95",
    "grasp_auc",
    "grasp_ece",
    "n_grasp_scored",
    "hold_auc",
    "hold_ece",
    "n_held",
    "paired",
}
RUN_FIELDS = {
    "format",
    "scene",
    "scene_file",
    "method",
    "seed",
    "alpha",
    "target",
    "pick",
    "status",
    "grasp_success",
    "place_success",
    "success",
    "p_place",
    "p_grasp",
    "plan_time_s",
    "plan",
    "motion",
    "outcome",
    "reason",
    "error",
    "timings",
    "failure",
}


#: The fixture's caution level (not the default: the benchmark must use its planner's).
CAUTION = 0.5


def _small_planner() -> PlannerConfig:
    return PlannerConfig(
        n_starts=8,
        n_grasp_samples=128,
        al=ALConfig(outer_iterations=2, inner=LBFGSConfig(max_iterations=5)),
        caution_p_grasp=CAUTION,
    )


@pytest.fixture(scope="module")
def weights(tmp_path_factory) -> Path:
    """The shipped weights when present, else a freshly initialised (untrained) model's."""
    from app.bench.runner import default_weights_path

    if default_weights_path().is_file():
        return default_weights_path()
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("weights") / "untrained.pt"
    GraspModel().save(path)
    return path


@pytest.fixture(scope="module")
def bench(tmp_path_factory, weights):
    out = tmp_path_factory.mktemp("bench")
    paths = write_scenes(generate_scenes(3, seed=0), out / "scenes")
    config = BenchConfig(workers=1, weights=weights, planner=_small_planner(), progress=False)
    seen: list[dict] = []
    summary = run_benchmark(paths, out, config, on_run=seen.append)
    return out, paths, config, summary, seen


def test_every_run_is_stored_with_every_field(bench) -> None:
    out, _paths, _config, summary, seen = bench
    assert len(seen) == 9 and summary.runs_run == 9 and summary.runs_resumed == 0
    files = sorted((out / "runs").glob("*.json"))
    assert len(files) == 9
    for f in files:
        rec = json.loads(f.read_text())
        assert RUN_FIELDS <= set(rec), RUN_FIELDS - set(rec)
        assert rec["format"] == RUN_FORMAT
        assert rec["method"] in METHODS
        assert rec["status"] in ("executed", "infeasible", "no_motion", "perception_failed")
        assert rec["error"] is None or rec["status"] == "perception_failed", rec["error"]
        assert rec["timings"]["total"] > 0
        assert rec["failure"] in FAILURE_KINDS
        assert (rec["failure"] == "none") == rec["success"], (rec["failure"], rec["reason"])
        if rec["status"] == "infeasible":
            assert rec["failure"] == "infeasible"
        if rec["status"] == "no_motion":
            assert rec["failure"] == "no_motion"
        if rec["status"] != "perception_failed":
            assert rec["plan_time_s"] > 0
        if rec["plan"] is not None:
            assert 0.0 <= rec["p_place"] <= 1.0
            assert rec["plan"]["method"] == rec["method"]
        if rec["status"] == "infeasible":
            assert rec["plan"] is None or not rec["plan"]["feasible"]
            assert rec["motion"] is None and rec["reason"].startswith("plan: ")
        if rec["status"] == "no_motion":
            assert rec["plan"]["feasible"] and not rec["motion"]["ok"] and rec["motion"]["reason"]
        if rec["motion"] is not None:  # the seconds it took to build, step by step
            steps = {k: v for k, v in rec["motion"]["timings"].items() if k != "total"}
            assert sum(steps.values()) == pytest.approx(rec["motion"]["time_s"])
            # the plan's motion, or an alternative's after the plans before had none
            alt = rec["motion"]["alternative"]
            assert alt == (len(rec["motion"]["tried"]) if rec["motion"]["ok"] else None)
        if rec["status"] == "executed":
            o = rec["outcome"]
            for k in (
                "grasp_success",
                "place_success",
                "position_error_m",
                "yaw_error_deg",
                "max_other_displacement_m",
                "contacts",
                "reason",
                "sim_time_s",
                "wall_time_s",
                "real_time_factor",
            ):
                assert k in o
            assert rec["grasp_success"] == o["grasp_success"]
            assert rec["failure"] not in ("infeasible", "no_motion")
            assert rec["grasp_success"] == (o["lifted"] and o["held_after_lift"])
            # the in-hand shift from the grasp to the end of the transfer, when held that long
            held_through = o["grasp_success"] and o["dropped_phase"] != "transfer"
            assert (o["grasp_shift_m"] is not None) == held_through
            if held_through:
                assert o["grasp_shift_m"] >= 0.0 and 0.0 <= o["grasp_shift_deg"] <= 180.0
            if not o["lifted"]:
                assert rec["failure"] in ("not_lifted", "arm_collision")
            # the release: where the object was when the hand began to open, what moved it
            assert isinstance(o["on_target_at_open"], bool)
            assert isinstance(o["upright_at_open"], bool)
            assert o["release_shift_m"] >= 0.0 and -180.0 <= o["release_turn_deg"] <= 180.0
            assert set(o["fingers_blocked"]) <= {1, 2, 3}
            # what the grasp replay needs: the planned palm pose and preshape, the true poses
            assert len(rec["plan"]["grasp"]["T_world_palm"]) == 4
            assert 0.0 <= rec["plan"]["grasp"]["preshape"] <= 1.5708
            assert len(o["T_world_obj_pick"]) == 4
            assert set(o["T_world_others_start"]) == set(o["other_displacements_m"])
            assert rec["pick"] not in o["T_world_others_start"]
            assert all(c["kind"] in ("robot", "held_object") for c in o["contacts"])
        else:
            # Not executed: a failure of both grasp and place.
            assert not rec["grasp_success"] and not rec["place_success"]


def test_summary_json_and_report(bench) -> None:
    out, _paths, _config, _summary, seen = bench
    d = json.loads((out / "summary.json").read_text())
    assert set(d["methods"]) == set(METHODS)
    for m, s in d["methods"].items():
        assert SUMMARY_FIELDS <= set(s)
        assert s["runs"] == 3
        assert 0.0 <= s["place_success_rate"] <= s["grasp_success_rate"] <= 1.0
        mine = [r for r in seen if r["method"] == m]
        n_grasped = sum(r["grasp_success"] for r in mine)
        assert s["grasp_success_rate"] == pytest.approx(n_grasped / 3)
        # every kind counted, zeros included, the runs' own kinds
        assert list(s["failures"]) == list(FAILURE_KINDS) and sum(s["failures"].values()) == 3
        for k in FAILURE_KINDS:
            assert s["failures"][k] == sum(r["failure"] == k for r in mine)
        for rate, ci in (
            ("grasp_success_rate", "grasp_success_ci95"),
            ("place_success_rate", "place_success_ci95"),
        ):
            lo, hi = s[ci]
            assert 0.0 <= lo <= s[rate] <= hi <= 1.0 and hi - lo > 0.2  # 3 runs: wide
        assert s["n_grasp_scored"] == sum(r["status"] == "executed" for r in mine)
        assert s["n_held"] == sum(executed_hold(r) for r in mine if r["status"] == "executed")
    paired = d["methods"]["joint"]["paired"]
    assert set(paired) == {"sequential", "sampling"}
    for b, c in paired.items():
        assert set(c) == {"wins", "losses", "ties", "p_value"}
        assert c["wins"] + c["losses"] + c["ties"] == 3
        placed = {r["scene"]: r["place_success"] for r in seen if r["method"] == "joint"}
        other = {r["scene"]: r["place_success"] for r in seen if r["method"] == b}
        assert c["wins"] == sum(placed[s] and not other[s] for s in placed)
        assert c["losses"] == sum(other[s] and not placed[s] for s in placed)
        assert 0.0 < c["p_value"] <= 1.0
    assert d["methods"]["sequential"]["paired"] == {}
    cal = d["grasp_calibration"]
    assert cal["n"] == sum(r["status"] == "executed" for r in seen)
    assert len(cal["bins"]) == 10 and sum(b["n"] for b in cal["bins"]) == cal["n"]
    assert cal["needs_clutter"] is None or cal["needs_clutter"] == (cal["auc"] < 0.80)
    hold = d["hold_calibration"]
    assert hold["n"] == cal["n"] and hold["n_success"] <= cal["n_success"]
    executed = [r for r in seen if r["status"] == "executed"]
    times = d["run_times"]
    assert set(times) == (
        {"render_perceive", "plan", "motion", "simulate", "total"} if executed else set()
    )
    for step, t in times.items():
        values = [r["timings"][step] for r in executed]
        assert t["n"] == len(executed)
        assert min(values) <= t["median"] <= t["p95"] <= t["max"] == max(values)
    for r in executed:  # the steps lie within the run
        steps = sum(r["timings"][k] for k in ("render_perceive", "plan", "motion", "simulate"))
        assert steps <= r["timings"]["total"]
    conf = d["confidence"]
    assert set(conf) == {*METHODS, "all"}
    assert conf["all"]["below"] + conf["all"]["above"] == len(executed)
    for m in METHODS:
        mine = [r for r in executed if r["method"] == m]
        t = conf[m]["threshold"]
        assert t == CAUTION
        assert conf[m]["below"] == sum(r["p_grasp"] < t for r in mine)
        assert conf[m]["above_placed"] == sum(r["place_success"] for r in mine if r["p_grasp"] >= t)
    for r in seen:  # a cautioned plan's motion is carried carefully, any other is not
        if r["motion"] is not None:
            cautioned = bool(r["plan"]["cautions"])
            assert cautioned == (r["p_grasp"] < CAUTION)
            assert r["motion"]["careful"] == cautioned
    md = (out / "results.md").read_text()
    assert "## Place success by predicted F" in md and "low_grasp_confidence" in md
    assert "| joint | 3 |" in md and "| sampling | 3 |" in md
    assert ("## Time per run" in md) == bool(executed)
    assert "infeasible" in md and "failure of both the grasp and the place" in md
    assert "## Failures" in md and "| method | none | infeasible |" in md
    assert "The release: joint: " in md and "when the hand began to open" in md
    assert {"release_failures", "fingers_blocked"} <= set(d["methods"]["joint"])
    assert "| joint vs sequential |" in md and "| joint vs sampling |" in md
    assert "Domain check:" in md and "Wilson 95 %" in md
    for name in ("success_rates.png", "p_place.png", "reliability.png"):
        assert (out / name).stat().st_size > 1000
        assert (out / name).read_bytes()[:4] == b"\x89PNG"


def test_an_executed_hold_is_a_grasp_held_through_the_transfer_within_the_shift_tolerance():
    tol = TrialConfig()

    def rec(grasped=True, dropped=None, shift=(0.005, 3.0)):
        o = {"dropped_phase": dropped, "grasp_shift_m": shift[0], "grasp_shift_deg": shift[1]}
        return {"grasp_success": grasped, "outcome": o}

    assert executed_hold(rec())
    assert not executed_hold(rec(grasped=False))
    assert not executed_hold(rec(dropped="transfer", shift=(None, None)))
    assert not executed_hold(rec(shift=(tol.grasp_shift_tol_m + 0.005, 3.0)))
    assert not executed_hold(rec(shift=(0.005, tol.grasp_shift_tol_deg + 1.0)))
    # dropped on the way down: held through the transfer, shift measured there
    assert executed_hold(rec(dropped="descend"))


def test_run_times_are_over_the_executed_runs_with_a_nearest_rank_p95() -> None:
    def rec(status, total, plan=None):
        timings = {"render_perceive": 0.5, "total": total}
        if plan is not None:
            timings["plan"] = plan
        return {"status": status, "timings": timings}

    records = [rec("executed", float(t), plan=0.1 * t) for t in range(1, 21)]
    records += [rec("infeasible", 100.0), rec("no_motion", 50.0)]  # not through every step
    t = run_time_summary(records)
    assert set(t) == {"render_perceive", "plan", "total"}  # no executed run timed the rest
    assert t["total"] == RunTimes(n=20, median=10.5, p95=19.0, max=20.0)
    assert t["plan"].p95 == pytest.approx(1.9) and t["render_perceive"].median == 0.5
    assert run_time_summary([rec("error", 1.0)]) == {}


def test_resume_skips_stored_runs_and_reruns_missing_ones(bench) -> None:
    out, paths, config, summary, _seen = bench
    again = run_benchmark(paths, out, config)
    assert again.runs_run == 0 and again.runs_resumed == 9
    assert again.to_dict()["methods"] == summary.to_dict()["methods"]
    victim = run_file(out, "gen-s0-001", "sequential", 0)
    victim.unlink()
    (out / "runs" / "gen-s0-002__joint__s0.json").write_text('{"format": "pnp-ben')  # torn
    third = run_benchmark(paths, out, config)
    assert third.runs_run == 2 and third.runs_resumed == 7
    assert victim.is_file()


def test_summarize_counts_unexecuted_runs_as_failures() -> None:
    def rec(method, status, grasp, place, p, scene="s", failure=None):
        return {
            "scene": scene,
            "failure": failure or ("none" if place else status),
            "p_grasp": p,
            "method": method,
            "status": status,
            "grasp_success": grasp,
            "place_success": place,
            "success": place,
            "p_place": p,
            "plan_time_s": 1.0 if p is not None else None,
            "plan": None if p is None else {"feasible": status != "infeasible"},
            "motion": {"ok": status == "executed"} if status in ("executed", "no_motion") else None,
        }

    s = summarize(
        [
            rec("joint", "executed", True, True, 0.8, "a"),
            rec("joint", "executed", True, False, 0.6, "b", "toppled"),
            rec("joint", "infeasible", False, False, 0.1, "c"),
            rec("joint", "no_motion", False, False, 0.4, "d"),
        ],
        ["joint"],
    )["joint"]
    assert s.runs == 4 and s.n_feasible == 3 and s.n_executed == 2 and s.n_motion == 2
    assert s.grasp_success_rate == 0.5 and s.place_success_rate == 0.25
    assert s.mean_p_place == pytest.approx((0.8 + 0.6 + 0.4) / 3)
    assert s.mean_p_place_success == pytest.approx(0.8 / 4)
    assert s.failures == {
        **dict.fromkeys(FAILURE_KINDS, 0),
        "none": 1,
        "toppled": 1,
        "infeasible": 1,
        "no_motion": 1,
    }
    assert s.place_success_ci95 == pytest.approx((0.0456, 0.6994), abs=1e-4)  # 1 of 4
    assert s.release_failures == 0 and s.fingers_blocked == 0  # no outcomes recorded
    assert s.paired == {} and s.n_grasp_scored == 2 and s.grasp_auc is None  # both grasped


def test_summarize_counts_the_release_failures_and_the_blocked_fingers() -> None:
    def rec(scene, failure, on_target_at_open, blocked, upright_at_open=True):
        ok = failure == "none"
        return {
            "scene": scene,
            "method": "joint",
            "status": "executed",
            "failure": failure,
            "p_grasp": 0.5,
            "p_place": 0.9,
            "grasp_success": True,
            "place_success": ok,
            "success": ok,
            "plan_time_s": 1.0,
            "plan": {"feasible": True},
            "motion": {"ok": True},
            "outcome": {
                "on_target_at_open": on_target_at_open,
                "upright_at_open": upright_at_open,
                "fingers_blocked": blocked,
            },
        }

    s = summarize(
        [
            rec("a", "none", True, []),
            rec("b", "placed_off_target", True, [1]),  # put down right, dragged off
            rec("c", "toppled", True, [], upright_at_open=False),  # tilted when the hand opened
            rec("d", "placed_off_target", True, []),
            rec("e", "none", True, [2]),  # a finger stopped, yet placed
        ],
        ["joint"],
    )["joint"]
    assert s.release_failures == 2
    assert s.fingers_blocked == 2 and s.fingers_blocked_failed == 1


def test_summarize_pairs_joint_with_each_baseline_on_the_same_scenes() -> None:
    def rec(method, scene, placed, p_grasp=0.5, grasped=None):
        grasped = placed if grasped is None else grasped
        return {
            "scene": scene,
            "method": method,
            "status": "executed",
            "failure": "none" if placed else "placed_off_target",
            "grasp_success": grasped,
            "place_success": placed,
            "success": placed,
            "p_place": 0.5,
            "p_grasp": p_grasp,
            "plan_time_s": 1.0,
            "plan": {"feasible": True},
            "motion": {"ok": True},
        }

    joint = [rec("joint", f"s{i}", i < 9, p_grasp=0.9 if i < 9 else 0.2) for i in range(10)]
    seq = [rec("sequential", f"s{i}", i in (0, 9), p_grasp=0.3) for i in range(10)]
    out = summarize([*joint, *seq], ["joint", "sequential"])
    c = out["joint"].paired["sequential"]
    # joint placed s0..s8, sequential s0 and s9: 8 wins (s1..s8), 1 loss (s9), 1 tie (s0)
    assert (c.wins, c.losses, c.ties) == (8, 1, 1)
    assert c.p_value == pytest.approx(2 * 10 / 512)
    assert out["sequential"].paired == {}
    assert out["joint"].grasp_auc == 1.0  # F ranks joint's grasps perfectly


def test_bad_settings_and_inputs(tmp_path, weights) -> None:
    with pytest.raises(InputError, match="unknown method"):
        BenchConfig(methods=("joint", "greedy")).validate()
    with pytest.raises(InputError, match="workers"):
        BenchConfig(workers=0).validate()
    with pytest.raises(InputError, match="no scene files"):
        load_scene_dir(tmp_path)
    paths = write_scenes(generate_scenes(1, seed=0), tmp_path / "s")
    with pytest.raises(PnpError, match="pnp grasp train"):
        run_benchmark(paths, tmp_path / "o", BenchConfig(weights=tmp_path / "nope.pt"))


def test_cli_bench_refuses_bad_arguments(tmp_path, capsys) -> None:
    assert pnp_main(["bench", "--generate", "1", "--out", str(tmp_path), "--methods", "x"]) == 2
    assert "unknown method" in capsys.readouterr().err
    assert pnp_main(["bench", "--scenes", str(tmp_path / "none"), "--out", str(tmp_path)]) == 2
    assert "is not a folder" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        pnp_main(["bench", "--out", str(tmp_path)])
    assert e.value.code == 2


def test_cli_bench_json_resumes_the_stored_runs(bench, capsys) -> None:
    out, _paths, config, _summary, _seen = bench
    argv = ["bench", "--scenes", str(out / "scenes"), "--out", str(out), "--workers", "1"]
    argv += ["--weights", str(config.weights), "--no-progress", "--json"]
    # Every run is on disk already (the planner settings of the fixture), so nothing reruns.
    assert pnp_main(argv) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["runs_run"] == 0 and d["runs_resumed"] == 9
    for m in METHODS:
        s = d["methods"][m]
        for k in (
            "runs",
            "grasp_success_rate",
            "place_success_rate",
            "mean_p_place",
            "median_plan_time_s",
            "failures",
            "grasp_success_ci95",
            "place_success_ci95",
            "paired",
        ):
            assert k in s
    assert set(d["methods"]["joint"]["paired"]) == {"sequential", "sampling"}
    assert "auc" in d["grasp_calibration"] and "ece" in d["grasp_calibration"]


def test_replay_runs_the_executed_grasps_as_floating_hand_trials(bench) -> None:
    from app.bench.replay import replay_cases, replay_one, summarize_replay

    out, _paths, _config, _summary, seen = bench
    executed = {r["scene"] + r["method"]: r for r in seen if r["status"] == "executed"}
    cases = replay_cases(out)
    assert {c.scene + c.method for c in cases} == set(executed)
    assert [c.method for c in replay_cases(out, ["joint"])] == ["joint"] * sum(
        r["method"] == "joint" for r in executed.values()
    )
    assert cases, "the 3-scene benchmark executed no run"
    case = cases[0]
    rec = executed[case.scene + case.method]
    assert case.arm_grasp_success == rec["grasp_success"] and case.arm_failure == rec["failure"]
    assert set(case.neighbours) == {o for o in rec["outcome"]["other_displacements_m"]}
    result = replay_one(case)
    assert result.alone.reason in REASONS
    assert result.alone.success == (result.alone.reason == "success")
    # a trial that held through the carry reports what its release did to the object
    released = result.alone.reason in ("success", "knocked", "not_released")
    assert (result.alone.release_move_m is not None) == released
    if result.alone.success:
        assert result.alone.release_move_m <= TrialConfig().release_move_tol_m
    assert result.in_scene is not None  # the in-scene trial ran
    s = summarize_replay([result])
    assert s["all"]["alone"]["n"] == 1 and s["all"]["arm"]["successes"] == int(result.arm)


def test_the_confidence_split_counts_executed_runs_either_side_of_the_caution_level() -> None:
    def rec(status, f, placed):
        return {"status": status, "p_grasp": f, "place_success": placed}

    records = [rec("executed", 0.02, False), rec("executed", 0.05, True)]
    records += [rec("executed", 0.1, True), rec("executed", 0.9, True)]
    records += [rec("executed", 0.7, False), rec("infeasible", 0.01, False)]
    s = confidence_split(records, threshold=0.1)
    assert (s.below, s.below_placed, s.above, s.above_placed) == (2, 1, 3, 2)
    assert s.below_ci95[0] < 0.5 < s.below_ci95[1]
    assert confidence_split(records).threshold == PlannerConfig().caution_p_grasp
    empty = confidence_split([], threshold=0.1)
    assert (empty.below, empty.above) == (0, 0)
