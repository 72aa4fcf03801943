"""Tests of ``pnp plan`` (app.cli_plan), in-process through app.cli.main and as a subprocess."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from app.cli import main
from app.cli_plan import EXIT_MOTION_FAILED, EXIT_NO_PLAN, parse_target
from app.errors import InputError
from app.plan_file import read_plan
from app.planning.grasp_model import GraspModel
from app.planning.planner import PlannerConfig

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def weights(tmp_path_factory) -> Path:
    # An untrained model: enough for the mechanics (the shipped weights may not exist yet).
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("weights") / "grasp_model.pt"
    GraspModel().save(path)
    return path


def test_json_run_plans_builds_the_motion_and_writes_the_plan_file(tmp_path, weights, capsys):
    out = tmp_path / "plan.json"
    argv = ["plan", "--scene", "bricks-5-a", "--alpha", "2", "--starts", "2", "--json"]
    argv += ["--out", str(out), "--weights", str(weights)]
    rc = main(argv)
    cap = capsys.readouterr()
    doc = json.loads(cap.out)
    for key in (
        "feasible",
        "method",
        "p_grasp",
        "p_place",
        "p_joint",
        "iterations",
        "time_s",
        "violations",
        "reason",
        "motion_ok",
        "motion_reason",
        "motion_time_s",
        "motion_timings",
        "motion_methods",
        "motion_careful",
        "motion_alternative",
        "motion_tried",
        "out",
    ):
        assert key in doc, key
    if doc["feasible"]:
        # The motion was attempted: its steps add up to its time.
        assert doc["motion_time_s"] > 0.0
        assert sum(doc["motion_timings"].values()) == pytest.approx(doc["motion_time_s"])
        assert {"setup", "approach", "other"} <= set(doc["motion_timings"])
    else:
        assert doc["motion_time_s"] is None and doc["motion_timings"] == {}
    # which plan the motion is of: the best (0) or an alternative after len(tried) without one
    if doc["motion_ok"]:
        assert doc["motion_alternative"] == len(doc["motion_tried"])
    else:
        assert doc["motion_alternative"] is None
    if doc["motion_ok"]:
        assert set(doc["motion_methods"]) == {"pre_grasp", "transfer"}
        assert "time_parameterize" in doc["motion_timings"]
    assert doc["method"] == "joint" and doc["alpha"] == 2.0 and doc["n_starts"] == 2
    assert doc["p_joint"] == pytest.approx(doc["p_grasp"] * doc["p_place"])
    assert "iteration" in cap.err  # the progress line
    failed = EXIT_NO_PLAN if not doc["feasible"] else EXIT_MOTION_FAILED
    expected = 0 if doc["motion_ok"] else failed
    assert rc == expected
    if not doc["feasible"]:
        assert doc["reason"].startswith("no feasible plan")
        why = doc["infeasibility"]
        assert why["value"] == pytest.approx(doc["violations"][why["constraint"]])
        assert why["remedies"] and why["message"]
    else:
        assert doc["infeasibility"] is None
    low = doc["feasible"] and doc["p_grasp"] < PlannerConfig().caution_p_grasp
    assert [c["kind"] for c in doc["cautions"]] == (["low_grasp_confidence"] if low else [])
    # a cautioned plan is carried carefully
    assert doc["motion_careful"] == (low and doc["motion_time_s"] is not None)
    pf = read_plan(doc["out"])
    assert pf.result["cautions"] == doc["cautions"]
    assert pf.scene == "bricks-5-a" and pf.scene_kind == "simulated" and pf.alpha == 2.0
    assert pf.result["feasible"] == doc["feasible"]
    assert (pf.motion is not None) == doc["motion_ok"]
    assert pf.pick_id is not None


def test_table_run_prints_f_h_and_their_product(tmp_path, weights, capsys):
    out = tmp_path / "p.json"
    argv = ["plan", "--scene", "bricks-5-a", "--target", "0.62,0.2,0.5", "--starts", "2"]
    argv += ["--method", "joint", "--out", str(out), "--weights", str(weights)]
    argv += ["--no-progress"]
    rc = main(argv)
    text = capsys.readouterr().out
    assert rc in (0, EXIT_NO_PLAN, EXIT_MOTION_FAILED)
    for label in ("F (grasp)", "H (place)", "F * H", "feasible", "iterations", "time"):
        assert label in text
    if rc == EXIT_NO_PLAN:
        assert "why" in text and "violated by" in text
    assert "joint" in text and "0.620, 0.200, 0.500" in text
    pf = read_plan(out)
    assert pf.method == "joint" and pf.target.yaw == 0.5


def test_without_out_nothing_is_written(tmp_path, weights, capsys, monkeypatch):
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    argv = ["plan", "--scene", "bricks-5-a", "--starts", "2", "--json", "--no-progress"]
    rc = main([*argv, "--weights", str(weights)])
    doc = json.loads(capsys.readouterr().out)
    assert rc in (0, EXIT_NO_PLAN, EXIT_MOTION_FAILED)
    assert doc["out"] is None
    assert list(work.iterdir()) == []


def test_no_plan_file_at_the_repository_root():
    tracked = subprocess.run(
        ["git", "ls-files", "*.json"], cwd=REPO, capture_output=True, text=True, check=False
    ).stdout.split()
    assert "plan.json" not in tracked


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        (["--alpha", "0"], "alpha"),
        (["--alpha", "-1"], "alpha"),
        (["--method", "greedy"], "method"),
        (["--target", "0.6,0.2"], "target"),
        (["--target", "a,b,c"], "target"),
        (["--target", "5.0,5.0,0"], "outside the place region"),
        (["--starts", "0"], "starts"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path, weights, capsys, extra, words):
    argv = ["plan", "--scene", "clutter-5-a", "--out", str(tmp_path / "x.json")]
    rc = main([*argv, "--weights", str(weights), *extra])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and err.startswith("error:") and words in err
    assert not (tmp_path / "x.json").exists()


def test_missing_weights_and_unknown_scene(tmp_path, capsys):
    rc = main(["plan", "--scene", "clutter-5-a", "--weights", str(tmp_path / "none.pt")])
    err = capsys.readouterr().err
    assert rc == 2 and "pnp grasp train" in err and "none.pt" in err
    rc = main(["plan", "--scene", "no-such-scene"])
    assert rc == 2 and "scene" in capsys.readouterr().err


def test_parse_target():
    assert parse_target(" 0.5, -0.1 ,1.57") == (0.5, -0.1, 1.57)
    with pytest.raises(InputError):
        parse_target("0.5,nan,0")


def test_subprocess_exit_code_and_no_traceback(tmp_path):
    cmd = [sys.executable, "-m", "app.cli", "plan", "--scene", "clutter-5-a"]
    cmd += ["--target", "5,5,0", "--out", str(tmp_path / "x.json")]
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and "target" in proc.stderr


def test_the_table_prints_a_cautions_message_as_a_caution_row(tmp_path, weights, capsys):
    from app.cli_plan import _print_table
    from app.planning.planner import Caution

    argv = ["plan", "--scene", "bricks-5-a", "--starts", "2", "--json", "--no-progress"]
    argv += ["--weights", str(weights)]
    main(argv)
    doc = json.loads(capsys.readouterr().out)
    low = Caution("low_grasp_confidence", 0.03, 0.1)
    _print_table({**doc, "cautions": [low.to_dict()]}, None)
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("caution")]
    assert len(rows) == 1 and rows[0].split(None, 1) == ["caution", low.message]
