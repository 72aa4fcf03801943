"""Running the workstation: one process, FastAPI under uvicorn (API and operator page) and the
viser 3-D view in its own thread, sharing one warmed-up :class:`app.server.session.Session`."""

from __future__ import annotations

import logging
import sys
from typing import TextIO

from app.server.settings import ServerSettings, check_settings

__all__ = ["serve"]

log = logging.getLogger(__name__)


def _url(host: str, port: int) -> str:
    shown = "127.0.0.1" if host in ("0.0.0.0", "::") else host
    if ":" in shown:
        shown = f"[{shown}]"
    return f"http://{shown}:{port}"


def serve(settings: ServerSettings, out: TextIO = sys.stdout) -> int:
    """Start everything and serve until interrupted; returns the exit code.

    Raises:
        InputError: settings the server must not start with (beyond localhost without a token),
            an unknown start-up scene; PnpError: missing grasp weights (unless
            ``allow_untrained``).
    """
    import uvicorn

    from app.server.api import create_app
    from app.server.history import History
    from app.server.session import Session

    check_settings(settings)
    history = History(settings.db)
    session = Session(settings, history)
    print(f"loading the grasp model and scene {settings.scene!r}, warming up ...", file=out)
    out.flush()
    session.start()
    if session.model_note:
        print(f"warning: {session.model_note}", file=out)
    view = None
    if settings.viser:
        from app.server.view import SessionView

        view = SessionView(session, settings.viser_host or settings.host, settings.viser_port)
        view.start()
    app = create_app(settings, session)
    print(f"operator page  {_url(settings.host, settings.port)}/", file=out)
    print(f"HTTP API docs  {_url(settings.host, settings.port)}/docs", file=out)
    if view is not None:
        print(f"3-D view       {_url(view.host, view.port)}", file=out)
    print(f"history        {settings.db}", file=out)
    if session.warmup_s is not None:
        print(f"planner warmed up in {session.warmup_s:.1f} s", file=out)
    out.flush()
    try:
        uvicorn.run(app, host=settings.host, port=settings.port, log_level="warning")
    finally:
        if view is not None:
            view.stop()
        session.close()
        history.close()
    return 0
