"""The 3-D view of the session (viser 1.1.1), shared by every browser client.

Scene: the capture's coloured point cloud, the pick object highlighted, the table and the place
region; a target gizmo held to the table plane (x/y translation and z rotation only, read back
as ``x, y, yaw``); while a plan runs, its best iterate live: the arm at the grasp (the ghost hand
on the object) and at the placement with the ghost object in the hand; after a simulation the
SAPIEN recording replayed (robot and object meshes) with the outcome. A sequence (a
rearrangement): each planned task's object drawn where its plan puts it, and after its simulation
the whole sequence, task after task in one world, replayed the same way.

GUI: scene selector, method, alpha (slider over ``log10(alpha)``), Plan / Cancel, a convergence
plot (best cost, F and H per iterate), the numbers, Simulate, Commit (enabled only after a
successful simulation of the same plan content) with the driver's progress.

All of it lives on ``server.scene`` / ``server.gui`` (not per client), and everything reacts to
the :class:`app.server.session.Session`'s events, so the HTTP API and every browser agree.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser
from viser import uplot
from viser.extras import ViserUrdf

from app.errors import PnpError
from app.robot.model import ARM_JOINT_NAMES, HAND_DRIVES, HAND_JOINT_NAMES, hand_q
from app.robot.urdf import default_urdf_path
from app.server.session import PlanJob, SceneState, Session
from app.types import matrix_from_quat_wxyz, pose_from_matrix

__all__ = [
    "SessionView",
    "ViewConfig",
    "object_on_ray",
    "operator_camera",
    "se2_from_pose",
    "yaw_wxyz",
]

log = logging.getLogger(__name__)


def object_on_ray(
    objects: list[Any], origin: Any, direction: Any, max_distance: float = 0.02
) -> int | None:
    """The observed object a click's ray hits: of the objects with a point within
    ``max_distance`` (m) of the ray (in front of the camera), the one whose such point is
    nearest to the camera; None when the ray passes every object."""
    o = np.asarray(origin, dtype=np.float64)
    d = np.asarray(direction, dtype=np.float64)
    d = d / max(float(np.linalg.norm(d)), 1e-12)
    best, best_t = None, math.inf
    for obj in objects:
        rel = np.asarray(obj.points, dtype=np.float64) - o
        t = rel @ d
        off = np.linalg.norm(rel - t[:, None] * d, axis=1)
        hit = (off <= max_distance) & (t > 0)
        if hit.any():
            t_hit = float(t[hit].min())
            if t_hit < best_t:
                best, best_t = int(obj.index), t_hit
    return best


@dataclass(frozen=True)
class ViewConfig:
    """Settings of the 3-D view.

    Attributes:
        max_cloud_points: the capture's cloud is subsampled to at most this many points.
        point_size: drawn point size (m).
        log_alpha_range: slider range of ``log10(alpha)``.
        replay_speed: simulated seconds per wall second when replaying a recording.
        ghost_color: RGB of the ghost arm at the grasp (live iterates).
        place_color: RGB of the ghost arm at the placement and of the ghost object.
        final_color: RGB of the final plan's arms and object (the result).
        camera_fov_deg: vertical field of view of the operator's camera.
        camera_elevation_deg: how far above the table the camera looks down from.
    """

    max_cloud_points: int = 80_000
    point_size: float = 0.004
    log_alpha_range: tuple[float, float] = (-2.0, 2.0)
    replay_speed: float = 1.0
    ghost_color: tuple[int, int, int] = (120, 170, 255)
    place_color: tuple[int, int, int] = (255, 190, 110)
    final_color: tuple[int, int, int] = (60, 200, 90)
    camera_fov_deg: float = 50.0
    camera_elevation_deg: float = 50.0


def operator_camera(
    table_min: Any,
    table_max: Any,
    height: float,
    fov_deg: float = 50.0,
    elevation_deg: float = 50.0,
) -> tuple[np.ndarray, np.ndarray]:
    """``(position (3,), look_at (3,))`` of a camera on the operator's side of the table (beyond
    its far edge from the robot, +x) looking down at its centre from ``elevation_deg``, far
    enough that the whole table (its diagonal, with a margin) fills the vertical ``fov_deg``."""
    (x0, y0), (x1, y1) = table_min, table_max
    look_at = np.array([(x0 + x1) / 2.0, (y0 + y1) / 2.0, float(height)])
    radius = 0.5 * math.hypot(x1 - x0, y1 - y0)
    dist = 1.25 * radius / math.tan(math.radians(fov_deg) / 2.0)
    e = math.radians(elevation_deg)
    return look_at + dist * np.array([math.cos(e), 0.0, math.sin(e)]), look_at


def yaw_wxyz(yaw: float) -> np.ndarray:
    """The quaternion ``(4,)`` wxyz of a rotation by ``yaw`` about world z."""
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def se2_from_pose(position: Any, wxyz: Any) -> tuple[float, float, float]:
    """``(x, y, yaw)`` of a gizmo pose: its x/y and the heading of its x axis about world z."""
    R = matrix_from_quat_wxyz(np.asarray(wxyz, dtype=np.float64))
    p = np.asarray(position, dtype=np.float64)
    return float(p[0]), float(p[1]), float(math.atan2(R[1, 0], R[0, 0]))


def _rect(lo: tuple[float, float], hi: tuple[float, float], z: float) -> np.ndarray:
    c = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
    pts = np.column_stack([c, np.full(4, z)])
    return np.stack([pts, np.roll(pts, -1, axis=0)], axis=1)  # (4, 2, 3)


class _Robot:
    """A ViserUrdf of the iiwa + Reflex set by arm joints and a hand configuration."""

    def __init__(self, server: viser.ViserServer, root: str, color: Any = None) -> None:
        self.urdf = ViserUrdf(
            server, default_urdf_path(visuals=True), root_node_name=root, mesh_color_override=color
        )
        self.names = self.urdf.get_actuated_joint_names()
        self.root = server.scene.add_frame(root, show_axes=False)

    def set(self, q_arm: np.ndarray, q_hand: np.ndarray) -> None:
        values = dict(zip(ARM_JOINT_NAMES, np.asarray(q_arm, dtype=np.float64), strict=True))
        values.update(zip(HAND_JOINT_NAMES, np.asarray(q_hand, dtype=np.float64), strict=True))
        self.urdf.update_cfg(np.array([values.get(n, 0.0) for n in self.names]))

    @property
    def visible(self) -> bool:
        return bool(self.root.visible)

    @visible.setter
    def visible(self, v: bool) -> None:
        self.root.visible = v


class SessionView:
    """The viser server and its scene and GUI, bound to a :class:`Session`.

    Call :meth:`start` once (it starts viser's own server thread), :meth:`stop` at shutdown.
    """

    def __init__(
        self, session: Session, host: str, port: int, config: ViewConfig | None = None
    ) -> None:
        self.session = session
        self.host = host
        self.requested_port = port
        self.config = config or ViewConfig()
        self.server: viser.ViserServer | None = None
        self._lock = threading.RLock()
        self._plot: dict[str, list[float]] = {"it": [], "cost": [], "F": [], "H": []}
        self._replay_stop = threading.Event()
        self._replay_thread: threading.Thread | None = None
        self._replay_paused = threading.Event()
        self._recording: Any = None
        self._replay_k = 0
        self._framed: str | None = None
        self._object_nodes: dict[str, Any] = {}
        self.replayed_frames = 0

    @property
    def port(self) -> int:
        assert self.server is not None
        return int(self.server.get_port())

    # ------------------------------------------------------------------ set-up

    def start(self) -> None:
        server = viser.ViserServer(host=self.host, port=self.requested_port, verbose=False)
        self.server = server
        server.scene.set_up_direction("+z")
        self._build_gui(server)
        c = self.config
        self.robot_grasp = _Robot(server, "/ghost/grasp_arm", (*c.ghost_color, 0.5))
        self.robot_place = _Robot(server, "/ghost/place_arm", (*c.place_color, 0.5))
        # The final plan in its own colour, told apart from the live iterates' ghosts.
        self.final_grasp = _Robot(server, "/plan/grasp_arm", (*c.final_color, 0.85))
        self.final_place = _Robot(server, "/plan/place_arm", (*c.final_color, 0.55))
        self.robot_replay = _Robot(server, "/replay/robot")
        for r in self._robots():
            r.visible = False
        self.draw_scene(self.session._scene)
        self.session.subscribe(self._on_event)
        server.scene.on_click()(self._on_scene_click)
        server.on_client_connect(lambda client: self._frame_camera([client]))

    def _frame_camera(self, clients: list[Any] | None = None) -> None:
        """Point the camera (the initial one, and the given or all clients') at the table from
        the operator's side with the workspace filling the view."""
        scene = self.session._scene
        if scene is None or self.server is None:
            return
        c = self.config
        pos, look = operator_camera(
            scene.table_min,
            scene.table_max,
            scene.table_height,
            c.camera_fov_deg,
            c.camera_elevation_deg,
        )
        cam = self.server.initial_camera
        cam.position, cam.look_at, cam.up = pos, look, (0.0, 0.0, 1.0)
        cam.fov = math.radians(c.camera_fov_deg)
        targets = clients if clients is not None else list(self.server.get_clients().values())
        for client in targets:
            with client.atomic():
                client.camera.fov = math.radians(c.camera_fov_deg)
                client.camera.up_direction = (0.0, 0.0, 1.0)
                client.camera.position = pos
                client.camera.look_at = look

    def _on_scene_click(self, event: Any) -> None:
        """A click in the 3-D view on an observed object makes it the pick."""
        scene = self.session._scene
        if scene is None:
            return
        index = object_on_ray(
            scene.inputs.perception.objects, event.ray_origin, event.ray_direction
        )
        if index is None:
            return
        try:
            self.session.set_pick(index=index)
        except PnpError as exc:
            event.client.add_notification("Not possible", str(exc), color="red")

    def _stop_replay(self) -> None:
        """Stop a running replay and wait for its thread (before its nodes go away)."""
        self._replay_stop.set()
        thread = self._replay_thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=2.0)

    def stop(self) -> None:
        self._stop_replay()
        if self.server is not None:
            self.server.stop()

    def _build_gui(self, server: viser.ViserServer) -> None:
        s, g, c = self.session, server.gui, self.config
        names = [e["name"] for e in s.scenes()] or ["(none)"]
        current = s._scene.name if s._scene is not None else names[0]
        self.gui_scene = g.add_dropdown(
            "Scene", names, initial_value=current if current in names else names[0]
        )
        self.gui_method = g.add_dropdown(
            "Method", ["joint", "sequential", "sampling"], initial_value=s.method
        )
        lo, hi = c.log_alpha_range
        # The session's alpha may lie outside the slider's range (the API takes any alpha > 0):
        # the slider stops at its end, the text below it shows the value in force.
        self.gui_alpha = g.add_slider(
            "log10 alpha", min=lo, max=hi, step=0.05, initial_value=self._slider_alpha(s.alpha)
        )
        self.gui_alpha_text = g.add_markdown(f"alpha = {s.alpha:.3g}")
        self.gui_target = g.add_markdown(self._target_text())
        self.gui_plan = g.add_button("Plan", icon=viser.Icon.PLAYER_PLAY)
        self.gui_cancel = g.add_button("Cancel", disabled=True)
        self.gui_plot = g.add_uplot(
            data=(np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1)),
            series=(
                uplot.Series(label="iterate"),
                uplot.Series(label="cost", stroke="#d62728", width=2, scale="cost"),
                uplot.Series(label="F", stroke="#1f77b4", width=2, scale="p"),
                uplot.Series(label="H", stroke="#2ca02c", width=2, scale="p"),
            ),
            scales={"x": {"time": False}, "cost": {"auto": True}, "p": {"range": (0.0, 1.0)}},
            title="convergence",
            aspect=1.6,
        )
        self.gui_numbers = g.add_markdown("no plan yet")
        self.gui_simulate = g.add_button("Simulate", disabled=True)
        self.gui_outcome = g.add_markdown("")
        self.gui_play = g.add_button("Pause replay", disabled=True)
        self.gui_time = g.add_slider(
            "Replay t [s]", min=0.0, max=1.0, step=0.01, initial_value=0.0, disabled=True
        )
        self.gui_commit = g.add_button("Commit", disabled=True, color="red")
        self.gui_progress = g.add_progress_bar(0.0)
        self.gui_driver = g.add_markdown("driver idle")

        self.gui_scene.on_update(self._ui(lambda e: s.load_scene(self.gui_scene.value)))
        self.gui_method.on_update(self._ui(lambda e: s.set_method(self.gui_method.value)))
        self.gui_alpha.on_update(self._ui(self._on_alpha))
        self.gui_plan.on_click(self._ui(lambda e: s.submit_plan()))
        self.gui_cancel.on_click(self._ui(self._on_cancel))
        self.gui_simulate.on_click(self._ui(self._on_simulate))
        self.gui_commit.on_click(self._ui(self._on_commit))
        self.gui_play.on_click(lambda e: self.toggle_replay())
        self.gui_time.on_update(self._on_time_slider)

    def toggle_replay(self) -> None:
        """Pause a playing replay, or play a paused one (from its frame on; at the end, anew)."""
        if self._replay_paused.is_set():
            self._replay_paused.clear()
        else:
            self._replay_paused.set()
        self.gui_play.label = "Play replay" if self._replay_paused.is_set() else "Pause replay"

    def _on_time_slider(self, event: Any) -> None:
        if getattr(event, "client", None) is None or self._recording is None:
            return  # moved by the replay itself
        self._replay_paused.set()
        self.gui_play.label = "Play replay"
        self.seek_replay(float(self.gui_time.value))

    def seek_replay(self, t: float) -> int:
        """Show the replay's frame at simulated time ``t`` (s); returns its index."""
        rec = self._recording
        if rec is None:
            return -1
        k = int(np.clip(np.searchsorted(rec.t, t), 0, len(rec.t) - 1))
        self._replay_k = k
        self._show_frame(rec, k)
        return k

    def _ui(self, fn):
        """A GUI callback: only client-caused events; user errors become a notification."""

        def cb(event: Any) -> None:
            if getattr(event, "client", None) is None:
                return  # set from the server side (a session event): nothing to do
            try:
                fn(event)
            except PnpError as exc:
                event.client.add_notification("Not possible", str(exc), color="red")

        return cb

    # ------------------------------------------------------------------ scene drawing

    def draw_scene(self, scene: SceneState | None) -> None:
        """(Re)draw the cloud, the pick object, the table, the place region and the gizmo."""
        if scene is None or self.server is None:
            return
        sc, c = self.server.scene, self.config
        inputs = scene.inputs
        cloud, colors = self._cloud(inputs)
        sc.add_point_cloud(
            "/capture/cloud", cloud, colors, point_size=c.point_size, point_shape="circle"
        )
        sc.add_point_cloud(
            "/capture/pick",
            np.asarray(inputs.planning_scene.Z_O, dtype=np.float32),
            (255, 120, 0),
            point_size=1.6 * c.point_size,
            point_shape="circle",
        )
        h = scene.table_height
        (x0, y0), (x1, y1) = scene.table_min, scene.table_max
        sc.add_box(
            "/table",
            color=(190, 170, 140),
            dimensions=(x1 - x0, y1 - y0, 0.02),
            position=((x0 + x1) / 2, (y0 + y1) / 2, h - 0.0105),
            opacity=0.5,
        )
        r = scene.region
        sc.add_line_segments(
            "/place_region", _rect(r.min, r.max, h + 0.002), (40, 200, 80), thickness=0.006
        )
        t = self.session.target
        self.gizmo = sc.add_transform_controls(
            "/target",
            scale=0.15,
            active_axes=(True, True, False),
            disable_sliders=False,
            depth_test=False,
            position=(t.x, t.y, h),
            wxyz=yaw_wxyz(t.yaw),
        )
        self.gizmo.on_update(self._on_gizmo_event)
        sc.add_frame("/target/axes", axes_length=0.06, axes_radius=0.003)
        self.server.scene.remove_by_name("/ghost/object")
        for r_ in self._robots():
            r_.visible = False
        self._draw_replay_objects(scene)
        if scene.name in self.gui_scene.options:
            self.gui_scene.value = scene.name
        if self._framed != scene.name:  # a new scene (not a new pick): frame it
            self._framed = scene.name
            self._frame_camera()

    def _cloud(self, inputs: Any) -> tuple[np.ndarray, np.ndarray]:
        from app.perception.cloud import backproject, transform_points

        cap = inputs.capture
        pts_cam, pix = backproject(cap.depth, cap.intrinsics, max_range=4.0)
        pts = transform_points(cap.T_world_camera, pts_cam)
        if cap.color is not None:  # pixels are flat indices v * W + u
            cols = np.asarray(cap.color).reshape(-1, 3)[np.asarray(pix).reshape(-1)]
        else:
            z = pts[:, 2]
            g = np.clip((z - z.min()) / max(np.ptp(z), 1e-6), 0, 1)
            cols = np.column_stack([g, g, 1 - g]) * 255
        n = self.config.max_cloud_points
        if len(pts) > n:
            idx = np.random.default_rng(0).choice(len(pts), n, replace=False)
            pts, cols = pts[idx], cols[idx]
        return pts.astype(np.float32), np.asarray(cols, dtype=np.uint8)

    def _draw_replay_objects(self, scene: SceneState) -> None:
        self._stop_replay()  # its thread moves these nodes
        for node in self._object_nodes.values():
            node.remove()
        self._object_nodes = {}
        spec = scene.inputs.spec
        if spec is None:
            return
        from app.objects.library import build_object

        base = None if spec.source is None else spec.source.parent
        for o in spec.objects:
            mesh = build_object(o.spec, base).visual
            self._object_nodes[o.id] = self.server.scene.add_mesh_trimesh(
                f"/replay/objects/{o.id}", mesh, visible=False
            )

    # ------------------------------------------------------------------ target

    def _target_text(self) -> str:
        t = self.session.target
        return f"target x {t.x:.3f} m, y {t.y:.3f} m, yaw {math.degrees(t.yaw):.1f} deg"

    def apply_gizmo(self, position: Any, wxyz: Any) -> tuple[float, float, float]:
        """Read the gizmo as ``(x, y, yaw)``, clamp it into the place region, set the session's
        target and snap the gizmo back onto the table plane; returns the target set."""
        x, y, yaw = se2_from_pose(position, wxyz)
        scene = self.session.scene
        r = scene.region
        x = float(np.clip(x, r.min[0], r.max[0]))
        y = float(np.clip(y, r.min[1], r.max[1]))
        self.session.set_target(x, y, yaw)
        return x, y, yaw

    def _on_gizmo_event(self, event: Any) -> None:
        if getattr(event, "phase", "end") != "end" or event.client is None:
            return
        try:
            self.apply_gizmo(event.target.position, event.target.wxyz)
        except PnpError as exc:
            event.client.add_notification("Target", str(exc), color="red")

    def _on_alpha(self, event: Any) -> None:
        t = self.session.target
        self.session.set_target(t.x, t.y, t.yaw, alpha=10.0 ** float(self.gui_alpha.value))

    def _on_cancel(self, event: Any) -> None:
        job = self.session.latest_plan()
        if job is not None:
            self.session.cancel_plan(job.id)

    def _on_simulate(self, event: Any) -> None:
        job = self.session.latest_plan()
        if job is not None:
            self.session.simulate(job.id)

    def _on_commit(self, event: Any) -> None:
        job = self.session.latest_plan()
        if job is not None:
            self.session.commit(job.id)

    # ------------------------------------------------------------------ session events

    def _on_event(self, kind: str, payload: dict[str, Any]) -> None:
        with self._lock:
            if kind == "scene":
                self.draw_scene(payload["scene"])
            elif kind == "target":
                self._show_target(payload["target"], payload["alpha"])
            elif kind == "plan_started":
                self._plan_started(payload["job"])
            elif kind == "iterate":
                self.show_iterate(payload["job"], payload["item"].best_x)
            elif kind == "plan_finished":
                self._plan_finished(payload["job"])
            elif kind == "simulation":
                self._simulation(payload["job"], payload["run"])
            elif kind == "commit":
                self._commit(payload["run"])
            elif kind == "sequence_started":
                self._sequence_started(payload["job"])
            elif kind == "task_planned":
                self._task_planned(payload["job"], payload["plan"])
            elif kind == "sequence_finished":
                self._sequence_finished(payload["job"])
            elif kind == "sequence_simulation":
                self._sequence_simulation(payload["job"], payload["run"])
            elif kind == "driver":  # the robot state acknowledged after an interrupted commit
                job = self.session.latest_plan()
                self.gui_commit.disabled = job is None or not self._commit_allowed(job.id)

    def _slider_alpha(self, alpha: float) -> float:
        """``log10(alpha)`` clipped to the slider's range."""
        return float(np.clip(math.log10(alpha), *self.config.log_alpha_range))

    def _show_target(self, t: Any, alpha: float) -> None:
        h = self.session.scene.table_height
        self.gizmo.position = (t.x, t.y, h)
        self.gizmo.wxyz = yaw_wxyz(t.yaw)
        self.gui_target.content = self._target_text()
        self.gui_alpha_text.content = f"alpha = {alpha:.3g}"
        la = self._slider_alpha(alpha)
        if abs(self.gui_alpha.value - la) > 1e-9:
            self.gui_alpha.value = la

    def _plan_started(self, job: PlanJob) -> None:
        if self.gui_method.value != job.request.method:
            self.gui_method.value = job.request.method
        self._plot = {"it": [], "cost": [], "F": [], "H": []}
        self.gui_plan.disabled = True
        self.gui_cancel.disabled = False
        self.gui_simulate.disabled = True
        self.gui_commit.disabled = True
        self.gui_outcome.content = ""
        self.gui_numbers.content = f"plan {job.id}: computing starts ..."
        self.robot_replay.visible = False
        for node in self._object_nodes.values():
            node.visible = False
        self._replay_stop.set()
        self._recording = None
        self.gui_play.disabled = self.gui_time.disabled = True
        self.server.scene.remove_by_name("/contacts")

    def _robots(self) -> tuple[_Robot, ...]:
        return (
            self.robot_grasp,
            self.robot_place,
            self.final_grasp,
            self.final_place,
            self.robot_replay,
        )

    def show_iterate(
        self,
        job: PlanJob,
        best_x: np.ndarray,
        final: bool = False,
        open_flex: float = HAND_DRIVES.proximal_open,
    ) -> None:
        """Draw the best iterate: the arm at the grasp (blue ghost, the hand open to
        ``open_flex``) and at the place (orange ghost) with the ghost object in the hand;
        ``final``: the plan's result (with its own open hand), arms and object in the final
        colour (green) instead."""
        ev = job.last_iterate or {}
        x = np.asarray(best_x, dtype=np.float64)
        q_g, s, q_p = x[:7], float(x[7]), x[8:15]
        grasp, place = (
            (self.final_grasp, self.final_place) if final else (self.robot_grasp, self.robot_place)
        )
        grasp.set(q_g, hand_q(s, open_flex))
        place.set(q_p, hand_q(s, 1.0, 0.6))
        grasp.visible = place.visible = True
        ghosts = (self.robot_grasp, self.robot_place)
        finals = (self.final_grasp, self.final_place)
        for r_ in ghosts if final else finals:
            r_.visible = False
        import torch

        arm = self.session.planner.arm
        with torch.no_grad():
            T = arm.fk_palm(torch.as_tensor(np.stack([q_g, q_p]), dtype=torch.float64)).numpy()
        T_move = T[1] @ np.linalg.inv(T[0])
        Z_O = np.asarray(self.session.scene.inputs.planning_scene.Z_O)
        moved = Z_O @ T_move[:3, :3].T + T_move[:3, 3]
        self.server.scene.add_point_cloud(
            "/ghost/object",
            moved.astype(np.float32),
            self.config.final_color if final else self.config.place_color,
            point_size=1.6 * self.config.point_size,
            point_shape="circle",
        )
        p = self._plot
        p["it"].append(float(ev.get("iteration", len(p["it"]))))
        for k, key in (("cost", "best_cost"), ("F", "best_F"), ("H", "best_H")):
            v = ev.get(key)
            p[k].append(float("nan") if v is None else float(v))
        self.gui_plot.data = tuple(np.asarray(p[k], dtype=np.float64) for k in p)
        self.gui_numbers.content = (
            f"plan {job.id} ({job.request.method}), stage {ev.get('stage')}, "
            f"iterate {ev.get('iteration')}  \n"
            f"best cost {ev.get('best_cost', 0):.3f}, F {ev.get('best_F', 0):.3f}, "
            f"H {ev.get('best_H', 0):.3f}  \n"
            f"violation {ev.get('best_violation') or 0:.4f}, feasible starts "
            f"{ev.get('n_feasible')}/{ev.get('n_starts')}, {ev.get('elapsed_s', 0):.1f} s"
        )

    def _plan_finished(self, job: PlanJob) -> None:
        self.gui_plan.disabled = False
        self.gui_cancel.disabled = True
        if job.status == "done" and job.result is not None:
            r = job.result
            x = np.concatenate([r.grasp.q, [r.grasp.preshape], r.place.q])
            self.show_iterate(job, x, final=True, open_flex=r.grasp.open_flex)
            # The buttons before the text: whoever reads the finished text finds them set.
            self.gui_simulate.disabled = job.motion is None or not self.session.scene.simulated
            hand = "straight" if r.grasp.open_flex == HAND_DRIVES.proximal_open else "spread"
            self.gui_numbers.content = (
                f"plan {job.id}: **{'feasible' if r.feasible else 'infeasible'}** "
                f"({r.method}), F {r.p_grasp:.3f}, H {r.p_place:.3f}, {hand} open hand, "
                f"{r.iterations} iterates, {r.timings.get('total', 0):.1f} s  \n"
                f"x_p = ({r.place.x_p[0]:.3f}, {r.place.x_p[1]:.3f}, "
                f"{math.degrees(r.place.x_p[2]):.1f} deg)  \n"
                + (f"why: {r.infeasibility.message}" if r.infeasibility else (r.reason or ""))
                + "".join(f"  \n**caution:** {c.message}" for c in r.cautions)
                + ("" if job.motion is not None else f"  \n{job.motion_reason}")
                + (
                    f"  \nmotion built in {job.motion_info['time_s']:.2f} s"
                    + (", carried carefully (half speed)" if job.motion_info["careful"] else "")
                    if job.motion_info is not None
                    else ""
                )
            )
        else:
            self.gui_numbers.content = f"plan {job.id}: {job.status} {job.error}"

    def _simulation(self, job: PlanJob, run: Any) -> None:
        if run.status not in ("done", "failed"):
            self.gui_simulate.disabled = True
            self.gui_outcome.content = f"simulating plan {job.id} in SAPIEN ..."
            return
        self.gui_simulate.disabled = False
        verdict = "**success**" if run.success else "**failed**"
        contacts = (run.outcome or {}).get("contacts", [])
        self.gui_outcome.content = f"simulation {verdict}: {run.reason}" + "".join(
            f"  \n- contact: {c['text']}" for c in contacts
        )
        self.show_contacts(run)
        self.gui_commit.disabled = not self._commit_allowed(job.id)
        if run.recording is not None:
            self.start_replay(run.recording)

    def show_contacts(self, run: Any) -> int:
        """Mark the failing contacts of a simulation in the view: a red sphere on the touched
        object where it was when the contact began (the table: under the carried object);
        returns how many were marked."""
        self.server.scene.remove_by_name("/contacts")
        rec = run.recording
        contacts = (run.outcome or {}).get("contacts", [])
        if rec is None or not contacts:
            return 0
        ids = list(rec.object_ids)
        # A parent node, so that removing "/contacts" removes every marker.
        self.server.scene.add_frame("/contacts", show_axes=False)
        n = 0
        for i, c in enumerate(contacts):
            k = int(np.clip(np.searchsorted(rec.t, c["t_first"] or 0.0), 0, len(rec.t) - 1))
            body = c["body"] if c["body"] in ids else c["link"] if c["link"] in ids else None
            if body is None:
                continue
            pos = np.asarray(rec.T_world_obj[k, ids.index(body)])[:3, 3]
            self.server.scene.add_icosphere(
                f"/contacts/{i}", radius=0.025, color=(230, 30, 30), position=tuple(pos)
            )
            n += 1
        return n

    def _commit_allowed(self, plan_id: str) -> bool:
        """Commit is enabled only for a plan whose content passed simulation, with the driver
        idle and no interrupted commit waiting for the robot state to be acknowledged."""
        s = self.session
        return s.can_commit(plan_id) and not s.committing and not s.history.unacknowledged_commits()

    def _commit(self, run: Any) -> None:
        job = self.session.latest_plan()
        self.gui_commit.disabled = job is None or not self._commit_allowed(job.id)
        self.gui_progress.value = 100.0 * float(run.progress)
        self.gui_driver.content = (
            f"driver ({run.driver}): plan {run.plan_id} {run.status}"
            + (f", phase {run.phase}" if run.phase else "")
            + (f"  \n{run.reason}" if run.reason else "")
        )

    # ------------------------------------------------------------------ sequences

    def _sequence_started(self, job: Any) -> None:
        self.gui_plan.disabled = True
        self.gui_simulate.disabled = True
        self.gui_commit.disabled = True
        self.gui_outcome.content = ""
        self.gui_numbers.content = f"sequence {job.id}: planning {len(job.tasks)} tasks ..."
        self._replay_stop.set()
        self._recording = None
        self.gui_play.disabled = self.gui_time.disabled = True
        self.robot_replay.visible = False
        for node in self._object_nodes.values():
            node.visible = False
        for r_ in self._robots():
            r_.visible = False
        self.server.scene.remove_by_name("/ghost/object")
        self.server.scene.remove_by_name("/contacts")
        self.server.scene.remove_by_name("/sequence")

    def _task_planned(self, job: Any, plan: Any) -> None:
        r = plan.result
        self.gui_numbers.content = (
            f"sequence {job.id}: task {plan.task} (step {plan.step + 1} of {len(job.tasks)}) "
            f"**{'feasible' if plan.ok else 'failed'}**, F {r.p_grasp:.3f}, H {r.p_place:.3f}"
        )

    def show_sequence(self, job: Any) -> int:
        """Draw each moved object of a planned sequence where the plan leaves it (its observed
        cloud carried by the plan's motions), numbered by task; returns how many were drawn."""
        self.server.scene.remove_by_name("/sequence")
        plan = job.plan
        if plan is None or not plan.scenes:
            return 0
        last = plan.scenes[-1]
        self.server.scene.add_frame("/sequence", show_axes=False)
        n = 0
        for k, (cloud, moved) in enumerate(zip(last.objects, last.moved, strict=True)):
            if not moved:
                continue
            self.server.scene.add_point_cloud(
                f"/sequence/placed/{k}",
                np.asarray(cloud, dtype=np.float32),
                self.config.final_color,
                point_size=1.6 * self.config.point_size,
                point_shape="circle",
            )
            n += 1
        return n

    def _sequence_finished(self, job: Any) -> None:
        self.gui_plan.disabled = False
        self.gui_cancel.disabled = True
        p = job.plan
        if job.status == "done" and p is not None:
            self.show_sequence(job)
            order = " -> ".join(str(i) for i in p.order)
            self.gui_numbers.content = (
                f"sequence {job.id}: **{'feasible' if p.feasible else 'infeasible'}**, "
                f"order {order}, {p.time_s:.1f} s"
                + ("" if p.failed is None else f"  \ntask {p.failed} failed")
            )
        else:
            self.gui_numbers.content = f"sequence {job.id}: {job.status} {job.error}"

    def _sequence_simulation(self, job: Any, run: Any) -> None:
        if run.status not in ("done", "failed"):
            self.gui_outcome.content = f"simulating sequence {job.id} in SAPIEN ..."
            return
        verdict = "**success**" if run.success else "**failed**"
        self.gui_outcome.content = f"sequence simulation {verdict}: {run.reason}"
        if run.recording is not None:
            self.server.scene.remove_by_name("/sequence")
            self.start_replay(run.recording)

    # ------------------------------------------------------------------ replay

    def _show_frame(self, recording: Any, k: int) -> None:
        self.robot_replay.set(recording.arm_q[k], recording.hand_q[k])
        for j, oid in enumerate(recording.object_ids):
            node = self._object_nodes.get(oid)
            if node is not None:
                pos, wxyz = pose_from_matrix(recording.T_world_obj[k, j])
                node.position, node.wxyz, node.visible = pos, wxyz, True
        self.gui_time.value = round(float(recording.t[k]), 2)

    def start_replay(self, recording: Any, blocking: bool = False) -> None:
        """Replay a SAPIEN recording (robot and objects) in the view, in its own thread; the
        Pause/Play button and the time slider control it."""
        self._stop_replay()
        self._replay_stop = threading.Event()
        self._replay_paused.clear()
        self._recording, self._replay_k = recording, 0
        stop = self._replay_stop
        for r_ in (self.robot_grasp, self.robot_place, self.final_grasp, self.final_place):
            r_.visible = False
        self.server.scene.remove_by_name("/ghost/object")
        self.robot_replay.visible = True
        t_end = float(recording.t[-1]) if len(recording.t) else 0.0
        self.gui_time.max = max(round(t_end, 2), 0.01)
        self.gui_time.disabled = self.gui_play.disabled = False
        self.gui_play.label = "Pause replay"

        def run() -> None:
            n = len(recording.t)
            while not stop.is_set():
                if self._replay_paused.is_set():
                    time.sleep(0.05)
                    continue
                k = self._replay_k
                if k >= n:  # played to the end: wait, paused, for Play (which starts anew)
                    self._replay_paused.set()
                    self.gui_play.label = "Play replay"
                    self._replay_k = 0
                    if blocking:
                        return
                    continue
                self._show_frame(recording, k)
                self.replayed_frames = max(self.replayed_frames, k + 1)
                self._replay_k = k + 1
                if k + 1 < n and self.config.replay_speed > 0:
                    dt = float(recording.t[k + 1] - recording.t[k])
                    time.sleep(max(0.0, dt / self.config.replay_speed))

        if blocking:
            run()
        else:
            self._replay_thread = threading.Thread(target=run, name="pnp-replay", daemon=True)
            self._replay_thread.start()
