"""The workstation's history in SQLite (stdlib ``sqlite3``): plans, iterate summaries,
sequences (rearrangements), simulation outcomes and commits. It survives restarts and crashes:
the database is in WAL mode and every write is its own transaction, so a process killed at any
instant (SIGKILL) leaves every committed row and an intact file; at the next start
:meth:`History.mark_interrupted` marks what was still ``running`` (plans, sequences,
simulations, commits) as ``interrupted``, with the time.

Tables: ``plans`` (one row per plan request, updated when it ends), ``iterates`` (one row per
streamed solver iterate: best cost, F, H, violation), ``sequences`` (one row per sequence
request: its tasks, then the planned order, verdict, content hash and per task results),
``simulations`` (per run of a plan or a sequence, ``kind``: the content digest, ``running`` until
the outcome), ``commits`` (per commit of a plan or a sequence, ``kind``: driver, status, reason;
an interrupted commit keeps ``acknowledged`` and ``driver_state`` once the operator has read the
robot's state).

Statuses: plans and sequences ``running`` -> ``done`` | ``cancelled`` | ``failed`` |
``interrupted``;
simulations ``running`` -> ``done`` | ``failed`` | ``interrupted``; commits ``running`` ->
``completed`` | ``stopped`` | ``failed`` | ``interrupted``.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["History", "Interrupted"]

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
    finished REAL,
    pick TEXT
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
CREATE TABLE IF NOT EXISTS sequences (
    id TEXT PRIMARY KEY,
    created REAL NOT NULL,
    scene TEXT NOT NULL,
    request TEXT NOT NULL,
    n_tasks INTEGER NOT NULL,
    order_mode TEXT NOT NULL,
    status TEXT NOT NULL,
    planned_order TEXT,
    feasible INTEGER,
    reason TEXT,
    digest TEXT,
    time_s REAL,
    summary TEXT,
    finished REAL
);
CREATE TABLE IF NOT EXISTS simulations (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    plan_id TEXT NOT NULL,
    created REAL NOT NULL,
    digest TEXT NOT NULL,
    success INTEGER NOT NULL,
    reason TEXT,
    outcome TEXT,
    status TEXT NOT NULL DEFAULT 'done',
    finished REAL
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
    finished REAL,
    acknowledged REAL,
    driver_state TEXT
);
"""

#: Columns added after the first release: (table, column, declaration), added to an older file.
_ADDED_COLUMNS = (
    ("plans", "pick", "TEXT"),
    ("simulations", "status", "TEXT NOT NULL DEFAULT 'done'"),
    ("simulations", "finished", "REAL"),
    ("commits", "acknowledged", "REAL"),
    ("commits", "driver_state", "TEXT"),
    ("simulations", "kind", "TEXT NOT NULL DEFAULT 'plan'"),
    ("commits", "kind", "TEXT NOT NULL DEFAULT 'plan'"),
)

#: The reason stored with what was running when the server stopped.
INTERRUPTED_REASON = (
    "interrupted: the server stopped while this was running (marked at the next start)"
)


@dataclass(frozen=True)
class Interrupted:
    """What :meth:`History.mark_interrupted` found running: ids per table, and the time."""

    at: float
    plans: tuple[str, ...]
    simulations: tuple[int, ...]
    commits: tuple[int, ...]
    sequences: tuple[str, ...] = ()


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
            # WAL + NORMAL: a committed transaction survives the process being killed; only a
            # power cut may lose the last ones (never corrupting the file).
            self._db.execute("PRAGMA synchronous=NORMAL")
            self._db.execute("PRAGMA busy_timeout=5000")
            self._db.executescript(_SCHEMA)
            for table, column, decl in _ADDED_COLUMNS:
                have = {r[1] for r in self._db.execute(f"PRAGMA table_info({table})")}
                if column not in have:
                    self._db.execute(f"ALTER TABLE {table} ADD COLUMN {column} {decl}")

    def mark_interrupted(self) -> Interrupted:
        """Mark every plan, sequence, simulation and commit still ``running`` as
        ``interrupted`` (the server stopped under them), with the time and
        :data:`INTERRUPTED_REASON`; one transaction. Called once at start, before anything new
        runs."""
        now = time.time()
        with self._lock:
            db = self._db
            db.execute("BEGIN IMMEDIATE")
            try:
                plans = [r[0] for r in db.execute("SELECT id FROM plans WHERE status = 'running'")]
                sims = [
                    r[0] for r in db.execute("SELECT id FROM simulations WHERE status = 'running'")
                ]
                commits = [
                    r[0] for r in db.execute("SELECT id FROM commits WHERE status = 'running'")
                ]
                seqs = [
                    r[0] for r in db.execute("SELECT id FROM sequences WHERE status = 'running'")
                ]
                for table in ("plans", "sequences", "simulations", "commits"):
                    db.execute(
                        f"UPDATE {table} SET status = 'interrupted', reason = ?, finished = ? "
                        "WHERE status = 'running'",
                        (INTERRUPTED_REASON, now),
                    )
                db.execute("COMMIT")
            except BaseException:
                db.execute("ROLLBACK")
                raise
        return Interrupted(now, tuple(plans), tuple(sims), tuple(commits), tuple(seqs))

    def integrity(self) -> str:
        """SQLite's ``PRAGMA integrity_check``: ``"ok"`` for an intact file."""
        with self._lock:
            return str(self._db.execute("PRAGMA integrity_check").fetchone()[0])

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
        self,
        plan_id: str,
        scene: str,
        method: str,
        alpha: float,
        target: tuple[float, ...],
        *,
        pick: dict[str, Any] | None = None,
    ) -> None:
        """A plan begins; ``pick`` is the object it moves (index, centroid, extent, id)."""
        self._exec(
            "INSERT INTO plans (id, created, scene, method, alpha, target_x, target_y, "
            "target_yaw, status, pick) VALUES (?, ?, ?, ?, ?, ?, ?, ?, 'running', ?)",
            (
                plan_id,
                time.time(),
                scene,
                method,
                float(alpha),
                *map(float, target),
                None if pick is None else json.dumps(pick),
            ),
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

    # ------------------------------------------------------------------ sequences

    def sequence_started(self, sequence_id: str, scene: str, request: dict[str, Any]) -> None:
        """A sequence begins; ``request`` is its task file document (tasks, order)."""
        self._exec(
            "INSERT INTO sequences (id, created, scene, request, n_tasks, order_mode, status) "
            "VALUES (?, ?, ?, ?, ?, ?, 'running')",
            (
                sequence_id,
                time.time(),
                scene,
                json.dumps(request),
                len(request.get("tasks", [])),
                str(request.get("order", "auto")),
            ),
        )

    def sequence_finished(
        self,
        sequence_id: str,
        status: str,
        *,
        feasible: bool | None = None,
        reason: str = "",
        digest: str | None = None,
        order: list[int] | None = None,
        time_s: float | None = None,
        summary: dict | None = None,
    ) -> None:
        self._exec(
            "UPDATE sequences SET status = ?, feasible = ?, reason = ?, digest = ?, "
            "planned_order = ?, time_s = ?, summary = ?, finished = ? WHERE id = ?",
            (
                status,
                None if feasible is None else int(bool(feasible)),
                reason,
                digest,
                None if order is None else json.dumps(order),
                time_s,
                None if summary is None else json.dumps(summary, default=float),
                time.time(),
                sequence_id,
            ),
        )

    # ------------------------------------------------------------------ simulations, commits

    def simulation_started(self, plan_id: str, digest: str, *, kind: str = "plan") -> int:
        """A simulation of a plan or a sequence (``kind``, ``plan_id`` then the sequence's id)
        begins (``running``, not a success); returns its row id."""
        cur = self._exec(
            "INSERT INTO simulations (plan_id, created, digest, success, status, kind) "
            "VALUES (?, ?, ?, 0, 'running', ?)",
            (plan_id, time.time(), digest, kind),
        )
        return int(cur.lastrowid)

    def simulation_finished(
        self, sim_id: int, status: str, success: bool, reason: str, outcome: dict
    ) -> None:
        self._exec(
            "UPDATE simulations SET status = ?, success = ?, reason = ?, outcome = ?, "
            "finished = ? WHERE id = ?",
            (
                status,
                int(bool(success)),
                reason,
                json.dumps(outcome, default=float),
                time.time(),
                sim_id,
            ),
        )

    def simulation(
        self, plan_id: str, digest: str, success: bool, reason: str, outcome: dict
    ) -> int:
        """A finished simulation in one row (started and finished at once); its id."""
        sim_id = self.simulation_started(plan_id, digest)
        self.simulation_finished(sim_id, "done", success, reason, outcome)
        return sim_id

    def passed_simulation(self, digest: str) -> bool:
        """Whether a plan with exactly this content digest succeeded in simulation."""
        rows = self._rows(
            "SELECT 1 FROM simulations WHERE digest = ? AND success = 1 LIMIT 1", (digest,)
        )
        return bool(rows)

    def simulation_results(self, digest: str) -> list[bool]:
        """Whether each finished simulation of exactly this content digest succeeded, oldest
        first (a running or interrupted one is none)."""
        rows = self._rows(
            "SELECT success FROM simulations WHERE digest = ? AND status IN ('done', 'failed') "
            "ORDER BY id",
            (digest,),
        )
        return [bool(r["success"]) for r in rows]

    def commit_started(self, plan_id: str, digest: str, driver: str, *, kind: str = "plan") -> int:
        """A commit of a plan or a sequence (``kind``) begins; returns its row id."""
        cur = self._exec(
            "INSERT INTO commits (plan_id, created, digest, driver, status, kind) "
            "VALUES (?, ?, ?, ?, 'running', ?)",
            (plan_id, time.time(), digest, driver, kind),
        )
        return int(cur.lastrowid)

    def commit_finished(self, commit_id: int, status: str, reason: str) -> None:
        self._exec(
            "UPDATE commits SET status = ?, reason = ?, finished = ? WHERE id = ?",
            (status, reason, time.time(), commit_id),
        )

    def unacknowledged_commits(self) -> list[dict[str, Any]]:
        """Interrupted commits whose robot state the operator has not yet acknowledged, oldest
        first: while there is one, nothing may be committed."""
        return self._rows(
            "SELECT id, plan_id, created, digest, driver, status, reason, finished FROM commits "
            "WHERE status = 'interrupted' AND acknowledged IS NULL ORDER BY id"
        )

    def acknowledge_commits(self, driver_state: dict[str, Any]) -> list[int]:
        """Record that the operator read the robot's state (``driver_state``, as the driver
        reported it) after the interrupted commits; returns their ids."""
        ids = [r["id"] for r in self.unacknowledged_commits()]
        now = time.time()
        for cid in ids:
            self._exec(
                "UPDATE commits SET acknowledged = ?, driver_state = ? WHERE id = ?",
                (now, json.dumps(driver_state), cid),
            )
        return ids

    # ------------------------------------------------------------------ reading

    def recent(self, limit: int = 50) -> dict[str, list[dict[str, Any]]]:
        """The newest ``limit`` plans (with their iterate count), sequences, simulations and
        commits."""
        plans = self._rows(
            "SELECT p.id, p.created, p.scene, p.method, p.alpha, p.target_x, p.target_y, "
            "p.target_yaw, p.status, p.feasible, p.reason, p.digest, p.iterations, p.time_s, "
            "p.finished, p.pick, "
            "(SELECT COUNT(*) FROM iterates i WHERE i.plan_id = p.id) AS n_iterates "
            "FROM plans p ORDER BY p.created DESC LIMIT ?",
            (limit,),
        )
        for p in plans:
            p["feasible"] = None if p["feasible"] is None else bool(p["feasible"])
            p["pick"] = None if p["pick"] is None else json.loads(p["pick"])
        seqs = self._rows(
            "SELECT id, created, scene, n_tasks, order_mode, status, planned_order, feasible, "
            "reason, digest, time_s, finished FROM sequences ORDER BY created DESC LIMIT ?",
            (limit,),
        )
        for q in seqs:
            q["feasible"] = None if q["feasible"] is None else bool(q["feasible"])
            q["planned_order"] = (
                None if q["planned_order"] is None else json.loads(q["planned_order"])
            )
        sims = self._rows(
            "SELECT id, plan_id, kind, created, digest, status, success, reason, finished "
            "FROM simulations ORDER BY id DESC LIMIT ?",
            (limit,),
        )
        for s in sims:
            s["success"] = bool(s["success"])
        commits = self._rows(
            "SELECT id, plan_id, kind, created, digest, driver, status, reason, finished, "
            "acknowledged, driver_state FROM commits ORDER BY id DESC LIMIT ?",
            (limit,),
        )
        for c in commits:
            c["driver_state"] = None if c["driver_state"] is None else json.loads(c["driver_state"])
        return {"plans": plans, "sequences": seqs, "simulations": sims, "commits": commits}

    def iterates(self, plan_id: str) -> list[dict[str, Any]]:
        return self._rows(
            "SELECT iteration, stage, best_cost, best_F, best_H, best_violation, n_feasible, "
            "elapsed_s FROM iterates WHERE plan_id = ? ORDER BY rowid",
            (plan_id,),
        )
