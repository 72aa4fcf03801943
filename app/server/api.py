"""The HTTP API (FastAPI, OpenAPI at ``/docs``) and the operator page (``/``, ``app/static``).

Endpoints (all JSON; errors answer ``{"detail": "<what to do>"}`` with a 4xx status):

* ``GET /api/scenes``; ``POST /api/session/scene {"name"}``; ``GET /api/session``;
  ``PUT /api/session/target {"x", "y", "yaw", "alpha"?}``
* ``POST /api/plans {"method", "alpha"?, "target"?}`` -> 202 ``{"id"}``;
  ``GET /api/plans/{id}``; ``GET /api/plans/{id}/events`` (Server-Sent Events: ``iterate`` per
  solver iterate, ``motion`` when a feasible plan's motion is being built and when it is done,
  with its time and per-step timings, then ``result``, ``cancelled`` or ``error``);
  ``POST /api/plans/{id}/cancel``; ``POST /api/plans/{id}/simulate``;
  ``POST /api/plans/{id}/commit``
* ``GET /api/driver``; ``POST /api/driver/stop``; ``GET /api/history``

Pydantic models live here only, at the edge; the :class:`app.server.session.Session` behind
them speaks plain Python.
"""

from __future__ import annotations

import asyncio
import json
import logging
import secrets
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import FastAPI, Header, Query, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, RedirectResponse, StreamingResponse
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, ConfigDict, Field

from app.drivers.base import DriverError
from app.errors import InputError, PnpError
from app.server.session import ConflictError, NotFoundError, Session
from app.server.settings import ServerSettings

__all__ = ["STATIC_DIR", "create_app"]

log = logging.getLogger(__name__)

STATIC_DIR = Path(__file__).resolve().parents[1] / "static"

Method = Literal["joint", "sequential", "sampling"]


# --------------------------------------------------------------------------------------------
# Models at the edge
# --------------------------------------------------------------------------------------------


class ErrorOut(BaseModel):
    detail: str


class SceneIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str = Field(description="a shipped scene name (GET /api/scenes); never a path")


class TargetXY(BaseModel):
    model_config = ConfigDict(extra="forbid")
    x: float = Field(description="world x of the placement (m)")
    y: float = Field(description="world y of the placement (m)")
    yaw: float = Field(0.0, description="yaw about world z (rad)")


class TargetIn(TargetXY):
    alpha: float | None = Field(
        None, description="target weight alpha (> 0); unchanged if left out"
    )


class PlanIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    method: Method = "joint"
    alpha: float | None = Field(None, description="> 0; the session's alpha if left out")
    target: TargetXY | None = Field(None, description="the session's target if left out")


class PlanCreated(BaseModel):
    id: str
    status: str
    events: str


_ERRORS: dict[int | str, dict[str, Any]] = {
    400: {"model": ErrorOut, "description": "invalid input (the detail names the field)"},
    401: {"model": ErrorOut, "description": "missing or wrong token"},
    404: {"model": ErrorOut, "description": "no such plan"},
    409: {"model": ErrorOut, "description": "not possible now (the detail says why)"},
    422: {"model": ErrorOut, "description": "malformed request body"},
}


def _loc(loc: tuple) -> str:
    return ".".join(str(p) for p in loc if p not in ("body",)) or "body"


# --------------------------------------------------------------------------------------------
# The app
# --------------------------------------------------------------------------------------------


def create_app(
    settings: ServerSettings | None = None,
    session: Session | None = None,
    *,
    on_startup: Any = None,
) -> FastAPI:
    """The FastAPI app of the workstation.

    Args:
        settings: server settings (default: from the environment).
        session: a started :class:`Session` to serve; when None the app builds one from
            ``settings`` at start-up (history, planner warm-up, scene) and closes it at shutdown.
        on_startup: optional callable ``(session) -> None`` run after the session started (the
            viser view hooks in here).
    """
    settings = settings or ServerSettings()
    owned = session is None

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if app.state.session is None:
            from app.server.history import History

            s = Session(settings, History(settings.db))
            await asyncio.to_thread(s.start)
            app.state.session = s
        if on_startup is not None:
            on_startup(app.state.session)
        yield
        if owned and app.state.session is not None:
            await asyncio.to_thread(app.state.session.close)
            app.state.session.history.close()

    app = FastAPI(
        title="pnp workstation",
        version="0.1.0",
        description="Joint pick-and-place planning: scenes, targets, plans streamed as "
        "Server-Sent Events, SAPIEN simulation, commits to the robot driver, history.",
        lifespan=lifespan,
    )
    app.state.session = session
    app.state.settings = settings

    def sess() -> Session:
        s = app.state.session
        if s is None:
            raise ConflictError("the server is still starting up; try again in a few seconds")
        return s

    # ------------------------------------------------------------------ errors

    def err(status: int, detail: str) -> JSONResponse:
        return JSONResponse({"detail": detail}, status_code=status)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        parts = []
        for e in exc.errors():
            if e.get("type") == "json_invalid":
                ctx = e.get("ctx", {}).get("error", "")
                return err(422, f"malformed JSON in the request body: {ctx}".strip(": "))
            parts.append(f"{_loc(tuple(e.get('loc', ())))}: {e.get('msg', 'invalid')}")
        return err(422, "; ".join(parts) or "invalid request")

    @app.exception_handler(InputError)
    async def _input(request: Request, exc: InputError) -> JSONResponse:
        return err(400, str(exc))

    @app.exception_handler(NotFoundError)
    async def _not_found(request: Request, exc: NotFoundError) -> JSONResponse:
        return err(404, str(exc))

    @app.exception_handler(ConflictError)
    async def _conflict(request: Request, exc: ConflictError) -> JSONResponse:
        return err(409, str(exc))

    @app.exception_handler(DriverError)
    async def _driver(request: Request, exc: DriverError) -> JSONResponse:
        return err(409, str(exc))

    @app.exception_handler(PnpError)
    async def _pnp(request: Request, exc: PnpError) -> JSONResponse:
        return err(400, str(exc))

    def require_token(authorization: str | None, x_pnp_token: str | None) -> None:
        if settings.local and not settings.token:
            return
        want = settings.token or ""
        given = x_pnp_token
        if given is None and authorization and authorization.lower().startswith("bearer "):
            given = authorization[7:].strip()
        if not given or not secrets.compare_digest(given.encode(), want.encode()):
            raise _Unauthorized(
                "this server listens beyond localhost: commits need the token, as "
                "'Authorization: Bearer <token>' or 'X-PNP-Token: <token>'"
            )

    @app.exception_handler(_Unauthorized)
    async def _unauth(request: Request, exc: _Unauthorized) -> JSONResponse:
        return err(401, str(exc))

    # ------------------------------------------------------------------ page

    @app.get("/", include_in_schema=False)
    def index() -> RedirectResponse:
        return RedirectResponse("/static/index.html")

    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")

    @app.get("/favicon.ico", include_in_schema=False)
    def favicon() -> FileResponse:
        return FileResponse(STATIC_DIR / "favicon.svg", media_type="image/svg+xml")

    # ------------------------------------------------------------------ scenes and session

    @app.get("/api/scenes", tags=["session"], summary="The shipped scenes")
    def get_scenes() -> dict[str, Any]:
        return {"scenes": sess().scenes()}

    @app.get("/api/session", tags=["session"], summary="The shared session")
    def get_session() -> dict[str, Any]:
        s = sess()
        st = s.state()
        st["viser"] = (
            {"port": settings.viser_port, "host": settings.viser_host or settings.host}
            if settings.viser
            else None
        )
        return st

    @app.post("/api/session/scene", tags=["session"], summary="Load a scene", responses=_ERRORS)
    def post_scene(body: SceneIn) -> dict[str, Any]:
        s = sess()
        s.load_scene(body.name)
        return s.state()

    @app.put(
        "/api/session/target",
        tags=["session"],
        summary="Set the target placement (and alpha)",
        responses=_ERRORS,
    )
    def put_target(body: TargetIn) -> dict[str, Any]:
        return sess().set_target(body.x, body.y, body.yaw, body.alpha)

    # ------------------------------------------------------------------ plans

    @app.post(
        "/api/plans",
        status_code=202,
        tags=["plans"],
        summary="Start a plan",
        responses=_ERRORS,
    )
    def post_plan(body: PlanIn) -> PlanCreated:
        t = None if body.target is None else (body.target.x, body.target.y, body.target.yaw)
        job = sess().submit_plan(body.method, body.alpha, t)
        return PlanCreated(id=job.id, status=job.status, events=f"/api/plans/{job.id}/events")

    @app.get("/api/plans/{plan_id}", tags=["plans"], summary="A plan", responses=_ERRORS)
    def get_plan(plan_id: str) -> dict[str, Any]:
        return sess().plan(plan_id).to_dict()

    @app.get(
        "/api/plans/{plan_id}/file",
        tags=["plans"],
        summary="The plan file (pnp-plan/1 JSON with its content hash)",
        responses=_ERRORS,
    )
    def get_plan_file(plan_id: str) -> dict[str, Any]:
        job = sess().plan(plan_id)
        if job.plan_doc is None:
            raise ConflictError(f"plan {plan_id} is {job.status}: it has no plan file yet")
        return job.plan_doc

    @app.get(
        "/api/plans/{plan_id}/events",
        tags=["plans"],
        summary="The plan's iterates and result as Server-Sent Events",
        response_class=StreamingResponse,
        responses={200: {"content": {"text/event-stream": {}}}, **_ERRORS},
    )
    def get_events(
        plan_id: str,
        since: Annotated[int, Query(ge=0, le=1_000_000)] = 0,
        last_event_id: Annotated[str | None, Header()] = None,
    ) -> StreamingResponse:
        job = sess().plan(plan_id)
        cursor = since
        if last_event_id is not None and last_event_id.strip().isdigit():
            cursor = int(last_event_id.strip()) + 1

        async def stream() -> AsyncIterator[str]:
            nonlocal cursor
            idle = 0.0
            while True:
                events, finished = job.events_since(cursor)
                for ev in events:
                    payload = json.dumps(ev["data"], default=str)
                    yield f"id: {cursor}\nevent: {ev['event']}\ndata: {payload}\n\n"
                    cursor += 1
                if finished and not events:
                    events, _ = job.events_since(cursor)
                    if not events:
                        return
                    continue
                if events:
                    idle = 0.0
                else:
                    await asyncio.sleep(0.05)
                    idle += 0.05
                    if idle >= 10.0:
                        idle = 0.0
                        yield ": keep-alive\n\n"

        return StreamingResponse(
            stream(),
            media_type="text/event-stream",
            headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
        )

    @app.post(
        "/api/plans/{plan_id}/cancel", tags=["plans"], summary="Cancel a plan", responses=_ERRORS
    )
    def cancel_plan(plan_id: str) -> dict[str, Any]:
        return sess().cancel_plan(plan_id).to_dict()

    @app.post(
        "/api/plans/{plan_id}/simulate",
        status_code=202,
        tags=["plans"],
        summary="Run the plan in SAPIEN",
        responses=_ERRORS,
    )
    def simulate(plan_id: str) -> dict[str, Any]:
        run = sess().simulate(plan_id)
        return {"plan_id": plan_id, **run.to_dict()}

    @app.post(
        "/api/plans/{plan_id}/commit",
        status_code=202,
        tags=["plans"],
        summary="Send a simulated plan to the robot driver",
        responses=_ERRORS,
    )
    def commit(
        plan_id: str,
        authorization: Annotated[str | None, Header()] = None,
        x_pnp_token: Annotated[str | None, Header()] = None,
    ) -> dict[str, Any]:
        require_token(authorization, x_pnp_token)
        return sess().commit(plan_id).to_dict()

    # ------------------------------------------------------------------ driver and history

    @app.get("/api/driver", tags=["driver"], summary="The robot driver's state")
    def get_driver() -> dict[str, Any]:
        return sess().driver_status()

    @app.post("/api/driver/stop", tags=["driver"], summary="Stop the robot now")
    def stop_driver() -> dict[str, Any]:
        return sess().stop_driver()

    @app.get("/api/history", tags=["history"], summary="Plans, simulations and commits")
    def history(limit: Annotated[int, Query(ge=1, le=500)] = 50) -> dict[str, Any]:
        return sess().history.recent(limit)

    return app


class _Unauthorized(PnpError):
    """A commit without the right token on a server that listens beyond localhost."""
