"""The HTTP API end to end (FastAPI TestClient on one shared session): scenes, target, plans
streamed over SSE, simulation, commit rules, cancel, history across a restart, bad input."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient


def read_sse(client: TestClient, plan_id: str, stop_after: str | None = None):
    """The plan's events as ``[(event, data)]``; stops at the stream's end (or ``stop_after``)."""
    return read_event_stream(client, f"/api/plans/{plan_id}/events", stop_after)


def read_event_stream(client: TestClient, url: str, stop_after: str | None = None):
    """An event stream's events as ``[(event, data)]``, to its end (or ``stop_after``)."""
    out = []
    with client.stream("GET", url) as r:
        assert r.status_code == 200
        assert r.headers["content-type"].startswith("text/event-stream")
        event = None
        for line in r.iter_lines():
            if line.startswith("event: "):
                event = line[7:]
            elif line.startswith("data: "):
                out.append((event, json.loads(line[6:])))
                if stop_after is not None and event == stop_after:
                    break
    return out


def wait_for(fn, timeout: float = 300.0, every: float = 0.2):
    t0 = time.monotonic()
    while True:
        v = fn()
        if v:
            return v
        assert time.monotonic() - t0 < timeout, "timed out"
        time.sleep(every)


def test_scenes_and_session(client):
    r = client.get("/api/scenes")
    assert r.status_code == 200
    scenes = {s["name"]: s for s in r.json()["scenes"]}
    assert "clutter-5-a" in scenes and scenes["clutter-5-a"]["current"]
    s = client.get("/api/session").json()
    assert s["scene"]["name"] == "clutter-5-a"
    assert s["scene"]["simulated"] is True
    region = s["scene"]["place_region"]
    assert region["min"][0] < region["max"][0]


def test_set_target_and_alpha(client, session):
    r = client.put("/api/session/target", json={"x": 0.6, "y": 0.2, "yaw": 4.0, "alpha": 2.0})
    assert r.status_code == 200, r.text
    t = r.json()
    assert (t["x"], t["y"], t["alpha"]) == (0.6, 0.2, 2.0)
    assert math.isclose(t["yaw"], 4.0 - 2 * math.pi)  # wrapped to [-pi, pi)
    # alpha stays when left out
    r = client.put("/api/session/target", json={"x": 0.62, "y": 0.24, "yaw": 0.0})
    assert r.json()["alpha"] == 2.0
    client.put("/api/session/target", json={"x": 0.62, "y": 0.24, "yaw": 0.0, "alpha": 1.0})
    assert session.target.x == 0.62 and session.alpha == 1.0


NO_PLAN = "0123456789ab"  # a well-formed plan id that no plan has


@pytest.mark.parametrize(
    ("method", "path", "body", "status", "words"),
    [
        # Against the schema: 422, the detail names the field.
        ("post", "/api/session/scene", {"name": "no-such-scene"}, 422, "name: Input should be"),
        ("post", "/api/session/scene", {"name": "../scenes/clutter-5-a"}, 422, "name:"),
        ("post", "/api/session/scene", {"name": "/etc/passwd"}, 422, "name:"),
        ("post", "/api/session/scene", {"name": ""}, 422, "name:"),
        ("post", "/api/session/scene", None, 422, "body: a JSON object is required"),
        ("put", "/api/session/target", {"x": 5.0, "y": 0.0, "yaw": 0.0}, 422, "x: Input should"),
        ("put", "/api/session/target", {"x": 0.6, "y": 0.2, "alpha": 0}, 422, "alpha:"),
        ("put", "/api/session/target", {"x": 0.6, "y": 0.2, "alpha": -1}, 422, "alpha:"),
        ("put", "/api/session/target", {"x": "0.6", "y": 0.2}, 422, "x:"),
        ("put", "/api/session/target", {"x": True, "y": 0.2}, 422, "x:"),
        ("put", "/api/session/target", {"x": 0.6, "y": 0.2, "z": 1}, 422, "z: Extra inputs"),
        ("post", "/api/plans", {"method": "joint", "alpha": 0.0}, 422, "alpha: Input should be"),
        ("post", "/api/plans", {"method": "magic"}, 422, "method: Input should be"),
        ("post", "/api/plans", {"target": {"x": 2.0, "y": 2.0}}, 422, "target.x:"),
        ("get", "/api/plans/nope", None, 422, "plan_id (path):"),
        ("get", "/api/history?limit=0", None, 422, "limit (query):"),
        # Valid by the schema, not with the scene loaded now: 409.
        ("put", "/api/session/target", {"x": 1.4, "y": 0.0, "yaw": 0.0}, 409, "off the table"),
        ("put", "/api/session/target", {"x": 0.3, "y": -0.3, "yaw": 0}, 409, "place region"),
        ("post", "/api/plans", {"target": {"x": 1.4, "y": 1.4}}, 409, "off the table"),
        # No such plan: 404.
        ("get", f"/api/plans/{NO_PLAN}", None, 404, "no plan"),
        ("post", f"/api/plans/{NO_PLAN}/simulate", None, 404, "no plan"),
        ("post", f"/api/plans/{NO_PLAN}/commit", None, 404, "no plan"),
        ("get", f"/api/plans/{NO_PLAN}/events", None, 404, "no plan"),
    ],
)
def test_bad_input_is_a_4xx_with_a_message(client, method, path, body, status, words):
    r = client.request(method.upper(), path, json=body)
    assert r.status_code == status, r.text
    assert list(r.json()) == ["detail"]
    detail = r.json()["detail"]
    assert isinstance(detail, str) and words in detail, detail


def test_openapi_states_the_constraints_and_the_error_bodies(client):
    doc = client.get("/openapi.json").json()
    schemas = doc["components"]["schemas"]
    assert "HTTPValidationError" not in schemas and "ValidationError" not in schemas
    assert schemas["ErrorOut"]["required"] == ["detail"]
    assert schemas["ErrorOut"]["properties"]["detail"]["type"] == "string"
    for path, ops in doc["paths"].items():
        for verb, op in ops.items():
            codes = [c for c in op["responses"] if c.startswith("4")]
            assert codes, (verb, path)
            for c in codes:
                body = op["responses"][c]["content"]["application/json"]["schema"]
                assert body == {"$ref": "#/components/schemas/ErrorOut"}, (verb, path, c)
            has_input = op.get("parameters") or op.get("requestBody")
            assert ("422" in codes) == bool(has_input), (verb, path, codes)

    def alpha(model):
        return next(a for a in schemas[model]["properties"]["alpha"]["anyOf"] if "type" in a)

    for model in ("PlanIn", "TargetIn"):
        assert alpha(model) == {"type": "number", "exclusiveMinimum": 0.0}
        assert schemas[model]["additionalProperties"] is False
    for model in ("TargetXY", "TargetIn"):
        x = schemas[model]["properties"]["x"]
        assert x["minimum"] == -1.5 and x["maximum"] == 1.5
    assert schemas["PlanIn"]["properties"]["method"]["enum"] == ["joint", "sequential", "sampling"]
    names = [s["name"] for s in client.get("/api/scenes").json()["scenes"]]
    assert schemas["SceneIn"]["properties"]["name"]["enum"] == names
    plan_id = doc["paths"]["/api/plans/{plan_id}"]["get"]["parameters"][0]["schema"]
    assert plan_id["pattern"] == "^[0-9a-f]{12}$" and plan_id["minLength"] == 12
    links = doc["paths"]["/api/plans"]["post"]["responses"]["202"]["links"]
    assert links["GetPlan"]["parameters"] == {"plan_id": "$response.body#/id"}


def test_malformed_json(client):
    for path, method in (("/api/plans", "POST"), ("/api/session/target", "PUT")):
        r = client.request(
            method, path, content=b'{"x": 0.6,', headers={"Content-Type": "application/json"}
        )
        assert r.status_code == 422
        assert "malformed JSON" in r.json()["detail"]


def test_plan_stream_simulate_commit(client, idle):
    # clutter-6-a: a scene whose plan (this small planner, seeded) simulates successfully, so the
    # whole flow runs to a completed commit (its grasp opens the hand spread).
    r = client.post("/api/session/scene", json={"name": "clutter-6-a"})
    assert r.status_code == 200, r.text
    try:
        _plan_stream_simulate_commit(client)
    finally:
        client.post("/api/session/scene", json={"name": "clutter-5-a"})


def _plan_stream_simulate_commit(client):
    r = client.post("/api/plans", json={"method": "joint"})
    assert r.status_code == 202, r.text
    pid = r.json()["id"]
    events = read_sse(client, pid)
    kinds = [e for e, _ in events]
    assert kinds.count("iterate") >= 1 and kinds[-1] == "result", kinds
    # The motion stage: one event when it starts, one with its time when it is built.
    assert kinds[-3:-1] == ["motion", "motion"], kinds
    assert all(k == "iterate" for k in kinds[:-3])
    building, built = [d for e, d in events if e == "motion"]
    assert building == {"status": "building"}
    assert built["status"] == "done" and built["ok"] and built["time_s"] > 0
    assert sum(built["timings"].values()) == pytest.approx(built["time_s"])
    assert set(built["methods"]) == {"pre_grasp", "transfer"}
    assert built["alternative"] == len(built["tried"])  # 0: the plan's own motion
    its = [d["iteration"] for e, d in events if e == "iterate"]
    assert its == sorted(its)
    first, last = events[0][1], [d for e, d in events if e == "iterate"][-1]
    # The stream starts with the grasp stage's candidates; the joint solve (and its
    # restoration step, where a start ended a near miss) has the 8 starts.
    assert first["stage"] == "starts" and len(first["best_x"]) == 15
    assert last["stage"] in ("joint", "restore") and last["n_starts"] == 8
    plan = client.get(f"/api/plans/{pid}").json()
    assert plan["status"] == "done" and plan["n_iterates"] == len(its)
    assert plan["motion"]["available"] and plan["motion"]["time_s"] == built["time_s"]
    assert plan["result"]["iterations"] == its[-1]
    # the grasp's open hand is the plan's: one of the hand's two
    from app.robot.model import HAND_DRIVES

    assert plan["result"]["grasp"]["open_flex"] in (
        HAND_DRIVES.proximal_open,
        HAND_DRIVES.proximal_spread,
    )
    assert len(plan["digest"]) == 64
    doc = client.get(f"/api/plans/{pid}/file").json()
    from app.plan_file import content_hash

    assert doc["format"] == "pnp-plan/2" and doc["content_hash"] == plan["digest"]
    assert content_hash(doc) == plan["digest"]
    # A replay of the stream gives the same events.
    assert [e for e, _ in read_sse(client, pid)] == kinds

    # Commit before any simulation: refused.
    r = client.post(f"/api/plans/{pid}/commit")
    assert r.status_code == 409 and "simulat" in r.json()["detail"]

    assert plan["motion"]["available"], plan["motion"]
    r = client.post(f"/api/plans/{pid}/simulate")
    assert r.status_code == 202, r.text
    sim = wait_for(
        lambda: (
            (p := client.get(f"/api/plans/{pid}").json())["simulation"]["status"]
            in ("done", "failed")
            and p["simulation"]
        )
    )
    assert sim["digest"] == plan["digest"] and sim["recorded_frames"] > 0
    assert sim["success"], sim
    r = client.post(f"/api/plans/{pid}/commit")
    assert r.status_code == 202, r.text
    done = wait_for(
        lambda: (d := client.get("/api/driver").json())["commit"]["status"] != "running" and d
    )
    assert done["commit"]["status"] == "completed", done
    assert done["commit"]["progress"] == 1.0
    commits = client.get("/api/history").json()["commits"]
    assert commits[0]["plan_id"] == pid and commits[0]["status"] == "completed"


def test_cancel_mid_plan_and_one_plan_at_a_time(client, idle):
    pid = client.post("/api/plans", json={"method": "sampling"}).json()["id"]
    r = client.post("/api/plans", json={"method": "joint"})
    assert r.status_code == 409 and pid in r.json()["detail"]
    r = client.post("/api/session/scene", json={"name": "clutter-4-a"})
    assert r.status_code == 409
    first = read_sse(client, pid, stop_after="iterate")
    assert first[0][0] == "iterate"
    r = client.post(f"/api/plans/{pid}/cancel")
    assert r.status_code == 200
    kinds = [e for e, _ in read_sse(client, pid)]
    assert kinds[-1] == "cancelled" and "result" not in kinds
    plan = client.get(f"/api/plans/{pid}").json()
    assert plan["status"] == "cancelled" and plan["result"] is None
    row = next(p for p in client.get("/api/history").json()["plans"] if p["id"] == pid)
    assert row["status"] == "cancelled"


def test_history_survives_a_restart(client, idle, server_db, scene_cache, make_settings):
    session = idle
    from app.server.api import create_app
    from app.server.history import History
    from app.server.session import Session

    before = client.get("/api/history").json()
    assert before["plans"], "an earlier test made plans"
    s2 = Session(
        make_settings(server_db, warmup=False),
        History(server_db),
        planner=session.planner,
        scene_cache=scene_cache,
    )
    s2.start()
    try:
        with TestClient(create_app(s2.settings, s2)) as c2:
            after = c2.get("/api/history").json()
        assert [p["id"] for p in after["plans"]] == [p["id"] for p in before["plans"]]
        assert [p["status"] for p in after["plans"]] == [p["status"] for p in before["plans"]]
        assert after["simulations"] == before["simulations"]
        got = {p["id"]: p["n_iterates"] for p in after["plans"]}
        assert all(got[p["id"]] == p["n_iterates"] for p in before["plans"])
    finally:
        s2.close()
        s2.history.close()


def test_token_beyond_localhost(session, make_settings):
    from app.errors import InputError
    from app.server.api import create_app
    from app.server.settings import check_settings

    with pytest.raises(InputError, match="token"):
        check_settings(make_settings(session.settings.db, host="0.0.0.0"))
    remote = make_settings(session.settings.db, host="0.0.0.0", token="s3cret")
    check_settings(remote)
    with TestClient(create_app(remote, session)) as c:
        r = c.post(f"/api/plans/{NO_PLAN}/commit")
        assert r.status_code == 401 and "token" in r.json()["detail"]
        r = c.post(f"/api/plans/{NO_PLAN}/commit", headers={"Authorization": "Bearer wrong"})
        assert r.status_code == 401
        # The right token passes the check (then the unknown plan is a 404).
        r = c.post(f"/api/plans/{NO_PLAN}/commit", headers={"Authorization": "Bearer s3cret"})
        assert r.status_code == 404
        r = c.post(f"/api/plans/{NO_PLAN}/commit", headers={"X-PNP-Token": "s3cret"})
        assert r.status_code == 404


def test_page_and_openapi(client):
    r = client.get("/", follow_redirects=True)
    assert r.status_code == 200 and "Joint pick-and-place" in r.text
    assert client.get("/static/app.js").status_code == 200
    paths = client.get("/openapi.json").json()["paths"]
    for p in (
        "/api/scenes",
        "/api/session/scene",
        "/api/session/target",
        "/api/plans",
        "/api/plans/{plan_id}",
        "/api/plans/{plan_id}/events",
        "/api/plans/{plan_id}/cancel",
        "/api/plans/{plan_id}/simulate",
        "/api/plans/{plan_id}/commit",
        "/api/driver",
        "/api/driver/stop",
        "/api/history",
    ):
        assert p in paths, p
    assert client.post("/api/driver/stop").status_code == 200


def test_the_server_planner_is_the_planner_defaults_resized(session):
    """The settings size the planner (starts, samples, iterations); every other setting is the
    planner's own default, the same as the CLI's and the benchmark's."""
    from dataclasses import replace

    from app.planning.planner import PlannerConfig

    cfg = session.planner_config()
    s = session.settings
    base = PlannerConfig()
    assert cfg.n_starts == s.n_starts and cfg.n_grasp_samples == s.grasp_samples
    assert cfg.al.outer_iterations == s.outer_iterations
    assert cfg.al.inner.max_iterations == s.inner_iterations
    resized_back = replace(
        cfg,
        n_starts=base.n_starts,
        n_grasp_samples=base.n_grasp_samples,
        seed=base.seed,
        al=replace(
            cfg.al,
            outer_iterations=base.al.outer_iterations,
            inner=replace(cfg.al.inner, max_iterations=base.al.inner.max_iterations),
        ),
    )
    assert resized_back == base


def test_the_server_settings_default_to_the_planner_defaults():
    from app.planning.planner import PlannerConfig
    from app.server.settings import ServerSettings

    fields = ServerSettings.model_fields
    base = PlannerConfig()
    assert fields["n_starts"].default == base.n_starts
    assert fields["grasp_samples"].default == base.n_grasp_samples
    assert fields["outer_iterations"].default == base.al.outer_iterations
    assert fields["inner_iterations"].default == base.al.inner.max_iterations


def test_choose_the_pick_by_index_and_by_point(client, idle):
    session = idle
    s = client.get("/api/session").json()["scene"]
    objects, pick = s["objects"], s["pick"]
    assert len(objects) >= 3 and pick is not None
    assert [o["index"] for o in objects] == list(range(len(objects)))
    first_id, n_before = pick["id"], s["n_object_points"]
    other = next(o for o in objects if o["index"] != pick["index"])
    try:
        r = client.put("/api/session/pick", json={"index": other["index"]})
        assert r.status_code == 200, r.text
        got = r.json()
        assert got["index"] == other["index"] and got["centroid"] == other["centroid"]
        # A simulated scene knows which of its objects that is: the simulation moves it.
        spec_ids = set(session.scene.inputs.spec.object_ids)
        assert got["id"] in spec_ids and got["id"] != first_id
        s = client.get("/api/session").json()["scene"]
        assert s["pick"]["index"] == other["index"] and s["n_object_points"] != n_before
        # Z_O is the chosen object's cloud, the rest (the old pick included) is Z_E.
        ps = session.scene.inputs.planning_scene
        assert np.linalg.norm(ps.Z_O.mean(0) - np.array(other["centroid"])) < 0.02
        # Plans record the pick, in the session and in the history.
        pid = client.post("/api/plans", json={"method": "joint"}).json()["id"]
        assert client.get(f"/api/plans/{pid}").json()["pick"]["index"] == other["index"]
        client.post(f"/api/plans/{pid}/cancel")
        row = next(p for p in client.get("/api/history").json()["plans"] if p["id"] == pid)
        assert row["pick"]["index"] == other["index"] and row["pick"]["id"] == got["id"]
        wait_idle_client(client, pid)

        # By a point: the object nearest to it.
        third = objects[-1]
        r = client.put("/api/session/pick", json={"point": third["centroid"]})
        assert r.status_code == 200 and r.json()["index"] == third["index"], r.text
        for body, status, words in (
            ({"index": 999}, 409, "pick.index"),
            ({"point": [0.0, -1.0, 0.5]}, 409, "no object within"),
            ({"point": [5.0, 0.0, 0.0]}, 422, "point"),
            ({"point": [0.5, 0.0]}, 422, "point"),
            ({}, 422, ""),
            ({"index": 1, "point": [0.5, 0.0, 0.0]}, 422, "Extra inputs"),
            ({"index": "1"}, 422, "index"),
        ):
            r = client.put("/api/session/pick", json=body)
            assert r.status_code == status, (body, r.text)
            assert words in r.json()["detail"], (body, r.text)
    finally:
        client.post("/api/session/scene", json={"name": "clutter-5-a"})
    assert client.get("/api/session").json()["scene"]["pick"]["id"] == first_id


def wait_idle_client(client, pid: str) -> None:
    wait_for(lambda: client.get(f"/api/plans/{pid}").json()["status"] not in ("queued", "running"))


def test_a_plan_request_becomes_the_session_state(client, idle):
    """The page sends method, target and alpha with its plan; they become the session's, so the
    3-D view (bound to the session) shows the same."""
    r = client.post(
        "/api/plans",
        json={"method": "sampling", "alpha": 3.0, "target": {"x": 0.61, "y": 0.21, "yaw": 0.1}},
    )
    assert r.status_code == 202, r.text
    pid = r.json()["id"]
    client.post(f"/api/plans/{pid}/cancel")
    s = client.get("/api/session").json()
    assert s["method"] == "sampling"
    assert s["target"] == pytest.approx({"x": 0.61, "y": 0.21, "yaw": 0.1, "alpha": 3.0})
    wait_idle_client(client, pid)
    client.put("/api/session/target", json={"x": 0.62, "y": 0.24, "yaw": 0.0, "alpha": 1.0})
    idle.set_method("joint")


def test_an_interrupted_commit_needs_the_robot_state_acknowledged(
    idle, tmp_path, scene_cache, make_settings
):
    """A history whose last server stopped during a commit (rows left 'running'): the next
    session marks it interrupted, shows it, and refuses commits until the operator has had the
    driver report the robot's state."""
    from app.server.api import create_app
    from app.server.history import History
    from app.server.session import Session

    db = tmp_path / "crashed.sqlite3"
    before = History(db)
    before.plan_started("aaaaaaaaaaaa", "clutter-5-a", "joint", 1.0, (0.6, 0.2, 0.0))
    cid = before.commit_started("aaaaaaaaaaaa", "d", "sim")
    before.close()  # as a killed server leaves it

    s2 = Session(
        make_settings(db, warmup=False), History(db), planner=idle.planner, scene_cache=scene_cache
    )
    s2.start()
    try:
        assert s2.interrupted.commits == (cid,) and s2.interrupted.plans == ("aaaaaaaaaaaa",)
        with TestClient(create_app(s2.settings, s2)) as c:
            h = c.get("/api/history").json()
            assert h["plans"][0]["status"] == "interrupted"
            assert h["commits"][0]["status"] == "interrupted"
            d = c.get("/api/driver").json()
            assert d["needs_acknowledgement"] and d["interrupted_commits"][0]["id"] == cid
            pid = c.post("/api/plans", json={"method": "joint"}).json()["id"]
            wait_idle_client(c, pid)
            r = c.post(f"/api/plans/{pid}/commit")
            assert r.status_code == 409 and f"commit {cid}" in r.json()["detail"]
            assert "/api/driver/acknowledge" in r.json()["detail"]
            r = c.post("/api/driver/acknowledge")
            assert r.status_code == 200, r.text
            ack = r.json()
            assert ack["acknowledged"] == [cid] and not ack["needs_acknowledgement"]
            assert len(ack["reported_state"]["q"]) == 7
            # Now the commit rule is the usual one: a passed simulation first.
            r = c.post(f"/api/plans/{pid}/commit")
            assert r.status_code == 409 and "acknowledge" not in r.json()["detail"]
            assert c.get("/api/history").json()["commits"][0]["acknowledged"] is not None
    finally:
        s2.close()
        s2.history.close()


def test_choose_the_pick_on_a_recorded_scene(client, idle):
    # A recorded capture (no simulation truth): the pick is chosen from the perceived objects
    # alike, its cloud becomes Z_O, and plans record it.
    r = client.post("/api/session/scene", json={"name": "capture-clutter-6-b"})
    assert r.status_code == 200, r.text
    try:
        s = client.get("/api/session").json()["scene"]
        assert s["simulated"] is False
        objects, pick = s["objects"], s["pick"]
        other = next(o for o in objects if pick is None or o["index"] != pick["index"])
        r = client.put("/api/session/pick", json={"point": other["centroid"]})
        assert r.status_code == 200, r.text
        assert r.json()["index"] == other["index"]
        ps = idle.scene.inputs.planning_scene
        assert np.linalg.norm(ps.Z_O.mean(0) - np.array(other["centroid"])) < 0.02
        pid = client.post("/api/plans", json={"method": "joint"}).json()["id"]
        assert client.get(f"/api/plans/{pid}").json()["pick"]["index"] == other["index"]
        client.post(f"/api/plans/{pid}/cancel")
        wait_idle_client(client, pid)
    finally:
        client.post("/api/session/scene", json={"name": "clutter-5-a"})
