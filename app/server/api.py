"""The HTTP API (FastAPI, OpenAPI at ``/docs``) and the operator page (``/``, ``app/static``).

Endpoints (all JSON; errors answer ``{"detail": "<what to do>"}`` with a 4xx status):

* ``GET /api/scenes``; ``POST /api/session/scene {"name"}``; ``GET /api/session``;
  ``PUT /api/session/target {"x", "y", "yaw", "alpha"?}``;
  ``PUT /api/session/pick {"index"} | {"point": [x, y, z]}``
* ``POST /api/plans {"method", "alpha"?, "target"?}`` -> 202 ``{"id"}``;
  ``GET /api/plans/{id}``; ``GET /api/plans/{id}/events`` (Server-Sent Events: ``iterate`` per
  solver iterate, ``motion`` when a feasible plan's motion is being built and when it is done,
  with its time and per-step timings, then ``result``, ``cancelled`` or ``error``);
  ``POST /api/plans/{id}/cancel``; ``POST /api/plans/{id}/simulate``;
  ``POST /api/plans/{id}/commit``
* ``POST /api/sequences {"tasks": [{"pick", "target": [x, y, yaw], "alpha"}, ...], "order"?}``
  -> 202 ``{"id"}`` (a rearrangement: each task planned jointly on the scene the previous ones
  leave); ``GET /api/sequences/{id}`` (state, per task results); ``GET /api/sequences/{id}/file``
  (the ``pnp-sequence/2`` document with its content hash); ``GET /api/sequences/{id}/events``
  (Server-Sent Events: ``sequence`` with the order, per task ``task_started``, its ``iterate`` s
  and ``task_planned``, then ``result``, ``cancelled`` or ``error``);
  ``POST /api/sequences/{id}/cancel``; ``POST /api/sequences/{id}/simulate`` (every task in one
  SAPIEN world); ``POST /api/sequences/{id}/commit`` (only that exact sequence, by content hash,
  after it passed simulation; the driver runs it task by task)
* ``GET /api/driver``; ``POST /api/driver/stop``; ``POST /api/driver/acknowledge``;
  ``GET /api/history``

Pydantic models live here only, at the edge; the :class:`app.server.session.Session` behind
them speaks plain Python.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import secrets
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path as FilePath
from typing import Annotated, Any, Literal

from fastapi import FastAPI, Header, Path, Query, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, RedirectResponse, StreamingResponse
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, Strict, create_model
from starlette.exceptions import HTTPException as StarletteHTTPException

from app.drivers.base import DriverError
from app.errors import InputError, PnpError
from app.server.session import ConflictError, NotFoundError, Session
from app.server.settings import ServerSettings

__all__ = ["STATIC_DIR", "create_app"]

log = logging.getLogger(__name__)

STATIC_DIR = FilePath(__file__).resolve().parents[1] / "static"

Method = Literal["joint", "sequential", "sampling"]


# --------------------------------------------------------------------------------------------
# Models at the edge
# --------------------------------------------------------------------------------------------


#: The half extent (m) of the workspace a target may lie in, about the robot base: beyond the
#: arm's reach (0.82 m to the flange, about 1 m with the hand) nothing can be placed. The loaded
#: scene's table and place region narrow it further (answered 409: they change with the scene).
WORKSPACE_HALF_EXTENT = 1.5

#: A plan id: 12 lowercase hex digits (``uuid4().hex[:12]``).
PLAN_ID_PATTERN = "^[0-9a-f]{12}$"


PlanId = Annotated[
    str,
    Path(
        min_length=12,
        max_length=12,
        pattern=PLAN_ID_PATTERN,
        description="a plan id (POST /api/plans answers it)",
    ),
]

SequenceId = Annotated[
    str,
    Path(
        min_length=12,
        max_length=12,
        pattern=PLAN_ID_PATTERN,
        description="a sequence id (POST /api/sequences answers it)",
    ),
]

#: OpenAPI links from a started plan to the operations on it (the stateful tests follow them).
PLAN_LINKS = {
    name: {"operationId": op, "parameters": {"plan_id": "$response.body#/id"}}
    for name, op in (
        ("GetPlan", "get_plan"),
        ("GetPlanEvents", "get_plan_events"),
        ("GetPlanFile", "get_plan_file"),
        ("CancelPlan", "cancel_plan"),
        ("SimulatePlan", "simulate_plan"),
        ("CommitPlan", "commit_plan"),
    )
}


#: The same from a started sequence.
SEQUENCE_LINKS = {
    name: {"operationId": op, "parameters": {"sequence_id": "$response.body#/id"}}
    for name, op in (
        ("GetSequence", "get_sequence"),
        ("GetSequenceEvents", "get_sequence_events"),
        ("GetSequenceFile", "get_sequence_file"),
        ("CancelSequence", "cancel_sequence"),
        ("SimulateSequence", "simulate_sequence"),
        ("CommitSequence", "commit_sequence"),
    )
}


class ErrorOut(BaseModel):
    """Every 4xx answer: one readable sentence that names the field or says what to do."""

    detail: str = Field(description="what is wrong (naming the field) and what to do")


class _Strict(BaseModel):
    # strict: a number is a JSON number (no "0.5" strings, no booleans), as the schema says.
    model_config = ConfigDict(extra="forbid", strict=True)


def _coordinate(axis: str) -> Any:
    return Field(
        ge=-WORKSPACE_HALF_EXTENT,
        le=WORKSPACE_HALF_EXTENT,
        allow_inf_nan=False,
        description=f"world {axis} of the placement (m), within the robot's workspace; it must "
        "also lie in the loaded scene's place region (409 otherwise)",
    )


class TargetXY(_Strict):
    x: float = _coordinate("x")
    y: float = _coordinate("y")
    yaw: float = Field(
        0.0, allow_inf_nan=False, description="yaw about world z (rad), wrapped to [-pi, pi)"
    )


class TargetIn(TargetXY):
    alpha: float | None = Field(
        None,
        gt=0.0,
        allow_inf_nan=False,
        description="target weight alpha (a finite number > 0); unchanged if left out",
    )


class PlanIn(_Strict):
    method: Method = Field("joint", description="joint | sequential | sampling")
    alpha: float | None = Field(
        None,
        gt=0.0,
        allow_inf_nan=False,
        description="target weight alpha (a finite number > 0); the session's if left out",
    )
    target: TargetXY | None = Field(None, description="the session's target if left out")


def _integral(v: Any) -> Any:
    """A JSON number with no fraction (``2.0``) is an integer, as JSON Schema has it; anything
    else goes on to the strict integer check (no strings, no booleans, no fractions)."""
    if isinstance(v, float) and v.is_integer():
        return int(v)
    return v


class PickByIndex(_Strict):
    index: Annotated[int, BeforeValidator(_integral)] = Field(
        ge=0, le=999, description="the observed object's index (GET /api/session: scene.objects)"
    )


Coordinate = Annotated[float, Field(ge=-3.0, le=3.0, allow_inf_nan=False)]


class PickByPoint(_Strict):
    point: list[Coordinate] = Field(
        min_length=3,
        max_length=3,
        description="a world point [x, y, z] (m): the observed object nearest to it (within "
        "0.05 m) is picked",
    )


#: The most tasks a sequence holds (the core's limit).
MAX_TASKS = 8


class TaskIn(_Strict):
    """One task of a sequence, as in a task file."""

    pick: PickByIndex | PickByPoint = Field(
        description='the object to move: {"index": i} (GET /api/session: scene.objects) or '
        '{"point": [x, y, z]} (the observed object nearest to it)'
    )
    # A JSON array is a tuple here (strict mode takes only Python tuples); its numbers stay
    # strict (no strings, no booleans).
    target: tuple[
        Annotated[float, Strict(), _coordinate("x")],
        Annotated[float, Strict(), _coordinate("y")],
        Annotated[float, Strict(), Field(allow_inf_nan=False)],
    ] = Field(
        strict=False,
        description="the placement [x, y, yaw] (m, m, rad): x and y within the robot's "
        "workspace (and the loaded scene's place region, 409 otherwise), yaw about world z "
        "(wrapped to [-pi, pi))",
    )
    alpha: float = Field(
        gt=0.0, allow_inf_nan=False, description="target weight alpha (a finite number > 0)"
    )


class SequenceIn(_Strict):
    tasks: list[TaskIn] = Field(
        min_length=1,
        max_length=MAX_TASKS,
        description=f"1 to {MAX_TASKS} tasks on the loaded scene, in the operator's order",
    )
    order: Literal["auto", "given"] = Field(
        "auto",
        description="auto: reorder so that a target is cleared before an object goes there; "
        "given: keep the list order (the result reports the order it needs)",
    )


class SequenceCreated(BaseModel):
    id: str = Field(pattern=PLAN_ID_PATTERN, description="the sequence's id")
    status: str = Field(description="queued (the sequence runs on the job thread)")
    events: str = Field(description="where its Server-Sent Events stream is")


class PlanCreated(BaseModel):
    id: str = Field(pattern=PLAN_ID_PATTERN, description="the plan's id")
    status: str = Field(description="queued (the plan runs on the job thread)")
    events: str = Field(description="where its Server-Sent Events stream is")


def _scene_in(names: tuple[str, ...]) -> type[BaseModel]:
    """The body of ``POST /api/session/scene``: ``name`` is one of the shipped scenes (an enum in
    the OpenAPI), never a path."""
    if names:
        kind: Any = Literal[names]  # type: ignore[valid-type]
        field = Field(description="a shipped scene name (GET /api/scenes); never a path")
    else:  # an empty catalogue: nothing can be loaded, still a well-formed schema
        kind = str
        field = Field(min_length=1, max_length=128, description="a shipped scene name")
    return create_model("SceneIn", __base__=_Strict, name=(kind, field))


def _errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    """The declared 4xx answers of one operation, every one ``{"detail": string}``."""
    return {c: {"model": ErrorOut, "description": _ERROR_TEXT[c]} for c in codes}


_ERROR_TEXT = {
    400: "the scene could not be loaded (its capture or perception failed; the detail says why)",
    401: "missing or wrong token (a server that listens beyond localhost)",
    404: "no such plan or sequence in this session",
    409: "not possible now: the server is starting, a plan is running, the target is off the "
    "loaded scene's table or place region, no passed simulation, the driver is busy (the "
    "detail says why)",
    422: "a request that does not match the schema (the detail names the field)",
}


def _loc(loc: tuple) -> str:
    """A field's name from a validation error's location: ``tasks[1].target[0]`` (list items
    by index; the member tried of a union, a model's name, left out)."""
    out = ""
    for p in loc:
        if p == "body" or (isinstance(p, str) and p[:1].isupper()):
            continue
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out or "body"


def _validation_detail(exc: RequestValidationError) -> str:
    """One readable sentence for a request that does not match the schema, naming the field:
    ``alpha: Input should be greater than 0`` (several joined with ``;``)."""
    parts = []
    for e in exc.errors():
        if e.get("type") == "json_invalid":
            ctx = e.get("ctx", {}).get("error", "")
            return f"malformed JSON in the request body: {ctx}".strip(": ")
        loc = tuple(e.get("loc", ()))
        where = loc[0] if loc else "body"
        name = _loc(loc) if where == "body" else _loc(loc[1:]) if len(loc) > 1 else where
        if where in ("path", "query", "header"):
            name = f"{name} ({where})"
        msg = str(e.get("msg", "invalid"))
        if e.get("type") == "missing" and where == "body" and len(loc) == 1:
            msg = "a JSON object is required"
        parts.append(f"{name}: {msg}")
    return "; ".join(parts) or "invalid request"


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
        return err(422, _validation_detail(exc))

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        # A body that is not decodable JSON (bytes that are not UTF-8) is a request that does
        # not match the schema, answered as every other one: 422 naming the body.
        if exc.status_code == 400 and exc.detail == "There was an error parsing the body":
            return err(422, "body: not a JSON document (it could not be decoded)")
        return JSONResponse(
            {"detail": str(exc.detail)}, status_code=exc.status_code, headers=exc.headers
        )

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
        if not given and authorization and authorization.lower().startswith("bearer "):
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

    from app.scenes.catalog import list_scenes

    SceneIn = _scene_in(tuple(e.name for e in list_scenes()))

    @app.get(
        "/api/scenes",
        tags=["session"],
        summary="The shipped scenes",
        operation_id="get_scenes",
        responses=_errors(409),
    )
    def get_scenes() -> dict[str, Any]:
        return {"scenes": sess().scenes()}

    @app.get(
        "/api/session",
        tags=["session"],
        summary="The shared session",
        operation_id="get_session",
        responses=_errors(409),
    )
    def get_session() -> dict[str, Any]:
        s = sess()
        st = s.state()
        st["viser"] = (
            {"port": settings.viser_port, "host": settings.viser_host or settings.host}
            if settings.viser
            else None
        )
        return st

    def post_scene(body: BaseModel) -> dict[str, Any]:
        s = sess()
        s.load_scene(body.name)  # type: ignore[attr-defined]
        return s.state()

    # The body model is made here (its enum is the catalogue's names): annotate it for real, not
    # as the string that postponed annotations leave.
    post_scene.__annotations__["body"] = SceneIn
    app.post(
        "/api/session/scene",
        tags=["session"],
        summary="Load a scene",
        operation_id="load_scene",
        responses=_errors(400, 409, 422),
    )(post_scene)

    @app.put(
        "/api/session/target",
        tags=["session"],
        summary="Set the target placement (and alpha)",
        operation_id="set_target",
        responses=_errors(409, 422),
    )
    def put_target(body: TargetIn) -> dict[str, Any]:
        return sess().set_target(body.x, body.y, body.yaw, body.alpha)

    @app.put(
        "/api/session/pick",
        tags=["session"],
        summary="Choose the object to move (by index, or the one nearest to a point)",
        operation_id="set_pick",
        responses=_errors(409, 422),
    )
    def put_pick(body: PickByIndex | PickByPoint) -> dict[str, Any]:
        if isinstance(body, PickByIndex):
            return sess().set_pick(index=body.index)
        return sess().set_pick(point=tuple(body.point))

    # ------------------------------------------------------------------ plans

    @app.post(
        "/api/plans",
        status_code=202,
        tags=["plans"],
        summary="Start a plan",
        operation_id="start_plan",
        responses={202: {"links": PLAN_LINKS}, **_errors(409, 422)},
    )
    def post_plan(body: PlanIn) -> PlanCreated:
        t = None if body.target is None else (body.target.x, body.target.y, body.target.yaw)
        job = sess().submit_plan(body.method, body.alpha, t)
        return PlanCreated(id=job.id, status=job.status, events=f"/api/plans/{job.id}/events")

    @app.get(
        "/api/plans/{plan_id}",
        tags=["plans"],
        summary="A plan",
        operation_id="get_plan",
        responses=_errors(404, 409, 422),
    )
    def get_plan(plan_id: PlanId) -> dict[str, Any]:
        return sess().plan(plan_id).to_dict()

    @app.get(
        "/api/plans/{plan_id}/file",
        tags=["plans"],
        summary="The plan file (pnp-plan/2 JSON with its content hash)",
        operation_id="get_plan_file",
        responses=_errors(404, 409, 422),
    )
    def get_plan_file(plan_id: PlanId) -> dict[str, Any]:
        job = sess().plan(plan_id)
        if job.plan_doc is None:
            raise ConflictError(f"plan {plan_id} is {job.status}: it has no plan file yet")
        return job.plan_doc

    @app.get(
        "/api/plans/{plan_id}/events",
        tags=["plans"],
        summary="The plan's iterates and result as Server-Sent Events",
        operation_id="get_plan_events",
        response_class=StreamingResponse,
        responses={200: {"content": {"text/event-stream": {}}}, **_errors(404, 409, 422)},
    )
    def get_events(
        plan_id: PlanId,
        since: Annotated[int, Query(ge=0, le=1_000_000)] = 0,
        last_event_id: Annotated[str, Header(max_length=32)] = "",
    ) -> StreamingResponse:
        return _event_stream(sess().plan(plan_id), since, last_event_id)

    @app.post(
        "/api/plans/{plan_id}/cancel",
        tags=["plans"],
        summary="Cancel a plan",
        operation_id="cancel_plan",
        responses=_errors(404, 409, 422),
    )
    def cancel_plan(plan_id: PlanId) -> dict[str, Any]:
        return sess().cancel_plan(plan_id).to_dict()

    @app.post(
        "/api/plans/{plan_id}/simulate",
        status_code=202,
        tags=["plans"],
        summary="Run the plan in SAPIEN",
        operation_id="simulate_plan",
        responses=_errors(404, 409, 422),
    )
    def simulate(plan_id: PlanId) -> dict[str, Any]:
        run = sess().simulate(plan_id)
        return {"plan_id": plan_id, **run.to_dict()}

    @app.post(
        "/api/plans/{plan_id}/commit",
        status_code=202,
        tags=["plans"],
        summary="Send a simulated plan to the robot driver",
        operation_id="commit_plan",
        responses=_errors(401, 404, 409, 422),
    )
    def commit(
        plan_id: PlanId,
        authorization: Annotated[str, Header(max_length=1024)] = "",
        x_pnp_token: Annotated[str, Header(max_length=1024)] = "",
    ) -> dict[str, Any]:
        require_token(authorization, x_pnp_token)
        return sess().commit(plan_id).to_dict()

    # ------------------------------------------------------------------ sequences

    @app.post(
        "/api/sequences",
        status_code=202,
        tags=["sequences"],
        summary="Start a sequence (a rearrangement: several tasks, each planned on the scene "
        "the previous ones leave)",
        operation_id="start_sequence",
        responses={202: {"links": SEQUENCE_LINKS}, **_errors(409, 422)},
    )
    def post_sequence(body: SequenceIn) -> SequenceCreated:
        doc = {
            "tasks": [
                {
                    "pick": t.pick.model_dump(),
                    "target": [t.target[0], t.target[1], _wrap(t.target[2])],
                    "alpha": t.alpha,
                }
                for t in body.tasks
            ],
            "order": body.order,
        }
        job = sess().submit_sequence(doc)
        return SequenceCreated(
            id=job.id, status=job.status, events=f"/api/sequences/{job.id}/events"
        )

    @app.get(
        "/api/sequences/{sequence_id}",
        tags=["sequences"],
        summary="A sequence: its state, order and per task results",
        operation_id="get_sequence",
        responses=_errors(404, 409, 422),
    )
    def get_sequence(sequence_id: SequenceId) -> dict[str, Any]:
        return sess().sequence(sequence_id).to_dict()

    @app.get(
        "/api/sequences/{sequence_id}/file",
        tags=["sequences"],
        summary="The sequence file (pnp-sequence/2 JSON with its content hash)",
        operation_id="get_sequence_file",
        responses=_errors(404, 409, 422),
    )
    def get_sequence_file(sequence_id: SequenceId) -> dict[str, Any]:
        job = sess().sequence(sequence_id)
        if job.doc is None:
            raise ConflictError(f"sequence {sequence_id} is {job.status}: it has no file yet")
        return job.doc

    @app.get(
        "/api/sequences/{sequence_id}/events",
        tags=["sequences"],
        summary="The sequence's order, per task its start, iterates and plan, and the result "
        "as Server-Sent Events",
        operation_id="get_sequence_events",
        response_class=StreamingResponse,
        responses={200: {"content": {"text/event-stream": {}}}, **_errors(404, 409, 422)},
    )
    def get_sequence_events(
        sequence_id: SequenceId,
        since: Annotated[int, Query(ge=0, le=1_000_000)] = 0,
        last_event_id: Annotated[str, Header(max_length=32)] = "",
    ) -> StreamingResponse:
        return _event_stream(sess().sequence(sequence_id), since, last_event_id)

    @app.post(
        "/api/sequences/{sequence_id}/cancel",
        tags=["sequences"],
        summary="Cancel a sequence",
        operation_id="cancel_sequence",
        responses=_errors(404, 409, 422),
    )
    def cancel_sequence(sequence_id: SequenceId) -> dict[str, Any]:
        return sess().cancel_sequence(sequence_id).to_dict()

    @app.post(
        "/api/sequences/{sequence_id}/simulate",
        status_code=202,
        tags=["sequences"],
        summary="Run the whole sequence in one SAPIEN world, task after task",
        operation_id="simulate_sequence",
        responses=_errors(404, 409, 422),
    )
    def simulate_sequence(sequence_id: SequenceId) -> dict[str, Any]:
        run = sess().simulate_sequence(sequence_id)
        return {"sequence_id": sequence_id, **run.to_dict()}

    @app.post(
        "/api/sequences/{sequence_id}/commit",
        status_code=202,
        tags=["sequences"],
        summary="Send a simulated sequence to the robot driver (task by task)",
        operation_id="commit_sequence",
        responses=_errors(401, 404, 409, 422),
    )
    def commit_sequence(
        sequence_id: SequenceId,
        authorization: Annotated[str, Header(max_length=1024)] = "",
        x_pnp_token: Annotated[str, Header(max_length=1024)] = "",
    ) -> dict[str, Any]:
        require_token(authorization, x_pnp_token)
        return sess().commit_sequence(sequence_id).to_dict()

    # ------------------------------------------------------------------ driver and history

    @app.get(
        "/api/driver",
        tags=["driver"],
        summary="The robot driver's state",
        operation_id="get_driver",
        responses=_errors(409),
    )
    def get_driver() -> dict[str, Any]:
        return sess().driver_status()

    @app.post(
        "/api/driver/stop",
        tags=["driver"],
        summary="Stop the robot now",
        operation_id="stop_driver",
        responses=_errors(409),
    )
    def stop_driver() -> dict[str, Any]:
        return sess().stop_driver()

    @app.post(
        "/api/driver/acknowledge",
        tags=["driver"],
        summary="Read and acknowledge the robot's state after an interrupted commit",
        operation_id="acknowledge_driver",
        responses=_errors(409),
    )
    def acknowledge_driver() -> dict[str, Any]:
        return sess().acknowledge_driver()

    @app.get(
        "/api/history",
        tags=["history"],
        summary="Plans, simulations and commits",
        operation_id="get_history",
        responses=_errors(409, 422),
    )
    def history(limit: Annotated[int, Query(ge=1, le=500)] = 50) -> dict[str, Any]:
        return sess().history.recent(limit)

    return app


def _wrap(yaw: float) -> float:
    return float((yaw + math.pi) % (2 * math.pi) - math.pi)


def _event_stream(job: Any, since: int, last_event_id: str) -> StreamingResponse:
    """A job's events (a plan's, a sequence's) as Server-Sent Events, from ``since`` (or after
    the ``Last-Event-ID`` a reconnecting client sends) to the job's end."""
    cursor = since
    if last_event_id.strip().isdigit():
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


class _Unauthorized(PnpError):
    """A commit without the right token on a server that listens beyond localhost."""
