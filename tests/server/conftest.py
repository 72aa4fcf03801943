"""Shared fixtures of the server tests: one started session (planner, scene) for the whole run,
small planner settings, a temporary history database, and a live uvicorn on a free port."""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path

import pytest

WEIGHTS = Path(__file__).resolve().parents[2] / "app" / "planning" / "weights" / "grasp_model.pt"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def small_settings(db: Path, **kw):
    from app.server.settings import ServerSettings

    base = dict(
        db=db,
        viser=False,
        n_starts=8,
        outer_iterations=3,
        inner_iterations=8,
        grasp_samples=64,
        weights=WEIGHTS if WEIGHTS.is_file() else None,
        allow_untrained=not WEIGHTS.is_file(),
        driver_speed=0.0,
        scene="clutter-5-a",
    )
    base.update(kw)
    return ServerSettings(**base)


@pytest.fixture(scope="session")
def server_db(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("server") / "history.sqlite3"


@pytest.fixture(scope="session")
def scene_cache() -> dict:
    return {}


@pytest.fixture(scope="session")
def session(server_db, scene_cache):
    """A started, warmed-up session on clutter-5-a with a small planner."""
    from app.server.history import History
    from app.server.session import Session

    settings = small_settings(server_db)
    s = Session(settings, History(server_db), scene_cache=scene_cache)
    s.start()
    yield s
    s.close()
    s.history.close()


@pytest.fixture(scope="session")
def client(session):
    from fastapi.testclient import TestClient

    from app.server.api import create_app

    with TestClient(create_app(session.settings, session)) as c:
        yield c


@pytest.fixture(scope="session")
def live_server(session):
    """The app under a real uvicorn on a free port; yields its base URL."""
    import uvicorn

    from app.server.api import create_app

    port = free_port()
    config = uvicorn.Config(
        create_app(session.settings, session), host="127.0.0.1", port=port, log_level="warning"
    )
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    t0 = time.monotonic()
    while not server.started:
        if time.monotonic() - t0 > 20 or not thread.is_alive():
            raise RuntimeError("uvicorn did not start")
        time.sleep(0.05)
    yield f"http://127.0.0.1:{port}"
    server.should_exit = True
    thread.join(timeout=10)


@pytest.fixture(scope="session")
def make_settings():
    """``make_settings(db, **overrides)``: the small test settings."""
    return small_settings


@pytest.fixture
def idle(session):
    """Cancel any running plan and wait for it to end (before a test that plans)."""
    wait_idle(session)
    return session


def wait_idle(session, timeout: float = 120.0) -> None:
    """Cancel whatever plan or sequence runs and wait until it has ended."""
    for job in (session.latest_plan(), session.latest_sequence()):
        if job is None:
            continue
        if not job.finished:
            job.cancel_requested.set()
        t0 = time.monotonic()
        while not job.finished:
            assert time.monotonic() - t0 < timeout, f"{job.kind} {job.id} did not end"
            time.sleep(0.05)
