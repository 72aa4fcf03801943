"""Sequences over the HTTP API (FastAPI TestClient on the shared session, the real planner):
a rearrangement planned with its events streamed per task and per iterate, bad task files
answered 422 naming the task and the field, the commit gate (refused before the simulation and
for a changed sequence, accepted after that exact sequence passed), the driver running it task by
task."""

from __future__ import annotations

import copy

import pytest
from fastapi.testclient import TestClient

from tests.server.test_server_api import read_event_stream, wait_for

NO_SEQUENCE = "0123456789ab"

#: clutter-4-a (objects: 0 cracker box, 1 sugar box, 2 soup can, 3 gelatin box): the sugar box
#: to the front of the place region, then from there back into the gap between the boxes; both
#: plans (the test planner, seeded) succeed in one SAPIEN world (with the test planner's 8
#: starts the can's grasps fail in simulation, 3 cm of lift).
TASKS = [
    {"pick": {"index": 1}, "target": [0.72, 0.15, 0.0], "alpha": 10.0},
    {"pick": {"index": 1}, "target": [0.64, 0.28, 0.0], "alpha": 10.0},
]


def read_sequence_events(client: TestClient, sequence_id: str) -> list[tuple[str, dict]]:
    """The sequence's events as ``[(event, data)]``, to the stream's end."""
    return read_event_stream(client, f"/api/sequences/{sequence_id}/events")


GOOD = {"pick": {"index": 2}, "target": [0.63, 0.28, 0.0], "alpha": 1.0}


@pytest.mark.parametrize(
    ("body", "status", "words"),
    [
        # Against the schema: 422, the detail names the task and the field.
        ({"tasks": [GOOD, {**GOOD, "alpha": 0}]}, 422, "tasks[1].alpha: Input should be greater"),
        ({"tasks": [GOOD, {**GOOD, "alpha": "1"}]}, 422, "tasks[1].alpha:"),
        ({"tasks": [{**GOOD, "target": [0.6, 0.2]}]}, 422, "tasks[0].target[2]: Field required"),
        ({"tasks": [{**GOOD, "target": [0.6, "0.2", 0]}]}, 422, "tasks[0].target[1]: Input should"),
        ({"tasks": [{**GOOD, "target": [5.0, 0.2, 0.0]}]}, 422, "tasks[0].target[0]:"),
        ({"tasks": [GOOD, GOOD, {**GOOD, "target": [0.6, None, 0]}]}, 422, "tasks[2].target[1]"),
        ({"tasks": [GOOD, {"pick": {"index": 2}, "target": [0.6, 0.2, 0]}]}, 422, "tasks[1].alpha"),
        ({"tasks": [GOOD, {**GOOD, "pick": {"index": -1}}]}, 422, "tasks[1].pick.index:"),
        ({"tasks": [GOOD, {**GOOD, "pick": {"mask": "m.png"}}]}, 422, "tasks[1].pick"),
        ({"tasks": [{**GOOD, "pick": {"point": [0.6, 0.2]}}]}, 422, "tasks[0].pick.point"),
        ({"tasks": [{**GOOD, "speed": 2}]}, 422, "tasks[0].speed: Extra inputs"),
        ({"tasks": []}, 422, "tasks: List should have at least 1 item"),
        ({"tasks": [GOOD] * 9}, 422, "tasks: List should have at most 8 items"),
        ({"tasks": [GOOD], "order": "random"}, 422, "order: Input should be 'auto' or 'given'"),
        ({}, 422, "tasks: Field required"),
        # Valid by the schema, not on the loaded scene: 409, naming the task and the field.
        ({"tasks": [GOOD, {**GOOD, "pick": {"index": 99}}]}, 409, "tasks[1].pick.index"),
        # (a JSON number without a fraction is an integer, as the schema's JSON Schema has it)
        ({"tasks": [GOOD, {**GOOD, "pick": {"index": 99.0}}]}, 409, "tasks[1].pick.index"),
        ({"tasks": [GOOD, {**GOOD, "pick": {"index": 1.5}}]}, 422, "tasks[1].pick.index"),
        ({"tasks": [{**GOOD, "target": [0.3, -0.3, 0.0]}]}, 409, "tasks[0].target"),
        ({"tasks": [{**GOOD, "pick": {"point": [0.0, -1.0, 0.5]}}]}, 409, "tasks[0].pick.point"),
    ],
)
def test_a_bad_task_is_refused_naming_the_task_and_the_field(client, idle, body, status, words):
    r = client.post("/api/sequences", json=body)
    assert r.status_code == status, r.text
    assert list(r.json()) == ["detail"]
    assert words in r.json()["detail"], r.json()["detail"]
    assert idle.latest_sequence() is None or idle.latest_sequence().finished


@pytest.mark.parametrize(
    ("method", "path"),
    [
        ("get", f"/api/sequences/{NO_SEQUENCE}"),
        ("get", f"/api/sequences/{NO_SEQUENCE}/events"),
        ("get", f"/api/sequences/{NO_SEQUENCE}/file"),
        ("post", f"/api/sequences/{NO_SEQUENCE}/simulate"),
        ("post", f"/api/sequences/{NO_SEQUENCE}/commit"),
        ("post", f"/api/sequences/{NO_SEQUENCE}/cancel"),
    ],
)
def test_an_unknown_sequence_is_a_404(client, method, path):
    r = client.request(method.upper(), path)
    assert r.status_code == 404 and "no sequence" in r.json()["detail"], r.text
    r = client.request(method.upper(), path.replace(NO_SEQUENCE, "nope"))
    assert r.status_code == 422 and "sequence_id (path)" in r.json()["detail"], r.text


def test_a_sequence_is_planned_streamed_simulated_and_committed(client, idle):
    from app.server.view import SessionView
    from tests.server.conftest import free_port

    r = client.post("/api/session/scene", json={"name": "clutter-4-a"})
    assert r.status_code == 200, r.text
    view = SessionView(idle, "127.0.0.1", free_port())
    view.start()
    try:
        _plan_stream_simulate_commit(client, idle, view)
    finally:
        view.stop()
        wait_for(lambda: not idle.committing)
        client.post("/api/session/scene", json={"name": "clutter-5-a"})


def _plan_stream_simulate_commit(client, session, view):
    r = client.post("/api/sequences", json={"tasks": TASKS, "order": "auto"})
    assert r.status_code == 202, r.text
    sid = r.json()["id"]
    assert r.json()["events"] == f"/api/sequences/{sid}/events"
    # One job at a time: no plan, no other sequence, no scene change while it runs.
    r = client.post("/api/plans", json={"method": "joint"})
    assert r.status_code == 409 and f"sequence {sid}" in r.json()["detail"], r.text
    events = read_sequence_events(client, sid)
    kinds = [e for e, _ in events]
    assert kinds[0] == "sequence" and kinds[-1] == "result", kinds
    assert events[0][1]["order"] == [0, 1]
    # Per task: its start, its iterates (tagged with the task), its plan; in the order planned.
    body = kinds[1:-1]
    starts = [i for i, k in enumerate(body) if k == "task_started"]
    planned = [i for i, k in enumerate(body) if k == "task_planned"]
    assert len(starts) == len(planned) == 2 and starts[0] == 0, body
    assert starts[0] < planned[0] < starts[1] < planned[1] == len(body) - 1, body
    for step, (a, b) in enumerate(zip(starts, planned, strict=True)):
        its = [d for e, d in events[1 + a + 1 : 1 + b]]
        assert its and all(e == "iterate" for e in body[a + 1 : b]), body
        assert {(d["step"], d["task"]) for d in its} == {(step, step)}
        assert [d["iteration"] for d in its] == sorted(d["iteration"] for d in its)
    rows = [d for e, d in events if e == "task_planned"]
    assert [r_["task"] for r_ in rows] == [0, 1]
    for row in rows:
        assert row["feasible"] and row["ok"] and row["motion"]["ok"], row
        assert 0.0 < row["p_grasp"] <= 1.0 and 0.0 < row["p_place"] <= 1.0
    assert [r_["pick_id"] for r_ in rows] == ["sugar1", "sugar1"]

    seq = client.get(f"/api/sequences/{sid}").json()
    assert seq["status"] == "done" and seq["feasible"] is True and seq["order"] == [0, 1]
    assert [t["task"] for t in seq["tasks"]] == [0, 1]
    assert seq["tasks"][1]["target"] == pytest.approx([0.64, 0.28, 0.0])
    assert len(seq["digest"]) == 64 and seq["simulation"] is None
    doc = client.get(f"/api/sequences/{sid}/file").json()
    from app.plan_file import content_hash

    assert doc["format"] == "pnp-sequence/2" and doc["content_hash"] == seq["digest"]
    assert content_hash(doc) == seq["digest"] and len(doc["steps"]) == 2
    # A replay of the stream gives the same events.
    assert [e for e, _ in read_sequence_events(client, sid)] == kinds
    # The 3-D view draws the moved object (the sugar box, moved twice) where the plan leaves it.
    job = session.sequence(sid)
    assert view.show_sequence(job) == 1
    placed = job.plan.scenes[-1].objects[1].mean(axis=0)
    assert abs(placed[0] - 0.64) < 0.03 and abs(placed[1] - 0.28) < 0.03

    # Commit before any simulation: refused, saying why.
    r = client.post(f"/api/sequences/{sid}/commit")
    assert r.status_code == 409, r.text
    assert "has not passed a simulation" in r.json()["detail"]
    assert f"/api/sequences/{sid}/simulate" in r.json()["detail"]

    r = client.post(f"/api/sequences/{sid}/simulate")
    assert r.status_code == 202, r.text
    sim = wait_for(
        lambda: (
            (q := client.get(f"/api/sequences/{sid}").json())["simulation"]["status"]
            in ("done", "failed")
            and q
        )
    )["simulation"]
    assert sim["digest"] == seq["digest"] and sim["recorded_frames"] > 0
    assert sim["success"], sim
    assert [t["task"] for t in sim["tasks"]] == [0, 1] and all(t["success"] for t in sim["tasks"])
    assert sim["outcome"]["untouched_undisturbed"] is True
    # The view replays the whole simulated sequence: the tasks' recordings one after the other.
    run = job.simulation
    wait_for(lambda: run.done.is_set() and view._recording is run.recording, timeout=30)
    assert len(run.recording.t) == sim["recorded_frames"]
    t = run.recording.t
    assert t[0] == 0.0 and bool((t[1:] > t[:-1]).all())
    assert run.recording.arm_q.shape == (len(t), 7)
    assert len(run.recording.T_world_obj) == len(t)
    wait_for(lambda: view.replayed_frames > 0, timeout=30)

    # A changed sequence (the second target moved) is another content: refused though the
    # first one passed.
    changed = copy.deepcopy(TASKS)
    changed[1]["target"] = [0.64, 0.30, 0.0]
    r = client.post("/api/sequences", json={"tasks": changed})
    assert r.status_code == 202, r.text
    other = r.json()["id"]
    assert read_sequence_events(client, other)[-1][0] == "result"
    other_seq = client.get(f"/api/sequences/{other}").json()
    assert other_seq["digest"] != seq["digest"]
    r = client.post(f"/api/sequences/{other}/commit")
    assert r.status_code == 409 and "has not passed a simulation" in r.json()["detail"], r.text
    # The simulated sequence edited after its simulation: its content no longer matches the
    # hash that passed, refused.
    job = session.sequence(sid)
    kept = job.doc
    job.doc = copy.deepcopy(kept)
    job.doc["steps"][1]["request"]["target"][1] = 0.25
    try:
        r = client.post(f"/api/sequences/{sid}/commit")
        assert r.status_code == 409 and "modified" in r.json()["detail"], r.text
    finally:
        job.doc = kept

    # That exact sequence passed: accepted, the driver runs it task by task.
    r = client.post(f"/api/sequences/{sid}/commit")
    assert r.status_code == 202, r.text
    assert r.json()["kind"] == "sequence" and r.json()["n_tasks"] == 2
    done = wait_for(
        lambda: (d := client.get("/api/driver").json())["commit"]["status"] != "running" and d
    )
    c = done["commit"]
    assert c["status"] == "completed", c
    assert c["progress"] == 1.0 and c["plan_id"] == sid
    assert (c["step"], c["task"], c["n_tasks"]) == (1, 1, 2)
    h = client.get("/api/history").json()
    assert h["commits"][0]["plan_id"] == sid and h["commits"][0]["kind"] == "sequence"
    assert h["commits"][0]["status"] == "completed"
    rows = {q["id"]: q for q in h["sequences"]}
    assert rows[sid]["status"] == "done" and rows[sid]["digest"] == seq["digest"]
    assert rows[sid]["planned_order"] == [0, 1] and rows[sid]["n_tasks"] == 2
    assert any(
        s["plan_id"] == sid and s["kind"] == "sequence" and s["success"] for s in h["simulations"]
    )


def test_a_sequence_is_one_job_at_a_time_and_is_cancelled(client, idle):
    # Eight tasks (the can back and forth): long enough to be running when the next request
    # comes.
    targets = [[0.63, 0.28, 0.0], [0.63, 0.20, 0.0]] * 4
    body = {"tasks": [{**GOOD, "target": t} for t in targets], "order": "given"}
    r = client.post("/api/sequences", json=body)
    assert r.status_code == 202, r.text
    sid = r.json()["id"]
    for method, path, req in (
        ("POST", "/api/session/scene", {"name": "clutter-4-a"}),
        ("POST", "/api/plans", {"method": "joint"}),
        ("POST", "/api/sequences", body),
        ("PUT", "/api/session/pick", {"index": 0}),
    ):
        r = client.request(method, path, json=req)
        assert r.status_code == 409, (path, r.text)
        assert f"sequence {sid}" in r.json()["detail"]
        assert f"/api/sequences/{sid}/cancel" in r.json()["detail"]
    r = client.post(f"/api/sequences/{sid}/cancel")
    assert r.status_code == 200
    kinds = [e for e, _ in read_sequence_events(client, sid)]
    assert kinds[-1] == "cancelled" and "result" not in kinds, kinds
    seq = client.get(f"/api/sequences/{sid}").json()
    assert seq["status"] == "cancelled" and seq["digest"] is None
    r = client.post(f"/api/sequences/{sid}/simulate")
    assert r.status_code == 409 and "only a planned sequence" in r.json()["detail"]
    r = client.post(f"/api/sequences/{sid}/commit")
    assert r.status_code == 409 and "no planned content" in r.json()["detail"]
    row = next(q for q in client.get("/api/history").json()["sequences"] if q["id"] == sid)
    assert row["status"] == "cancelled" and row["n_tasks"] == 8


def test_the_schema_states_the_sequence_routes(client):
    doc = client.get("/openapi.json").json()
    paths = doc["paths"]
    for path, verbs in (
        ("/api/sequences", ["post"]),
        ("/api/sequences/{sequence_id}", ["get"]),
        ("/api/sequences/{sequence_id}/file", ["get"]),
        ("/api/sequences/{sequence_id}/events", ["get"]),
        ("/api/sequences/{sequence_id}/cancel", ["post"]),
        ("/api/sequences/{sequence_id}/simulate", ["post"]),
        ("/api/sequences/{sequence_id}/commit", ["post"]),
    ):
        assert sorted(paths[path]) == verbs, path
    schemas = doc["components"]["schemas"]
    assert schemas["SequenceIn"]["additionalProperties"] is False
    assert schemas["SequenceIn"]["properties"]["tasks"]["maxItems"] == 8
    assert schemas["SequenceIn"]["properties"]["order"]["enum"] == ["auto", "given"]
    task = schemas["TaskIn"]
    assert task["required"] == ["pick", "target", "alpha"]
    assert task["properties"]["alpha"] == {
        "type": "number",
        "exclusiveMinimum": 0.0,
        "title": "Alpha",
        "description": task["properties"]["alpha"]["description"],
    }
    target = task["properties"]["target"]
    assert target["minItems"] == target["maxItems"] == 3
    assert target["prefixItems"][0]["maximum"] == 1.5
    links = paths["/api/sequences"]["post"]["responses"]["202"]["links"]
    assert links["CommitSequence"]["parameters"] == {"sequence_id": "$response.body#/id"}
