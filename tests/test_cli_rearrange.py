"""Tests of ``pnp rearrange`` (app.cli_rearrange), in-process through app.cli.main."""

from __future__ import annotations

import json

from app.cli import main
from app.cli_rearrange import EXIT_NO_MOTION, EXIT_NO_PLAN, EXIT_SIM_FAILED
from app.plan_file import read_plan
from app.sequence_file import read_sequence

TASKS = """\
tasks:
  - {pick: {index: 4}, target: [0.50, 0.15, 0.0], alpha: 10}
  - {pick: {point: [0.50, 0.15, 0.05]}, target: [0.62, 0.26, 0.0], alpha: 10}
"""


def test_a_bad_task_file_is_one_line_naming_the_task_and_field(tmp_path, capsys) -> None:
    p = tmp_path / "tasks.yaml"
    p.write_text(TASKS.replace("alpha: 10}\n  - {pick: {point", "alpha: 0}\n  - {pick: {point"))
    rc = main(["rearrange", "--scene", "clutter-5-a", "--tasks", str(p)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("error: tasks[0].alpha:") and "\n" not in err


def test_rearrange_plans_in_the_order_that_works_simulates_and_writes_the_plans(
    tmp_path, capsys
) -> None:
    p = tmp_path / "tasks.yaml"
    p.write_text(TASKS)
    out = tmp_path / "out"
    argv = ["rearrange", "--scene", "clutter-5-a", "--tasks", str(p), "--json", "--starts", "8"]
    rc = main([*argv, "--out", str(out), "--no-progress"])
    s = json.loads(capsys.readouterr().out)
    assert s["order"] == [1, 0]  # the meat can leaves the gelatin box's target first
    assert s["dependencies"][0]["before"] == 1 and s["dependencies"][0]["after"] == 0
    for t in s["tasks"]:
        for key in ("feasible", "p_grasp", "p_place", "p_joint", "success"):
            assert key in t, key
    assert {"order", "success", "time_s", "content_hash"} <= set(s)
    assert rc in (0, EXIT_NO_PLAN, EXIT_NO_MOTION, EXIT_SIM_FAILED)
    doc = read_sequence(out / "sequence.json")
    assert doc["content_hash"] == s["content_hash"] and doc["order"] == [1, 0]
    assert read_plan(out / "step0.json").pick_id == "meat1"
    if rc == 0:
        assert s["success"] is True and all(t["success"] for t in s["tasks"])
        assert read_plan(out / "step1.json").pick_id == "gelatin1"
    else:
        assert s["success"] is not True
