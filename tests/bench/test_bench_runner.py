"""The benchmark end to end on 3 generated scenes (small planner budget, 1 worker), resume."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from app.bench.runner import (
    RUN_FORMAT,
    BenchConfig,
    load_scene_dir,
    run_benchmark,
    run_file,
    summarize,
    write_scenes,
)
from app.bench.scenes import generate_scenes
from app.cli import main as pnp_main
from app.errors import InputError, PnpError
from app.planning.grasp_model import GraspModel
from app.planning.optim import ALConfig, LBFGSConfig
from app.planning.planner import PlannerConfig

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
}


def _small_planner() -> PlannerConfig:
    return PlannerConfig(
        n_starts=8,
        n_grasp_samples=128,
        al=ALConfig(outer_iterations=2, inner=LBFGSConfig(max_iterations=5)),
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
        n_grasped = sum(r["grasp_success"] for r in seen if r["method"] == m)
        assert s["grasp_success_rate"] == pytest.approx(n_grasped / 3)
    md = (out / "results.md").read_text()
    assert "| joint | 3 |" in md and "| sampling | 3 |" in md
    assert "infeasible" in md and "failure of both the grasp and the place" in md
    for name in ("success_rates.png", "p_place.png"):
        assert (out / name).stat().st_size > 1000
        assert (out / name).read_bytes()[:4] == b"\x89PNG"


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
    def rec(method, status, grasp, place, p):
        return {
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
            rec("joint", "executed", True, True, 0.8),
            rec("joint", "executed", True, False, 0.6),
            rec("joint", "infeasible", False, False, 0.1),
            rec("joint", "no_motion", False, False, 0.4),
        ],
        ["joint"],
    )["joint"]
    assert s.runs == 4 and s.n_feasible == 3 and s.n_executed == 2 and s.n_motion == 2
    assert s.grasp_success_rate == 0.5 and s.place_success_rate == 0.25
    assert s.mean_p_place == pytest.approx((0.8 + 0.6 + 0.4) / 3)
    assert s.mean_p_place_success == pytest.approx(0.8 / 4)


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
        ):
            assert k in s
