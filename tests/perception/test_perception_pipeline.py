"""perceive() on synthetic ray-cast captures: table, clusters, pick selection, Z_O / Z_E, errors."""

from __future__ import annotations

import numpy as np
import pytest
from perception_synth import BOX_A, BOX_B, CAMERA, INTRINSICS, box_capture, look_at, render_depth

from app.errors import CaptureError, InputError, PerceptionError
from app.perception import PerceptionConfig, perceive, table_frame_from_capture
from app.types import SE2, CameraIntrinsics, Capture, PickSelector, PlaceRegion, SceneTask


def _task(**pick) -> SceneTask:
    return SceneTask(PickSelector(**pick), PlaceRegion((0.4, -0.3), (0.8, 0.3)), SE2(0.6, 0.0, 0.0))


def _inside(points: np.ndarray, box, margin: float = 0.01) -> np.ndarray:
    lo, hi = np.asarray(box[0]) - margin, np.asarray(box[1]) + margin
    return np.all((points >= lo) & (points <= hi), axis=1)


def _object_of(result, box):
    """The object cluster whose points lie in ``box``."""
    hits = [o for o in result.objects if _inside(o.points, box).all()]
    assert len(hits) == 1, f"expected exactly one cluster inside {box}, got {len(hits)}"
    return hits[0]


def _pixel_mask(box, table_z: float = 0.0) -> np.ndarray:
    """Pixels where the box is the nearest surface: render with and without it."""
    with_box = box_capture(boxes=(BOX_A, BOX_B), table_z=table_z, noise=0.0).depth
    without = box_capture(
        boxes=tuple(b for b in (BOX_A, BOX_B) if b != box), table_z=table_z, noise=0.0
    ).depth
    return with_box != without


@pytest.fixture(scope="module")
def boxes_result():
    return perceive(box_capture())


def test_table_and_two_boxes(boxes_result):
    r = boxes_result
    assert abs(r.table.height) < 0.002
    np.testing.assert_allclose(r.table.normal, [0.0, 0.0, 1.0], atol=0.01)
    assert r.table.inlier_rms < 0.002
    assert r.table.n_inliers > 10_000
    assert len(r.objects) == 2
    a, b = _object_of(r, BOX_A), _object_of(r, BOX_B)
    # The camera (at x = 1.3) sees the +x face and the top: full x, y, z extents are visible
    # (minus the bottom min_height of the sides).
    np.testing.assert_allclose(a.extent, [0.08, 0.08, 0.12], atol=0.012)
    np.testing.assert_allclose(b.extent, [0.06, 0.16, 0.20], atol=0.012)
    assert [o.index for o in r.objects] == [0, 1]
    assert r.objects[0].n_points >= r.objects[1].n_points
    for o in r.objects:
        np.testing.assert_allclose(o.centroid, o.points.mean(axis=0))
        assert o.pixels.shape == (o.n_points,) and o.points.shape == (o.n_points, 3)
        assert np.all(r.table.height_of(o.points) >= PerceptionConfig().min_height)
    assert r.pick_index is None and r.pick is None
    assert r.Z_O.shape == (0, 3)
    # Without a task, Z_E is every object point (downsampled), and no table point.
    assert _inside(r.Z_E, BOX_A).sum() + _inside(r.Z_E, BOX_B).sum() == len(r.Z_E)
    assert np.all(np.abs(r.table_points[:, 2]) < 0.006)
    assert set(r.timings) >= {"backproject", "table", "cluster", "select", "total"}


def test_pixels_map_back_to_the_depth_image(boxes_result):
    mask = _pixel_mask(BOX_B)
    b = _object_of(boxes_result, BOX_B)
    on_mask = mask.ravel()[b.pixels]
    assert on_mask.mean() > 0.99
    assert len(b.pixels) > 0.9 * mask.sum()


def test_table_at_another_height_crops_relative_to_it():
    r = perceive(box_capture(table_z=0.72))
    assert abs(r.table.height - 0.72) < 0.002
    assert len(r.objects) == 2
    assert r.objects[0].centroid[2] > 0.72


def test_absolute_crop_misses_a_high_table():
    config = PerceptionConfig(crop_relative_to_table=False)
    with pytest.raises(PerceptionError, match="workspace"):
        perceive(box_capture(table_z=0.72), config)


@pytest.mark.parametrize(
    "pick",
    [
        {"point": (0.66, 0.18, 0.10)},  # on the +x face of box B
        {"region": ((0.55, 0.05), (0.75, 0.30))},
        {"mask": "B"},
    ],
    ids=["point", "region", "mask"],
)
def test_pick_selection(pick):
    if pick.get("mask") == "B":
        pick = {"mask": _pixel_mask(BOX_B)}
    r = perceive(box_capture(task=_task(**pick)))
    assert r.pick is _object_of(r, BOX_B)
    assert len(r.Z_O) > 100 and _inside(r.Z_O, BOX_B).all()
    assert len(r.Z_E) > 50 and _inside(r.Z_E, BOX_A).all()
    # Downsampled: at most one point per voxel of the pick cloud.
    assert len(r.Z_O) < r.pick.n_points


def test_pick_mask_takes_the_cluster_holding_most_masked_pixels():
    mask = _pixel_mask(BOX_A)
    mask |= np.roll(_pixel_mask(BOX_B), 0)[:, :] & (np.arange(INTRINSICS.width) % 7 == 0)
    r = perceive(box_capture(task=_task(mask=mask)))
    assert r.pick is _object_of(r, BOX_A)


def test_full_resolution_outputs_when_asked():
    config = PerceptionConfig(downsample_outputs=False)
    r = perceive(box_capture(task=_task(point=(0.66, 0.18, 0.10))), config)
    np.testing.assert_array_equal(r.Z_O, r.pick.points)


def test_deterministic():
    cap = box_capture(task=_task(point=(0.66, 0.18, 0.10)))
    r1, r2 = perceive(cap), perceive(cap)
    np.testing.assert_array_equal(r1.table.coefficients, r2.table.coefficients)
    np.testing.assert_array_equal(r1.Z_O, r2.Z_O)
    np.testing.assert_array_equal(r1.Z_E, r2.Z_E)


def test_colors_follow_their_pixels():
    cap = box_capture()
    h, w = cap.depth.shape
    color = np.zeros((h, w, 3), np.uint8)
    color[..., 0] = np.arange(w)[None, :] % 256
    color[..., 1] = np.arange(h)[:, None] % 256
    cap.color = color
    r = perceive(cap)
    o = r.objects[0]
    np.testing.assert_array_equal(o.colors[:, 0], o.pixels % w)
    np.testing.assert_array_equal(o.colors[:, 1], o.pixels // w)


def test_tiny_cluster_is_not_an_object_but_is_in_Z_E():
    pebble = ((0.90, -0.40, 0.0), (0.915, -0.385, 0.015))
    task = _task(region=((0.5, -0.2), (0.62, -0.08)))
    r = perceive(box_capture(boxes=(BOX_A, BOX_B, pebble), task=task))
    assert len(r.objects) == 2
    assert r.pick is _object_of(r, BOX_A)
    assert _inside(r.Z_E, pebble).sum() > 0
    assert _inside(r.Z_E, BOX_B).sum() > 0


def test_table_frame_from_capture_recovers_a_level_frame():
    cap = box_capture()
    T = table_frame_from_capture(cap, object_distance=0.6)
    np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-9)
    # The camera's height above the table and its tilt are frame-independent.
    assert abs(T[2, 3] - CAMERA[2, 3]) < 0.005
    np.testing.assert_allclose(T[:3, 2] @ [0, 0, 1], CAMERA[:3, 2] @ [0, 0, 1], atol=0.01)
    cap.T_world_camera = T
    r = perceive(cap)
    assert abs(r.table.height) < 0.002
    big = r.objects[0]
    # Base 0.6 m from the largest object, along the view direction; x points at it.
    foot = big.centroid[:2]
    assert abs(foot[0] - 0.6) < 0.01 and abs(foot[1]) < 0.01
    assert len(r.objects) == 2


# ------------------------------------------------------------------------------------------
# Errors
# ------------------------------------------------------------------------------------------


def test_error_empty_depth():
    K = CameraIntrinsics(width=0, height=0, fx=1.0, fy=1.0, cx=0.0, cy=0.0)
    cap = Capture(depth=np.zeros((0, 0), np.uint16), intrinsics=K, T_world_camera=np.eye(4))
    with pytest.raises(CaptureError, match="empty"):
        perceive(cap)


def test_error_all_invalid_depth():
    cap = box_capture()
    cap.depth = np.zeros_like(cap.depth)
    with pytest.raises(CaptureError, match="no valid pixel"):
        perceive(cap)


def test_error_size_does_not_match_intrinsics():
    cap = box_capture()
    cap.depth = cap.depth[:, :-10]
    with pytest.raises(CaptureError, match=r"310x240.*320x240"):
        perceive(cap)
    with pytest.raises(CaptureError, match="intrinsics"):
        table_frame_from_capture(cap)


def test_error_color_size():
    cap = box_capture()
    cap.color = np.zeros((10, 10, 3), np.uint8)
    with pytest.raises(CaptureError, match="colour"):
        perceive(cap)


def test_error_bad_pose():
    cap = box_capture()
    cap.T_world_camera = np.eye(3)
    with pytest.raises(CaptureError, match="4x4"):
        perceive(cap)


def test_error_nothing_in_workspace():
    cap = box_capture()
    T = cap.T_world_camera.copy()
    T[0, 3] += 5.0  # camera moved 5 m away: everything falls outside x 0.1..1.3
    cap.T_world_camera = T
    with pytest.raises(PerceptionError, match="workspace crop"):
        perceive(cap)


def test_error_no_table_when_only_a_wall_is_seen():
    T = look_at(np.array([1.3, 0.0, 0.4]), np.array([0.6, 0.0, 0.4]))
    depth = render_depth(T, [], table_z=None, walls_x=0.5)
    cap = Capture(depth=depth, intrinsics=INTRINSICS, T_world_camera=T)
    with pytest.raises(PerceptionError, match=r"no table found.*tilted 90 deg"):
        perceive(cap)


def test_error_no_table_when_extrinsics_are_wrong():
    cap = box_capture()
    T = cap.T_world_camera.copy()
    R = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # 90 deg about x
    T[:3, :3] = R @ T[:3, :3]
    cap.T_world_camera = T
    config = PerceptionConfig(workspace_min=(-5, -5, -5), workspace_max=(5, 5, 5))
    with pytest.raises(PerceptionError, match="check T_world_camera"):
        perceive(cap, config)


def test_error_no_table_in_random_points():
    rng = np.random.default_rng(0)
    cap = box_capture()
    cap.depth = rng.integers(500, 2500, size=cap.depth.shape).astype(np.uint16)
    cap.T_world_camera = np.eye(4)
    config = PerceptionConfig(workspace_min=(-5, -5, -5), workspace_max=(5, 5, 5))
    with pytest.raises(PerceptionError, match="no table found"):
        perceive(cap, config)


def test_error_no_objects_above_the_table():
    with pytest.raises(PerceptionError, match="no object above the table"):
        perceive(box_capture(boxes=()))
    with pytest.raises(PerceptionError, match="no object above the table"):
        table_frame_from_capture(box_capture(boxes=()))


def test_error_nothing_at_the_pick_point():
    with pytest.raises(PerceptionError, match=r"pick point \(0\.300, 0\.500, 0\.050\).*m away"):
        perceive(box_capture(task=_task(point=(0.3, 0.5, 0.05))))


def test_error_pick_mask_on_the_table():
    mask = np.zeros((INTRINSICS.height, INTRINSICS.width), bool)
    mask[-20:, :40] = True  # bottom-left corner: table only
    with pytest.raises(PerceptionError, match="covers none"):
        perceive(box_capture(task=_task(mask=mask)))


def test_error_pick_mask_wrong_shape():
    with pytest.raises(InputError, match="pick mask") as info:
        perceive(box_capture(task=_task(mask=np.ones((10, 10), bool))))
    assert info.value.field == "pick.mask"


def test_error_pick_region_empty():
    with pytest.raises(PerceptionError, match="pick region"):
        perceive(box_capture(task=_task(region=((0.1, 0.5), (0.2, 0.6)))))


def test_error_bad_config():
    with pytest.raises(InputError):
        PerceptionConfig(workspace_min=(1.0, 0.0, 0.0), workspace_max=(0.5, 1.0, 1.0))
    with pytest.raises(InputError):
        PerceptionConfig(voxel_size=0.0)
