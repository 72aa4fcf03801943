"""The workstation's history in SQLite (stdlib ``sqlite3``): plans, iterate summaries,
simulation outcomes and commits. It survives restarts; every write is its own transaction.

Tables: ``plans`` (one row per plan request, updated when it ends), ``iterates`` (one row per
streamed solver iterate: best cost, F, H, violation), ``simulations`` (per run: the plan's content
digest and the outcome), ``commits`` (per commit: driver, status, reason).
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from pathlib import Path
from typing import Any

__all__ = ["History"]

_SCHEMA = """
CREATE TABLE IF NOT EXISTS plans (
    id TEXT PRIMARY KEY,
    created REAL NOT NULL,
    scene TEXT NOT NULL,
    method TEXT NOT NULL,
    alpha REAL NOT NULL,
    target_x REAL NOT NULL,
    target_y REAL NOT NULL,
    target_yaw REAL NOT NULL,
    status TEXT NOT NULL,
    feasible INTEGER,
    reason TEXT,
    digest TEXT,
    iterations INTEGER,
    time_s REAL,
    summary TEXT,
    finished REAL
);
CREATE TABLE IF NOT EXISTS iterates (
    plan_id TEXT NOT NULL,
    iteration INTEGER NOT NULL,
    stage TEXT NOT NULL,
    best_cost REAL,
    best_F REAL,
    best_H REAL,
    best_violation REAL,
    n_feasible INTEGER,
    elapsed_s REAL
);
CREATE INDEX IF NOT EXISTS iterates_plan ON iterates(plan_id);
CREATE TABLE IF NOT EXISTS simulations (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    plan_id TEXT NOT NULL,
    created REAL NOT NULL,
    digest TEXT NOT NULL,
    success INTEGER NOT NULL,
    reason TEXT,
    outcome TEXT
);
CREATE INDEX IF NOT EXISTS simulations_digest ON simulations(digest);
CREATE TABLE IF NOT EXISTS commits (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    plan_id TEXT NOT NULL,
    created REAL NOT NULL,
    digest TEXT NOT NULL,
    driver TEXT NOT NULL,
    status TEXT NOT NULL,
    reason TEXT,
    finished REAL
);
"""


def _finite(v: Any) -> Any:
    """JSON-safe floats (SQLite and JSON have no NaN/inf)."""
    if isinstance(v, float) and (v != v or v in (float("inf"), float("-inf"))):
        return None
    return v


class History:
    """The history database at ``path`` (created with its folder when missing). Thread-safe."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if str(self.path) != ":memory:":
            self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._db = sqlite3.connect(str(self.path), check_same_thread=False, isolation_level=None)
        self._db.row_factory = sqlite3.Row
        with self._lock:
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.executescript(_SCHEMA)

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def _exec(self, sql: str, args: tuple = ()) -> sqlite3.Cursor:
        with self._lock:
            return self._db.execute(sql, tuple(_finite(a) for a in args))

    def _rows(self, sql: str, args: tuple = ()) -> list[dict[str, Any]]:
        with self._lock:
            return [dict(r) for r in self._db.execute(sql, args).fetchall()]

    # ------------------------------------------------------------------ plans

    def plan_started(
        self, plan_id: str, scene: str, method: str, alpha: float, target: tuple[float, ...]
    ) -> None:
        self._exec(
            "INSERT INTO plans (id, created, scene, method, alpha, target_x, target_y, "
            "target_yaw, status) VALUES (?, ?, ?, ?, ?, ?, ?, ?, 'running')",
            (plan_id, time.time(), scene, method, float(alpha), *map(float, target)),
        )

    def plan_iterate(
        self,
        plan_id: str,
        iteration: int,
        stage: str,
        best_cost: float,
        best_F: float,
        best_H: float,
        best_violation: float,
        n_feasible: int,
        elapsed_s: float,
    ) -> None:
        self._exec(
            "INSERT INTO iterates VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (
                plan_id,
                iteration,
                stage,
                best_cost,
                best_F,
                best_H,
                best_violation,
                n_feasible,
                elapsed_s,
            ),
        )

    def plan_finished(
        self,
        plan_id: str,
        status: str,
        *,
        feasible: bool | None = None,
        reason: str = "",
        digest: str | None = None,
        summary: dict | None = None,
    ) -> None:
        s = summary or {}
        self._exec(
            "UPDATE plans SET status = ?, feasible = ?, reason = ?, digest = ?, iterations = ?, "
            "time_s = ?, summary = ?, finished = ? WHERE id = ?",
            (
                status,
                None if feasible is None else int(bool(feasible)),
                reason,
                digest,
                s.get("iterations"),
                s.get("time_s"),
                json.dumps(s) if summary is not None else None,
                time.time(),
                plan_id,
            ),
        )

    # ------------------------------------------------------------------ simulations, commits

    def simulation(
        self, plan_id: str, digest: str, success: bool, reason: str, outcome: dict
    ) -> None:
        self._exec(
            "INSERT INTO simulations (plan_id, created, digest, success, reason, outcome) "
            "VALUES (?, ?, ?, ?, ?, ?)",
            (plan_id, time.time(), digest, int(bool(success)), reason, json.dumps(outcome)),
        )

    def passed_simulation(self, digest: str) -> bool:
        """Whether a plan with exactly this content digest succeeded in simulation."""
        rows = self._rows(
            "SELECT 1 FROM simulations WHERE digest = ? AND success = 1 LIMIT 1", (digest,)
        )
        return bool(rows)

    def commit_started(self, plan_id: str, digest: str, driver: str) -> int:
        cur = self._exec(
            "INSERT INTO commits (plan_id, created, digest, driver, status) "
            "VALUES (?, ?, ?, ?, 'running')",
            (plan_id, time.time(), digest, driver),
        )
        return int(cur.lastrowid)

    def commit_finished(self, commit_id: int, status: str, reason: str) -> None:
        self._exec(
            "UPDATE commits SET status = ?, reason = ?, finished = ? WHERE id = ?",
            (status, reason, time.time(), commit_id),
        )

    # ------------------------------------------------------------------ reading

    def recent(self, limit: int = 50) -> dict[str, list[dict[str, Any]]]:
        """The newest ``limit`` plans (with their iterate count), simulations and commits."""
        plans = self._rows(
            "SELECT p.id, p.created, p.scene, p.method, p.alpha, p.target_x, p.target_y, "
            "p.target_yaw, p.status, p.feasible, p.reason, p.digest, p.iterations, p.time_s, "
            "p.finished, (SELECT COUNT(*) FROM iterates i WHERE i.plan_id = p.id) AS n_iterates "
            "FROM plans p ORDER BY p.created DESC LIMIT ?",
            (limit,),
        )
        for p in plans:
            p["feasible"] = None if p["feasible"] is None else bool(p["feasible"])
        sims = self._rows(
            "SELECT id, plan_id, created, digest, success, reason FROM simulations "
            "ORDER BY id DESC LIMIT ?",
            (limit,),
        )
        for s in sims:
            s["success"] = bool(s["success"])
        commits = self._rows(
            "SELECT id, plan_id, created, digest, driver, status, reason, finished FROM commits "
            "ORDER BY id DESC LIMIT ?",
            (limit,),
        )
        return {"plans": plans, "simulations": sims, "commits": commits}

    def iterates(self, plan_id: str) -> list[dict[str, Any]]:
        return self._rows(
            "SELECT iteration, stage, best_cost, best_F, best_H, best_violation, n_feasible, "
            "elapsed_s FROM iterates WHERE plan_id = ? ORDER BY rowid",
            (plan_id,),
        )
