"""perceive() on real RealSense captures (the named acceptance cases).

Data: ``shared/data/real/tabletop-blue-mug`` and ``tabletop-cheezit`` (see its README): depth
registered to 640x480 colour, ~35-40 % invalid, an approximate object mask, no extrinsics (the
world frame comes from :func:`table_frame_from_capture`).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from app.perception import perceive, table_frame_from_capture
from app.types import SE2, CameraIntrinsics, Capture, PickSelector, PlaceRegion, SceneTask


def _shared_dir() -> Path:
    env = os.environ.get("PNP_SHARED_DIR")
    return Path(env) if env else Path(__file__).resolve().parents[2].parent / "shared"


REAL = _shared_dir() / "data" / "real"
SCENES = ["tabletop-blue-mug", "tabletop-cheezit"]


def load_real_capture(name: str, with_task: bool = True) -> tuple[Capture, np.ndarray]:
    """A Capture of ``data/real/<name>`` with T_world_camera from the table, and its mask."""
    folder = REAL / name
    if not folder.is_dir():
        pytest.skip(f"real capture {folder} is absent (set PNP_SHARED_DIR to the shared dir)")
    meta = json.loads((folder / "intrinsics.json").read_text())
    intrinsics = CameraIntrinsics(
        width=meta["width"],
        height=meta["height"],
        fx=meta["fx"],
        fy=meta["fy"],
        cx=meta["cx"],
        cy=meta["cy"],
        depth_scale=meta["depth_scale"],
    )
    depth = np.asarray(Image.open(folder / "depth.png"))
    color = np.asarray(Image.open(folder / "color.png").convert("RGB"))
    mask = np.asarray(Image.open(folder / "object_mask.png")) > 127
    task = None
    if with_task:
        task = SceneTask(
            PickSelector(mask=mask), PlaceRegion((0.4, -0.3), (0.8, 0.3)), SE2(0.6, 0.2, 0.0)
        )
    capture = Capture(
        depth=depth,
        intrinsics=intrinsics,
        T_world_camera=np.eye(4),
        color=color,
        name=name,
        task=task,
    )
    capture.T_world_camera = table_frame_from_capture(capture, object_distance=0.6)
    return capture, mask


@pytest.fixture(scope="module", params=SCENES)
def real(request):
    capture, mask = load_real_capture(request.param)
    return request.param, capture, mask, perceive(capture)


def test_world_frame_from_the_table(real):
    _, capture, _, r = real
    T = capture.T_world_camera
    np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-9)
    assert abs(np.linalg.det(T[:3, :3]) - 1.0) < 1e-9
    assert 0.15 < T[2, 3] < 0.9  # the camera is above the table
    assert T[:3, 2] @ [0, 0, 1] < 0  # and looks down at it
    # perceive() finds the same plane at world z = 0, normal up, a few mm RMS at most.
    assert abs(r.table.height) < 0.002
    assert r.table.normal[2] > 0.9999
    assert r.table.inlier_rms < 0.003  # measured 0.77 mm on both
    assert r.table.n_inliers > 100_000


def test_one_object_that_agrees_with_the_mask(real):
    name, capture, mask, r = real
    assert len(r.objects) == 1, [o.n_points for o in r.objects]
    obj = r.objects[0]
    # The object sits 0.6 m from the base along x, as table_frame_from_capture put it.
    assert abs(np.hypot(*obj.centroid[:2]) - 0.6) < 0.03
    # Pixel sets: the cluster vs the mask's pixels that have depth (the mask is approximate at
    # the edges). Measured IoU 0.994 (mug) and 0.995 (box); precision >= 0.99, recall ~1.0.
    valid_mask = mask.ravel() & (capture.depth.ravel() > 0)
    inter = int(valid_mask[obj.pixels].sum())
    union = obj.n_points + int(valid_mask.sum()) - inter
    iou, precision, recall = inter / union, inter / obj.n_points, inter / valid_mask.sum()
    assert iou >= 0.9, (name, iou, precision, recall)
    assert precision >= 0.95 and recall >= 0.95, (name, precision, recall)


def test_pick_by_mask(real):
    r = real[3]
    assert r.pick_index == 0
    assert len(r.Z_O) > 300
    # Downsampled pick cloud covers the object's extent; nothing else is above the table.
    np.testing.assert_allclose(r.Z_O.max(axis=0) - r.Z_O.min(axis=0), r.pick.extent, atol=0.01)
    assert len(r.Z_E) < 50
    assert r.pick.colors is not None and r.pick.colors.shape == (r.pick.n_points, 3)


def test_cheezit_size():
    """The box's size, loosely: the camera sees about half of it (the near faces and the top),
    the bottom ``min_height`` of the sides is cut with the table, and edge pixels are noisy, so
    each sorted dimension is compared within 3 cm (measured 0.056, 0.178, 0.197 against the
    Cheez-It's 0.06, 0.16, 0.21). Horizontal dimensions are taken in the box's own yaw (the
    smallest-area footprint rectangle), not world-axis-aligned."""
    capture, _ = load_real_capture("tabletop-cheezit", with_task=False)
    r = perceive(capture)
    p = r.objects[0].points
    xy = p[:, :2] - p[:, :2].mean(axis=0)
    best = None
    for yaw in np.linspace(0.0, np.pi / 2, 91):
        c, s = np.cos(yaw), np.sin(yaw)
        q = xy @ np.array([[c, -s], [s, c]])
        e = q.max(axis=0) - q.min(axis=0)
        if best is None or e.prod() < best.prod():
            best = e
    dims = np.sort([best[0], best[1], p[:, 2].max()])
    np.testing.assert_allclose(dims, [0.06, 0.16, 0.21], atol=0.03)


def test_reports_stage_timings():
    """Timings are reported per stage (their values are measured, not asserted: shared CPUs)."""
    capture, _ = load_real_capture("tabletop-cheezit")
    r = perceive(capture)
    assert r.timings["total"] > 0.0
    stages = [k for k in r.timings if k != "total"]
    assert stages and all(r.timings[k] >= 0.0 for k in stages)
    assert sum(r.timings[k] for k in stages) <= r.timings["total"] * 1.05 + 1e-3
