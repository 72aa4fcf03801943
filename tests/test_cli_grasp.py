"""``pnp grasp gen|train|ensemble|eval|show`` end to end on a tiny generated dataset."""

from __future__ import annotations

import argparse
import json

import pytest

from app.cli_grasp import main, register
from app.planning.grasp_model import GraspModel


def _run(capsys, *argv: str) -> dict:
    assert main(list(argv)) == 0
    return json.loads(capsys.readouterr().out)


def test_register_adds_the_grasp_commands():
    parser = argparse.ArgumentParser(prog="pnp")
    sub = parser.add_subparsers(dest="command", required=True)
    register(sub, argparse.ArgumentParser)
    for cmd in (
        ["grasp", "gen", "--out", "d", "--trials", "3"],
        ["grasp", "train", "--data", "d", "--out", "w.pt"],
        ["grasp", "train", "--data", "d", "mined", "--out", "w.pt"],
        ["grasp", "mine", "--out", "m", "--scenes", "3"],
        ["grasp", "eval", "--data", "d", "--json"],
        ["grasp", "ensemble", "--members", "a.pt", "b.pt", "--out", "e.pt"],
        ["grasp", "show", "mug", "--out", "m.png"],
    ):
        args = parser.parse_args(cmd)
        assert callable(args.func)


def test_gen_train_eval_show(tmp_path, capsys):
    data = tmp_path / "data"
    objs = "mustard_bottle,bleach_bottle,tomato_soup_can"
    gen = _run(
        capsys,
        "grasp",
        "gen",
        "--out",
        str(data),
        "--trials",
        "20",
        "--workers",
        "1",
        "--chunk",
        "10",
        "--seed",
        "8",
        "--objects",
        objs,
        "--heldout",
        "tomato_soup_can",
        "--no-progress",
        "--json",
    )
    assert gen["n_trials"] == 20 and gen["chunks_total"] == 2
    assert 0 <= gen["n_positive"] <= 20
    assert set(gen["per_object"]) <= set(objs.split(","))

    def train(out, *extra: str) -> dict:
        argv = ["grasp", "train", "--data", str(data), "--out", str(out), "--epochs", "1"]
        return _run(capsys, *argv, *extra, "--json")

    weights = tmp_path / "w.pt"
    train_out = train(weights)
    assert weights.is_file() and train_out["train_trials"] > 0

    ev = _run(
        capsys,
        "grasp",
        "eval",
        "--data",
        str(data),
        "--weights",
        str(weights),
        "--plots",
        str(tmp_path / "plots"),
        "--json",
    )
    assert set(ev) >= {"heldout_objects", "heldout_trials"}
    for k in ("roc_auc", "accuracy", "brier", "ece", "n"):
        assert k in ev["heldout_objects"]
    assert ev["heldout_objects"]["n"] == gen["per_object"].get("tomato_soup_can", {}).get(
        "trials", 0
    )
    assert (tmp_path / "plots" / "grasp_eval.png").is_file()

    # Two models joined into one file whose F is the mean of theirs, evaluated as one.
    weights2 = tmp_path / "w2.pt"
    train2 = train(weights2, "--seed", "1")
    # Another training seed, the same held-out trials (the split has its own seed, recorded).
    assert train2["heldout_trials"] == train_out["heldout_trials"]
    assert train2["train_trials"] == train_out["train_trials"]
    assert GraspModel.load(weights2).meta["split_seed"] == 0
    train(tmp_path / "w3.pt", "--split-seed", "5")
    assert GraspModel.load(tmp_path / "w3.pt").meta["split_seed"] == 5
    ens = tmp_path / "ens.pt"
    argv = ["grasp", "ensemble", "--members", str(weights), str(weights2), "--out", str(ens)]
    out = _run(capsys, *argv, "--json")
    assert out["members"] == [str(weights), str(weights2)] and ens.is_file()
    assert len(GraspModel.load(ens).members) == 2
    ev2 = _run(capsys, "grasp", "eval", "--data", str(data), "--weights", str(ens), "--json")
    assert ev2["heldout_objects"]["n"] == ev["heldout_objects"]["n"]

    # The palm-frame cells: an architecture of their own, saved with the weights.
    local = tmp_path / "local.pt"
    train(local, "--local-points", "32")
    assert GraspModel.load(local).config.local_points == 32
    assert GraspModel.load(weights).config.local_points == 0

    png = tmp_path / "mug.png"
    show = _run(
        capsys,
        "grasp",
        "show",
        "mug",
        "--weights",
        str(weights),
        "--out",
        str(png),
        "--candidates",
        "50",
        "--json",
    )
    assert png.is_file() and png.stat().st_size > 10_000
    assert 0.0 < show["best_success"] < 1.0


@pytest.mark.parametrize(
    "argv",
    [
        ["grasp", "gen", "--out", "x", "--trials", "0"],
        ["grasp", "gen", "--out", "x", "--trials", "5", "--objects", "teapot"],
        ["grasp", "gen", "--out", "x", "--trials", "5", "--size-jitter", "0.5"],
        ["grasp", "gen", "--out", "x", "--trials", "5", "--clutter", "1.5"],
        ["grasp", "eval", "--data", "/nonexistent/grasps"],
        ["grasp", "show", "teapot", "--out", "x.png"],
        ["grasp", "ensemble", "--members", "a.pt", "--out", "e.pt"],
        ["grasp", "ensemble", "--members", "a.pt", "b.pt", "--out", "e.pt"],
        ["grasp", "train", "--data", "d", "--out", "w.pt", "--local-points", "-1"],
    ],
)
def test_user_errors_exit_2(tmp_path, capsys, argv, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "error:" in err
    if "--size-jitter" in argv:
        assert "size_jitter" in err and "0.3" in err
    if "ensemble" in argv:
        assert "at least 2" in err if len(argv) == 6 else "a.pt" in err
        assert not (tmp_path / "e.pt").exists()
    if "--local-points" in argv:
        assert "--local-points" in err and ">= 0" in err and not (tmp_path / "w.pt").exists()
    if "--clutter" in argv:
        assert "--clutter" in err and "[0, 1]" in err and not (tmp_path / "x").exists()
