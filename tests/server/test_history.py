"""The SQLite history on its own: what was running when the server stopped is marked interrupted
at the next start, interrupted commits wait for the robot state to be acknowledged, an older
history file gains the new columns."""

from __future__ import annotations

import sqlite3
import time

from app.server.history import INTERRUPTED_REASON, History


def _running_everything(h: History) -> tuple[int, int]:
    h.plan_started("aaaaaaaaaaaa", "clutter-4-a", "joint", 1.0, (0.6, 0.2, 0.0))
    h.plan_finished("aaaaaaaaaaaa", "done", feasible=True, digest="d1", summary={})
    h.plan_started("bbbbbbbbbbbb", "clutter-4-a", "joint", 1.0, (0.6, 0.2, 0.0))
    h.plan_iterate("bbbbbbbbbbbb", 1, "starts", 1.0, 0.5, 0.5, 0.0, 8, 0.1)
    done = h.simulation("aaaaaaaaaaaa", "d1", True, "ok", {"success": True})
    sim = h.simulation_started("bbbbbbbbbbbb", "d2")
    assert done != sim
    cid = h.commit_started("aaaaaaaaaaaa", "d1", "sim")
    return sim, cid


def test_running_work_is_marked_interrupted_at_start(tmp_path):
    db = tmp_path / "h.sqlite3"
    h = History(db)
    sim, cid = _running_everything(h)
    h.close()  # as a killed server leaves it: rows still 'running'

    before = time.time()
    h2 = History(db)
    found = h2.mark_interrupted()
    assert found.plans == ("bbbbbbbbbbbb",) and found.simulations == (sim,)
    assert found.commits == (cid,) and found.at >= before
    rec = h2.recent()
    plans = {p["id"]: p for p in rec["plans"]}
    assert plans["aaaaaaaaaaaa"]["status"] == "done"
    b = plans["bbbbbbbbbbbb"]
    assert b["status"] == "interrupted" and b["reason"] == INTERRUPTED_REASON
    assert b["finished"] == found.at and b["n_iterates"] == 1
    sims = {s["id"]: s for s in rec["simulations"]}
    assert sims[sim]["status"] == "interrupted" and sims[sim]["success"] is False
    assert sims[sim]["finished"] == found.at
    assert [s["status"] for s in rec["simulations"] if s["id"] != sim] == ["done"]
    (c,) = rec["commits"]
    assert c["status"] == "interrupted" and c["finished"] == found.at
    assert c["acknowledged"] is None and c["driver_state"] is None
    # A second start finds nothing new, and an interrupted simulation is no pass.
    assert History(db).mark_interrupted().plans == ()
    assert h2.passed_simulation("d1") and not h2.passed_simulation("d2")
    assert h2.integrity() == "ok"


def test_an_interrupted_commit_waits_for_the_robot_state(tmp_path):
    db = tmp_path / "h.sqlite3"
    h = History(db)
    _, cid = _running_everything(h)
    h.mark_interrupted()
    (pending,) = h.unacknowledged_commits()
    assert pending["id"] == cid and pending["plan_id"] == "aaaaaaaaaaaa"
    state = {"q": [0.0] * 7, "gripper_closed": False}
    assert h.acknowledge_commits(state) == [cid]
    assert h.unacknowledged_commits() == []
    # The acknowledgement survives a restart.
    (c,) = History(db).recent()["commits"]
    assert c["driver_state"] == state and c["acknowledged"] is not None
    assert History(db).unacknowledged_commits() == []


def test_an_older_history_file_gains_the_new_columns(tmp_path):
    db = tmp_path / "old.sqlite3"
    con = sqlite3.connect(db)
    con.executescript(
        """
        CREATE TABLE simulations (id INTEGER PRIMARY KEY AUTOINCREMENT, plan_id TEXT NOT NULL,
            created REAL NOT NULL, digest TEXT NOT NULL, success INTEGER NOT NULL, reason TEXT,
            outcome TEXT);
        CREATE TABLE commits (id INTEGER PRIMARY KEY AUTOINCREMENT, plan_id TEXT NOT NULL,
            created REAL NOT NULL, digest TEXT NOT NULL, driver TEXT NOT NULL,
            status TEXT NOT NULL, reason TEXT, finished REAL);
        INSERT INTO simulations (plan_id, created, digest, success, reason, outcome)
            VALUES ('p', 1.0, 'd', 1, 'ok', '{}');
        INSERT INTO commits (plan_id, created, digest, driver, status)
            VALUES ('p', 2.0, 'd', 'sim', 'running');
        """
    )
    con.commit()
    con.close()
    h = History(db)
    assert h.mark_interrupted().commits == (1,)
    rec = h.recent()
    assert rec["simulations"][0]["status"] == "done" and h.passed_simulation("d")
    assert rec["commits"][0]["status"] == "interrupted"
    assert h.unacknowledged_commits()[0]["id"] == 1


def test_the_history_is_in_wal_mode(tmp_path):
    h = History(tmp_path / "h.sqlite3")
    mode = h._rows("PRAGMA journal_mode")[0]
    assert next(iter(mode.values())) == "wal"


WRITER = """
import sys, time
from app.server.history import History
h = History(sys.argv[1])
h.plan_started("cccccccccccc", "clutter-4-a", "joint", 1.0, (0.6, 0.2, 0.0))
h.commit_started("cccccccccccc", "d", "sim")
i = 0
while True:  # iterates as fast as a plan streams them, until killed
    h.plan_iterate("cccccccccccc", i, "joint", 1.0, 0.5, 0.5, 0.0, 8, 0.1)
    i += 1
    if i == 200:
        print("ready", flush=True)
"""


def test_the_history_survives_a_process_killed_while_writing(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    from pathlib import Path

    db = tmp_path / "h.sqlite3"
    repo = Path(__file__).resolve().parents[2]
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(db)],
        cwd=repo,
        env={**os.environ, "PYTHONPATH": str(repo)},
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(0.2)
        proc.send_signal(signal.SIGKILL)
        assert proc.wait(timeout=30) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stdout.close()
    h = History(db)
    assert h.integrity() == "ok"
    n = len(h.iterates("cccccccccccc"))
    assert n >= 200
    # Every iterate row is whole and in order: no torn write.
    assert [r["iteration"] for r in h.iterates("cccccccccccc")] == list(range(n))
    found = h.mark_interrupted()
    assert found.plans == ("cccccccccccc",) and found.commits == (1,)
    assert h.unacknowledged_commits()[0]["plan_id"] == "cccccccccccc"


def test_sequences_their_simulations_and_commits(tmp_path):
    db = tmp_path / "h.sqlite3"
    h = History(db)
    request = {"tasks": [{"pick": {"index": 2}, "target": [0.6, 0.2, 0.0], "alpha": 1.0}] * 2}
    h.sequence_started("cccccccccccc", "clutter-4-a", {**request, "order": "auto"})
    h.sequence_finished(
        "cccccccccccc", "done", feasible=True, digest="s1", order=[0, 1], time_s=2.5, summary={}
    )
    h.sequence_started("dddddddddddd", "clutter-4-a", {**request, "order": "given"})
    failed = h.simulation_started("cccccccccccc", "s1", kind="sequence")
    h.simulation_finished(failed, "done", False, "task 1 dropped", {"tasks": []})
    assert h.simulation_results("s1") == [False] and not h.passed_simulation("s1")
    passed = h.simulation_started("cccccccccccc", "s1", kind="sequence")
    h.simulation_finished(passed, "done", True, "success", {"tasks": []})
    running = h.simulation_started("cccccccccccc", "s1", kind="sequence")
    # Only finished simulations count, each with its verdict.
    assert h.simulation_results("s1") == [False, True] and h.simulation_results("s2") == []
    cid = h.commit_started("cccccccccccc", "s1", "sim", kind="sequence")
    h.close()  # killed: a sequence, a simulation and a commit still running

    h2 = History(db)
    found = h2.mark_interrupted()
    assert found.sequences == ("dddddddddddd",) and found.simulations == (running,)
    assert found.commits == (cid,)
    rec = h2.recent()
    seqs = {q["id"]: q for q in rec["sequences"]}
    done = seqs["cccccccccccc"]
    assert done["status"] == "done" and done["feasible"] is True and done["digest"] == "s1"
    assert done["planned_order"] == [0, 1] and done["n_tasks"] == 2 and done["order_mode"] == "auto"
    assert seqs["dddddddddddd"]["status"] == "interrupted"
    assert seqs["dddddddddddd"]["reason"] == INTERRUPTED_REASON
    assert {s["kind"] for s in rec["simulations"]} == {"sequence"}
    (c,) = rec["commits"]
    assert c["kind"] == "sequence" and c["status"] == "interrupted"
    assert h2.unacknowledged_commits()[0]["id"] == cid
