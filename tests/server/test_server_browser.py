"""The operator page in a real browser (Playwright driving Debian Chromium, headless): load the
page, set the target, plan, see the live iterates and the result; queue two tasks and plan them
as a sequence; screenshots are kept in artifacts/server/ (operator_page.png,
operator_page_sequence.png)."""

from __future__ import annotations

import re
import time
from pathlib import Path

import pytest

from app.planning.planner import PlannerConfig

CHROMIUM = Path("/usr/bin/chromium")
ARTIFACTS = Path(__file__).resolve().parents[2] / "artifacts" / "server"
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]

pytestmark = pytest.mark.skipif(
    not CHROMIUM.exists(),
    reason="/usr/bin/chromium is missing: install it with `apt-get install -y chromium` "
    "(the Makefile's chromium target)",
)


def test_operator_page_plans_in_the_browser(live_server, idle):
    from playwright.sync_api import expect, sync_playwright

    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS, headless=True)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 1400})
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(live_server + "/", wait_until="networkidle")
            expect(page.locator("#status")).to_contain_text("connected", timeout=15_000)
            expect(page.locator("#scene")).to_contain_text("clutter-5-a")

            # A target off the table is refused with the server's message.
            page.fill("#target-x", "1.4")
            page.click("#set-target")
            expect(page.locator("#message")).to_contain_text("off the table")

            page.fill("#target-x", "0.60")
            page.fill("#target-y", "0.22")
            page.fill("#target-yaw", "20")
            page.fill("#alpha", "2")
            page.click("#set-target")
            expect(page.locator("#message")).to_have_text("")
            # The page clears the message as it sends the request: wait for the server's state.
            t0 = time.monotonic()
            while not (idle.target.x == 0.6 and idle.target.y == 0.22 and idle.alpha == 2.0):
                assert time.monotonic() - t0 < 15, (idle.target, idle.alpha)
                time.sleep(0.05)

            page.select_option("#method", "joint")
            page.click("#plan")
            expect(page.locator("#it-iteration")).not_to_have_text("-", timeout=120_000)
            expect(page.locator("#result")).to_contain_text("feasible", timeout=240_000)
            # the grasp's open hand is named
            hand = re.compile(r"open hand (straight|spread)")
            expect(page.locator("#result")).to_contain_text(hand)
            expect(page.locator("#plan")).to_be_enabled()
            assert page.locator("#it-F").inner_text() != "-"
            # A grasp rated below the caution level is flagged, any other is not.
            job = idle.latest_plan()
            assert job is not None and job.result is not None
            low = job.result.feasible and job.result.p_grasp < PlannerConfig().caution_p_grasp
            caution = page.locator("#result .warn")
            expect(caution).to_have_count(1 if low else 0)
            if low:
                expect(page.locator("#result")).to_contain_text("low grasp confidence")
            expect(page.locator("#history tbody tr").first).to_contain_text("done")
            page.screenshot(path=str(ARTIFACTS / "operator_page.png"), full_page=True)

            # A sequence: two tasks (the pick and the target fields at the time) in the queue,
            # a third added and removed, then planned; each row gets its plan.
            rows = page.locator("#queue tbody tr")
            page.click("#add-task")
            page.fill("#target-x", "0.66")
            page.fill("#target-y", "0.30")
            page.click("#add-task")
            expect(rows).to_have_count(2)
            # The target goes through the session (the 3-D view's gizmo shows it), checked
            # against the scene: one off the table is refused with the server's message.
            page.fill("#target-x", "1.4")
            page.click("#add-task")
            expect(page.locator("#message")).to_contain_text("off the table")
            expect(rows).to_have_count(2)
            page.fill("#target-x", "0.66")
            page.click("#add-task")
            expect(rows).to_have_count(3)
            page.click("#queue tbody tr[data-task='2'] button.remove")
            expect(rows).to_have_count(2)
            expect(rows.nth(1)).to_contain_text("0.660, 0.300")
            page.click("#plan-sequence")
            # "planning in the order ..." while it plans; the verdict once it has ended.
            expect(page.locator("#sequence-result")).to_contain_text(
                re.compile(r"sequence \S+: (feasible|infeasible), order"), timeout=240_000
            )
            expect(page.locator("#plan-sequence")).to_be_enabled()
            first_plan = rows.nth(0).locator("td").nth(6)
            expect(first_plan).to_have_text(re.compile("feasible|infeasible|no motion"))
            seq = idle.latest_sequence()
            assert seq is not None and seq.status == "done" and len(seq.tasks) == 2
            assert [round(t.target.x, 3) for t in seq.tasks] == [0.6, 0.66]
            # The queue's F cell is orange for a task whose plan has a caution.
            for i, task in enumerate(seq.to_dict()["tasks"]):
                if task.get("planned"):
                    f_cell = rows.nth(i).locator("td").nth(7)
                    warn = re.compile(r"\bwarn\b")
                    if task["cautions"]:
                        expect(f_cell).to_have_class(warn)
                    else:
                        expect(f_cell).not_to_have_class(warn)
            if seq.plan.feasible:
                expect(rows.nth(1).locator("td").nth(6)).to_have_text("feasible")
                expect(page.locator("#simulate-sequence")).to_be_enabled()
            expect(page.locator("#commit-sequence")).to_be_disabled()
            page.screenshot(path=str(ARTIFACTS / "operator_page_sequence.png"), full_page=True)
            assert not errors, errors
        finally:
            browser.close()
    assert (ARTIFACTS / "operator_page.png").stat().st_size > 10_000


def _screen_point(p, pos, look, fov_deg: float, width: float, height: float):
    """Where world point ``p`` appears in a ``width`` x ``height`` view of a camera at ``pos``
    looking at ``look`` (z up, vertical field of view ``fov_deg``), in pixels."""
    import math

    import numpy as np

    fwd = (look - pos) / np.linalg.norm(look - pos)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    d = np.asarray(p) - pos
    t = math.tan(math.radians(fov_deg) / 2)
    x = (d @ right) / (d @ fwd) / (t * width / height)
    y = (d @ up) / (d @ fwd) / t
    return (x + 1) / 2 * width, (1 - y) / 2 * height


@pytest.mark.slow
def test_click_an_object_in_the_view_then_plan_simulate_commit(session, make_settings):
    """clutter-6-a (its plan passes simulation with the test planner): the 3-D view in the page,
    a click on another object makes it the pick, a click back on the first makes that the pick
    again; then plan, simulate and commit in the page. Screenshots in artifacts/server/."""
    import threading

    import numpy as np
    import uvicorn
    from playwright.sync_api import expect, sync_playwright

    from app.server.api import create_app
    from app.server.view import SessionView, operator_camera

    def free_port() -> int:
        import socket

        with socket.socket() as sock:
            sock.bind(("127.0.0.1", 0))
            return int(sock.getsockname()[1])

    def wait_idle() -> None:
        job = session.latest_plan()
        t0 = time.monotonic()
        while (job is not None and not job.finished) or session.committing:
            if job is not None and not job.finished:
                session.cancel_plan(job.id)
            assert time.monotonic() - t0 < 300, "the session did not go idle"
            time.sleep(0.1)

    wait_idle()
    session.load_scene("clutter-6-a")
    view = SessionView(session, "127.0.0.1", free_port())
    view.start()
    settings = make_settings(session.settings.db, viser=True, viser_port=view.port)
    port = free_port()
    server = uvicorn.Server(
        uvicorn.Config(
            create_app(settings, session), host="127.0.0.1", port=port, log_level="warning"
        )
    )
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    while not server.started:
        time.sleep(0.05)
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    scene = session.scene
    objects = scene.inputs.perception.objects
    first = scene.inputs.perception.pick_index
    other = next(o.index for o in objects if o.index != first)
    c = view.config
    pos, look = operator_camera(
        scene.table_min,
        scene.table_max,
        scene.table_height,
        c.camera_fov_deg,
        c.camera_elevation_deg,
    )

    def top_point(index: int):
        pts = objects[index].points
        return pts[np.argmax(pts[:, 2])] * 0.0 + np.median(
            pts[pts[:, 2] > pts[:, 2].max() - 0.01], 0
        )

    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(
                executable_path=str(CHROMIUM),
                args=[*ARGS, "--use-angle=swiftshader", "--enable-unsafe-swiftshader"],
                headless=True,
            )
            try:
                page = browser.new_page(viewport={"width": 1280, "height": 1600})
                errors: list[str] = []
                page.on("pageerror", lambda e: errors.append(str(e)))
                # "load", not "networkidle": the page embeds the 3-D view, whose client loads
                # for a long while in a software-rendering browser on a busy machine (it has
                # waited out 30 s); what the test needs is awaited below.
                page.goto(f"http://127.0.0.1:{port}/", wait_until="load", timeout=90_000)
                expect(page.locator("#status")).to_contain_text("connected", timeout=30_000)
                expect(page.locator("#objects tbody tr.pick")).to_have_count(1)
                frame = page.frame_locator("#viser")
                expect(frame.locator("canvas").first).to_be_visible(timeout=60_000)
                time.sleep(3.0)  # the view's first frames, the camera set on connect
                page.screenshot(path=str(ARTIFACTS / "click_1_loaded.png"), full_page=True)
                frame.locator("canvas").first.scroll_into_view_if_needed()
                canvas = frame.locator("canvas").first.bounding_box()
                assert canvas and canvas["width"] > 100 and canvas["height"] > 100, canvas

                def click(index: int) -> None:
                    u, v = _screen_point(
                        top_point(index),
                        pos,
                        look,
                        c.camera_fov_deg,
                        canvas["width"],
                        canvas["height"],
                    )
                    page.mouse.click(canvas["x"] + u, canvas["y"] + v)
                    t0 = time.monotonic()
                    while session.scene.inputs.perception.pick_index != index:
                        assert time.monotonic() - t0 < 30, (index, u, v)
                        time.sleep(0.1)
                    row = page.locator(f"#objects tbody tr[data-index='{index}']")
                    expect(row).to_have_class("pick", timeout=15_000)

                click(other)
                page.screenshot(path=str(ARTIFACTS / "click_2_other_picked.png"), full_page=True)
                click(first)
                page.screenshot(path=str(ARTIFACTS / "click_3_first_picked.png"), full_page=True)

                page.click("#plan")
                expect(page.locator("#simulate")).to_be_disabled()
                expect(page.locator("#commit")).to_be_disabled()
                expect(page.locator("#result")).to_contain_text("feasible", timeout=240_000)
                expect(page.locator("#simulate")).to_be_enabled(timeout=30_000)
                expect(page.locator("#commit")).to_be_disabled()
                page.screenshot(path=str(ARTIFACTS / "click_4_planned.png"), full_page=True)
                page.click("#simulate")
                expect(page.locator("#simulation")).to_contain_text("success", timeout=300_000)
                expect(page.locator("#commit")).to_be_enabled()
                page.screenshot(path=str(ARTIFACTS / "click_5_simulated.png"), full_page=True)
                page.click("#commit")
                expect(page.locator("#driver")).to_contain_text("completed", timeout=300_000)
                page.screenshot(path=str(ARTIFACTS / "click_6_committed.png"), full_page=True)
                assert not errors, errors
            finally:
                browser.close()
    finally:
        server.should_exit = True
        thread.join(timeout=10)
        view.stop()
        wait_idle()
        session.load_scene("clutter-5-a")
