"""A real ``pnp serve`` process killed with SIGKILL while a plan runs and a commit executes, then
restarted on the same history: both are marked ``interrupted`` (with the time), the database is
intact, and nothing more may be committed until the operator has read and acknowledged the
robot's state."""

from __future__ import annotations

import os
import signal
import socket
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

REPO = Path(__file__).resolve().parents[2]
WEIGHTS = REPO / "app" / "planning" / "weights" / "grasp_model.pt"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Server:
    """``python -m app.cli serve`` on a free port with the small test planner and ``db``."""

    def __init__(self, db: Path, log: Path, *, driver_speed: float) -> None:
        self.port = _free_port()
        env = {
            **os.environ,
            "OMP_NUM_THREADS": "1",
            "PNP_DB": str(db),
            "PNP_VISER": "false",
            "PNP_WARMUP": "false",
            "PNP_SCENE": "clutter-6-a",
            "PNP_N_STARTS": "8",
            "PNP_OUTER_ITERATIONS": "3",
            "PNP_INNER_ITERATIONS": "8",
            "PNP_GRASP_SAMPLES": "64",
            "PNP_DRIVER_SPEED": str(driver_speed),
        }
        if not WEIGHTS.is_file():
            env["PNP_ALLOW_UNTRAINED"] = "true"
        self.log = log.open("w")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "serve", "--port", str(self.port)],
            cwd=REPO,
            env=env,
            stdout=self.log,
            stderr=subprocess.STDOUT,
        )
        self.http = httpx.Client(base_url=f"http://127.0.0.1:{self.port}", timeout=60)
        t0 = time.monotonic()
        while True:
            assert self.proc.poll() is None, log.read_text()[-3000:]
            assert time.monotonic() - t0 < 300, "the server did not start"
            try:
                if self.http.get("/api/session").status_code == 200:
                    break
            except httpx.TransportError:
                pass
            time.sleep(0.5)

    def wait(self, path: str, done, timeout: float = 300.0) -> dict:
        t0 = time.monotonic()
        while True:
            d = self.http.get(path).json()
            if done(d):
                return d
            assert time.monotonic() - t0 < timeout, (path, d)
            time.sleep(0.2)

    def plan(self) -> str:
        r = self.http.post("/api/plans", json={"method": "joint"})
        assert r.status_code == 202, r.text
        return r.json()["id"]

    def stop(self, sig: int = signal.SIGTERM) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        self.http.close()
        self.log.close()


def _rows(db: Path, sql: str) -> list[dict]:
    con = sqlite3.connect(db)
    con.row_factory = sqlite3.Row
    try:
        return [dict(r) for r in con.execute(sql)]
    finally:
        con.close()


@pytest.mark.slow
def test_killed_during_a_plan_and_a_commit(tmp_path):
    db = tmp_path / "history.sqlite3"

    # 1. A plan that passes simulation, committed to a slow simulated robot; while the robot
    #    moves, a second plan starts. Then the server is killed (SIGKILL: no clean-up at all).
    a = Server(db, tmp_path / "server-a.log", driver_speed=0.25)
    try:
        first = a.plan()
        plan = a.wait(f"/api/plans/{first}", lambda d: d["status"] not in ("queued", "running"))
        assert plan["status"] == "done" and plan["motion"]["available"], plan
        assert a.http.post(f"/api/plans/{first}/simulate").status_code == 202
        sim = a.wait(
            f"/api/plans/{first}",
            lambda d: d["simulation"]["status"] in ("done", "failed"),
        )["simulation"]
        assert sim["success"], sim
        r = a.http.post(f"/api/plans/{first}/commit")
        assert r.status_code == 202, r.text
        commit_id = r.json()["id"]
        second = a.plan()
        a.wait(f"/api/plans/{second}", lambda d: d["n_iterates"] >= 1)
        driver = a.http.get("/api/driver").json()
        assert driver["commit"]["status"] == "running", driver
        killed_at = time.time()
        a.proc.send_signal(signal.SIGKILL)
        assert a.proc.wait(timeout=30) == -signal.SIGKILL
    finally:
        a.stop()

    # 2. The file as the killed process left it: intact, every committed row there.
    assert _rows(db, "PRAGMA integrity_check") == [{"integrity_check": "ok"}]
    plans = {p["id"]: p for p in _rows(db, "SELECT * FROM plans")}
    assert plans[first]["status"] == "done" and plans[second]["status"] == "running"
    assert _rows(db, f"SELECT COUNT(*) AS n FROM iterates WHERE plan_id = '{second}'")[0]["n"] >= 1
    (c,) = _rows(db, "SELECT * FROM commits")
    assert c["id"] == commit_id and c["status"] == "running"
    sims = _rows(db, "SELECT * FROM simulations")
    assert [(s["plan_id"], s["status"], s["success"]) for s in sims] == [(first, "done", 1)]

    # 3. Restarted on the same history: the plan and the commit are interrupted, with the time.
    b = Server(db, tmp_path / "server-b.log", driver_speed=0.0)
    try:
        h = b.http.get("/api/history").json()
        row = {p["id"]: p for p in h["plans"]}
        assert row[second]["status"] == "interrupted" and row[first]["status"] == "done"
        assert "interrupted" in row[second]["reason"]
        assert row[second]["finished"] > killed_at
        (commit,) = h["commits"]
        assert commit["status"] == "interrupted" and commit["finished"] > killed_at
        assert commit["acknowledged"] is None
        driver = b.http.get("/api/driver").json()
        assert driver["needs_acknowledgement"] is True
        assert [x["id"] for x in driver["interrupted_commits"]] == [commit_id]

        # 4. The next commit needs the operator to acknowledge the driver's state first.
        third = b.plan()
        plan = b.wait(f"/api/plans/{third}", lambda d: d["status"] not in ("queued", "running"))
        assert plan["status"] == "done" and plan["motion"]["available"], plan
        r = b.http.post(f"/api/plans/{third}/commit")
        assert r.status_code == 409, r.text
        detail = r.json()["detail"]
        assert f"commit {commit_id}" in detail and "interrupted" in detail
        assert "/api/driver/acknowledge" in detail
        assert b.http.post(f"/api/plans/{third}/simulate").status_code == 202
        sim = b.wait(
            f"/api/plans/{third}",
            lambda d: d["simulation"]["status"] in ("done", "failed"),
        )["simulation"]
        assert sim["success"], sim
        r = b.http.post(f"/api/plans/{third}/commit")
        assert r.status_code == 409 and "acknowledge" in r.json()["detail"]  # still

        r = b.http.post("/api/driver/acknowledge")
        assert r.status_code == 200, r.text
        ack = r.json()
        assert ack["acknowledged"] == [commit_id] and ack["needs_acknowledgement"] is False
        assert len(ack["reported_state"]["q"]) == 7 and ack["reported_state"]["connected"]

        r = b.http.post(f"/api/plans/{third}/commit")
        assert r.status_code == 202, r.text
        done = b.wait("/api/driver", lambda d: d["commit"]["status"] != "running")
        assert done["commit"]["status"] == "completed", done
        commits = {x["id"]: x for x in b.http.get("/api/history").json()["commits"]}
        assert commits[commit_id]["acknowledged"] is not None
        assert commits[commit_id]["driver_state"]["q"] == ack["reported_state"]["q"]
    finally:
        b.stop()
    assert _rows(db, "PRAGMA integrity_check") == [{"integrity_check": "ok"}]
