"""The viser 3-D view bound to the shared session: served over HTTP, gizmo read back as
x, y, yaw on the table plane, alpha on a log slider, live iterates, SAPIEN replay, commit gating."""

from __future__ import annotations

import math
import time
import urllib.request

import numpy as np
import pytest

from app.server.view import SessionView, se2_from_pose, yaw_wxyz


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def session_view(session):
    v = SessionView(session, "127.0.0.1", _free_port())
    v.start()
    yield v
    v.stop()


def test_gizmo_pose_is_x_y_yaw():
    for yaw in (-3.0, -0.5, 0.0, 1.2, 3.1):
        x, y, got = se2_from_pose((0.5, -0.1, 0.0), yaw_wxyz(yaw))
        assert (x, y) == (0.5, -0.1) and math.isclose(got, yaw, abs_tol=1e-9)


def test_view_serves_and_follows_the_session(session_view, idle):
    session = idle
    with urllib.request.urlopen(f"http://127.0.0.1:{session_view.port}/", timeout=10) as r:
        assert r.status == 200
    # The gizmo sets the session's target (clamped into the place region, yaw kept).
    r = session.scene.region
    x, y, yaw = session_view.apply_gizmo((r.max[0] + 0.5, r.min[1] + 0.01, 0.3), yaw_wxyz(0.7))
    assert (x, y) == (r.max[0], r.min[1] + 0.01) and math.isclose(yaw, 0.7)
    assert session.target.x == r.max[0] and math.isclose(session.target.yaw, 0.7)
    # ... and a target set elsewhere moves the gizmo and the alpha slider (log10).
    session.set_target(0.6, 0.2, -0.4, alpha=10.0)
    assert np.allclose(session_view.gizmo.position, (0.6, 0.2, session.scene.table_height))
    assert math.isclose(
        se2_from_pose(session_view.gizmo.position, session_view.gizmo.wxyz)[2], -0.4
    )
    assert math.isclose(session_view.gui_alpha.value, 1.0)
    session.set_target(0.62, 0.24, 0.0, alpha=1.0)
    assert math.isclose(session_view.gui_alpha.value, 0.0)


def test_an_alpha_beyond_the_slider_stops_it_at_its_end_and_is_kept(idle):
    """The API takes any alpha > 0; a view started then shows it (the slider at its end) and
    does not change it."""
    session = idle
    t = session.target
    session.set_target(t.x, t.y, t.yaw, alpha=1.366e16)
    view = SessionView(session, "127.0.0.1", _free_port())
    try:
        view.start()
        lo, hi = view.config.log_alpha_range
        assert math.isclose(view.gui_alpha.value, hi)
        assert view.gui_alpha_text.content == "alpha = 1.37e+16"
        session.set_target(t.x, t.y, t.yaw, alpha=1e-9)
        assert math.isclose(view.gui_alpha.value, lo) and session.alpha == 1e-9
    finally:
        view.stop()
        session.set_target(t.x, t.y, t.yaw, alpha=1.0)


def test_view_streams_a_plan_and_replays_the_simulation(session_view, idle):
    session = idle
    job = session.submit_plan(method="joint")
    t0 = time.monotonic()
    while not job.finished:
        assert time.monotonic() - t0 < 300
        time.sleep(0.1)
    assert job.status == "done"
    # The view hears of the finished plan from the job thread right after it finishes.
    t0 = time.monotonic()
    while not session_view.gui_numbers.content.startswith(f"plan {job.id}: **"):
        assert time.monotonic() - t0 < 10, session_view.gui_numbers.content
        time.sleep(0.05)
    with session_view._lock:  # the view's handler of the finished plan has returned
        pass
    assert len(session_view.gui_plot.data[0]) >= job.n_iterates
    # The final plan in its own colour; the live iterates' ghosts are put away.
    assert session_view.final_grasp.visible and session_view.final_place.visible
    assert not session_view.robot_grasp.visible and not session_view.robot_place.visible
    assert "feasible" in session_view.gui_numbers.content
    # A cautioned plan says so (and that it is carried carefully), any other does not.
    text = session_view.gui_numbers.content
    assert ("**caution:** low grasp confidence" in text) == bool(job.result.cautions)
    careful = job.motion_info is not None and job.motion_info["careful"]
    assert ("carried carefully" in text) == careful
    assert careful == (bool(job.result.cautions) and job.motion_info is not None)
    assert session_view.gui_commit.disabled  # nothing simulated yet
    if job.motion is None:
        assert session_view.gui_simulate.disabled
        return
    assert not session_view.gui_simulate.disabled
    run = session.simulate(job.id)
    assert run.done.wait(300)
    assert session_view.gui_commit.disabled == (not run.success)
    assert ("success" if run.success else "failed") in session_view.gui_outcome.content
    session_view.config = type(session_view.config)(replay_speed=0.0)
    session_view.start_replay(run.recording, blocking=True)
    assert session_view.replayed_frames == len(run.recording.t)
    assert session_view.robot_replay.visible
    # The replay's time slider and Play/Pause.
    t = run.recording.t
    assert not session_view.gui_time.disabled and session_view.gui_time.max >= round(t[-1], 2)
    k = session_view.seek_replay(float(t[-1]) / 2)
    assert 0 < k < len(t) - 1 and session_view.gui_time.value == round(float(t[k]), 2)
    paused = session_view._replay_paused.is_set()
    session_view.toggle_replay()
    assert session_view._replay_paused.is_set() != paused
    assert session_view.gui_play.label in ("Play replay", "Pause replay")
    # A failed simulation's contacts are listed and marked where they happened.
    from app.server.session import SimulationRun

    body = run.recording.object_ids[0]
    failed = SimulationRun(
        plan_id=job.id,
        digest=str(job.digest),
        status="done",
        success=False,
        reason="collision",
        outcome={
            "contacts": [
                {
                    "phase": "transfer",
                    "link": "lbr_iiwa_link_6",
                    "body": body,
                    "kind": "robot",
                    "impulse": 0.3,
                    "t_first": float(t[k]),
                    "text": f"lbr_iiwa_link_6 touched {body} during transfer",
                }
            ]
        },
        recording=run.recording,
    )
    assert session_view.show_contacts(failed) == 1
    session_view._simulation(job, failed)
    assert f"touched {body}" in session_view.gui_outcome.content


def test_a_click_on_an_object_in_the_view_makes_it_the_pick(session_view, idle):
    from viser._scene_handles import SceneClickEvent

    from app.server.view import object_on_ray

    session = idle
    objects = session.scene.inputs.perception.objects
    eye = np.asarray(session.scene.inputs.capture.T_world_camera)[:3, 3]
    # A ray from the camera through each object's nearest observed point hits that object.
    for obj in objects:
        p = obj.points[np.argmin(np.linalg.norm(obj.points - eye, axis=1))]
        assert object_on_ray(objects, eye, p - eye) == obj.index
    # A ray over the table's far side, above everything, hits nothing.
    assert object_on_ray(objects, eye, (0.0, 0.0, 1.0)) is None

    target = next(o for o in objects if o.index != session.scene.inputs.perception.pick_index)
    p = target.points[np.argmin(np.linalg.norm(target.points - eye, axis=1))]
    event = SceneClickEvent(
        client=None,
        client_id=0,
        ray_origin=tuple(eye),
        ray_direction=tuple(p - eye),
        screen_pos=(0.5, 0.5),
        modifier=None,
    )
    try:
        session_view._on_scene_click(event)
        assert session.scene.inputs.perception.pick_index == target.index
        assert session.scene.pick_dict()["index"] == target.index
    finally:
        session.load_scene("clutter-5-a")


def test_the_camera_frames_the_table_from_the_operators_side(session_view, idle):
    from app.server.view import operator_camera

    scene = idle.scene
    pos, look = operator_camera(scene.table_min, scene.table_max, scene.table_height, 50.0, 50.0)
    (x0, y0), (x1, y1) = scene.table_min, scene.table_max
    # Beyond the table's far edge from the robot, above it, looking at its centre ...
    assert pos[0] > x1 and pos[2] > scene.table_height + 0.3
    np.testing.assert_allclose(look[:2], [(x0 + x1) / 2, (y0 + y1) / 2])
    # ... with every table corner inside the vertical field of view (and the horizontal one of
    # a 4:3 view), yet filling most of it.
    fwd = (look - pos) / np.linalg.norm(look - pos)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    vertical, horizontal = [], []
    for cx in (x0, x1):
        for cy in (y0, y1):
            d = np.array([cx, cy, scene.table_height]) - pos
            vertical.append(math.degrees(abs(math.atan2(d @ up, d @ fwd))))
            horizontal.append(math.degrees(abs(math.atan2(d @ right, d @ fwd))))
    half_h = math.degrees(math.atan(4 / 3 * math.tan(math.radians(25.0))))
    assert max(vertical) < 25.0 and max(horizontal) < half_h, (vertical, horizontal)
    assert max(max(vertical) / 25.0, max(horizontal) / half_h) > 0.5, (vertical, horizontal)
    # The view's initial camera is set so on load.
    cam = session_view.server.initial_camera
    np.testing.assert_allclose(cam.position, pos)
    np.testing.assert_allclose(cam.look_at, look)


def test_replay_controls_and_contact_markers(session_view, idle):
    """The replay's time slider and Play/Pause, and a failed run's contacts marked, on a
    recording of the scene's objects standing still (the arm at home) for two seconds."""
    from app.planning.motion import MotionConfig
    from app.server.session import SimulationRun
    from app.sim.executor import ExecutionRecording

    session = idle
    truth = session.scene.inputs.capture.truth
    ids = tuple(o["id"] for o in truth["objects"])
    T = np.stack([np.asarray(o["T_world_obj"]) for o in truth["objects"]])
    k_n = 41
    rec = ExecutionRecording(
        t=np.linspace(0.0, 2.0, k_n),
        phase=("pre_grasp",) * k_n,
        arm_q=np.tile(np.asarray(MotionConfig().q_home), (k_n, 1)),
        hand_q=np.zeros((k_n, 8)),
        object_ids=ids,
        T_world_obj=np.repeat(T[None], k_n, axis=0),
    )
    session_view.config = type(session_view.config)(replay_speed=0.0)
    session_view.start_replay(rec, blocking=True)
    assert session_view._replay_paused.is_set()  # played to the end, waits for Play
    assert session_view.gui_play.label == "Play replay" and not session_view.gui_time.disabled
    assert session_view.gui_time.max == 2.0
    k = session_view.seek_replay(1.0)
    assert k == 20 and session_view.gui_time.value == 1.0
    session_view.toggle_replay()
    assert (
        not session_view._replay_paused.is_set() and session_view.gui_play.label == "Pause replay"
    )
    session_view.toggle_replay()
    assert session_view._replay_paused.is_set()

    run = SimulationRun(
        plan_id="0123456789ab",
        digest="x",
        status="done",
        success=False,
        reason="a collision",
        outcome={
            "contacts": [
                {
                    "phase": "transfer",
                    "link": "lbr_iiwa_link_6",
                    "body": ids[1],
                    "kind": "robot",
                    "impulse": 0.3,
                    "t_first": 1.0,
                    "text": f"lbr_iiwa_link_6 touched {ids[1]} during transfer",
                },
                {
                    "phase": "transfer",
                    "link": "reflex_link",
                    "body": "table",
                    "kind": "robot",
                    "impulse": 0.1,
                    "t_first": 1.5,
                    "text": "reflex_link touched table during transfer",
                },
            ]
        },
        recording=rec,
    )
    # The object's contact is marked at the object; the table's has no object to mark.
    assert session_view.show_contacts(run) == 1
    marker = session_view.server.scene._handle_from_node_name["/contacts/0"]
    np.testing.assert_allclose(marker.position, T[1][:3, 3])
    assert session_view.show_contacts(SimulationRun("0123456789ab", "x", outcome={})) == 0
    assert "/contacts/0" not in session_view.server.scene._handle_from_node_name
