"""Tests of app.planning.place_starts."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from app.errors import InputError
from app.planning.place_starts import PlaceStartConfig, footprint_mask, place_starts
from app.planning.placement import GaussianTargetLikelihood
from app.planning.sdf import SceneSDF, SDFConfig
from app.types import PlaceRegion

BOX_LO, BOX_HI = np.array([0.57, 0.07]), np.array([0.67, 0.17])  # xy of a 10 x 10 x 20 cm box
REGION = PlaceRegion(min=(0.45, -0.05), max=(0.8, 0.3))
CFG = PlaceStartConfig(max_starts=40)


def box_points(lo=BOX_LO, hi=BOX_HI, height=0.2) -> np.ndarray:
    g = np.mgrid[lo[0] : hi[0] : 0.004, lo[1] : hi[1] : 0.004, 0.0:height:0.01]
    return g.reshape(3, -1).T + np.array([0.0, 0.0, 0.01])


def footprint() -> np.ndarray:
    """A can (r 3.3 cm, sparse top and side points) plus hand points on one side (+x)."""
    rng = np.random.default_rng(0)
    a = rng.uniform(0, 2 * np.pi, 300)
    r = 0.033 * np.sqrt(rng.uniform(0, 1, 300))
    can = np.column_stack([r * np.cos(a), r * np.sin(a), rng.uniform(0, 0.1, 300)])
    hand = np.column_stack(
        [rng.uniform(0.03, 0.07, 100), rng.uniform(-0.02, 0.02, 100), np.full(100, 0.08)]
    )
    return np.concatenate([can, hand])


def world_footprint(xy_yaw: np.ndarray, fp: np.ndarray) -> np.ndarray:
    x, y, yaw = xy_yaw
    c, s = math.cos(yaw), math.sin(yaw)
    return fp[:, :2] @ np.array([[c, s], [-s, c]]) + np.array([x, y])


def inside_box(p: np.ndarray) -> np.ndarray:
    return np.all((p >= BOX_LO) & (p <= BOX_HI), axis=1)


@pytest.fixture(scope="module")
def result_far_target():
    H = GaussianTargetLikelihood((0.74, -0.01, 0.3), alpha=20.0)
    return H, place_starts(box_points(), 0.0, REGION, footprint(), H, CFG)


def test_starts_avoid_the_box(result_far_target) -> None:
    _, res = result_far_target
    fp = footprint()
    assert res.xy_yaw.shape[0] > 10 and np.all(res.collision_free)
    assert 0 < res.n_free < res.n_candidates  # the box blocks some centres
    for start in res.xy_yaw:
        assert not inside_box(world_footprint(start, fp)).any()


def test_starts_inside_region_and_sorted(result_far_target) -> None:
    H, res = result_far_target
    xy = res.xy_yaw[:, :2]
    assert np.all(xy >= np.array(REGION.min) - 1e-9) and np.all(xy <= np.array(REGION.max) + 1e-9)
    assert np.all(np.diff(res.log_prob) <= 0.0)
    np.testing.assert_allclose(res.log_prob, H.log_prob(torch.from_numpy(res.xy_yaw)).numpy())
    assert res.xy_yaw.shape[0] <= CFG.max_starts
    assert np.all(np.abs(res.xy_yaw[:, 2]) <= np.pi + 1e-12)


def test_best_start_near_free_target(result_far_target) -> None:
    _, res = result_far_target
    best = res.xy_yaw[0]
    assert np.linalg.norm(best[:2] - np.array([0.74, -0.01])) <= 0.5 * math.sqrt(2) * 0.01 + 1e-9
    d_yaw = abs((best[2] - 0.3 + np.pi) % (2 * np.pi) - np.pi)
    assert d_yaw <= np.pi / CFG.n_yaws + 1e-9


def test_target_on_the_box_gives_free_starts_beside_it() -> None:
    H = GaussianTargetLikelihood((0.62, 0.12, 0.0), alpha=20.0)
    res = place_starts(box_points(), 0.0, REGION, footprint(), H, CFG)
    fp = footprint()
    best = res.xy_yaw[0]
    assert not inside_box(world_footprint(best, fp)).any()
    # Pushed out of the box, but still as close as the footprint allows (can radius + box half).
    d = np.linalg.norm(best[:2] - np.array([0.62, 0.12]))
    assert 0.08 < d < 0.16


def test_empty_scene_every_centre_is_free_and_deterministic() -> None:
    H = GaussianTargetLikelihood((0.6, 0.1, 1.0), alpha=5.0)
    a = place_starts(np.zeros((0, 3)), 0.0, REGION, footprint(), H, CFG)
    b = place_starts(np.zeros((0, 3)), 0.0, REGION, footprint(), H, CFG)
    assert a.n_free == a.n_candidates
    np.testing.assert_array_equal(a.xy_yaw, b.xy_yaw)
    # Clusters spread over the region rather than piling up at the target.
    assert np.ptp(a.xy_yaw[:, 0]) > 0.2 and np.ptp(a.xy_yaw[:, 1]) > 0.2


def test_blocked_region_flags_starts_not_free() -> None:
    H = GaussianTargetLikelihood((0.6, 0.1, 0.0), alpha=5.0)
    wall = box_points(np.array([0.3, -0.2]), np.array([0.95, 0.45]), height=0.05)
    res = place_starts(wall, 0.0, REGION, footprint(), H, CFG)
    assert res.n_free == 0 and res.xy_yaw.shape[0] == CFG.max_starts
    assert not res.collision_free.any()


def test_points_on_table_are_not_obstacles() -> None:
    H = GaussianTargetLikelihood((0.6, 0.1, 0.0), alpha=5.0)
    flat = box_points(height=0.001) - np.array([0.0, 0.0, 0.008])  # 2 mm above the table
    res = place_starts(flat, 0.0, REGION, footprint(), H, CFG)
    assert res.n_free == res.n_candidates


def test_with_sdf_occupancy_shadows_block_behind_the_box() -> None:
    # Only the top face is seen from a camera at +x: the shadow covers the region behind (-x).
    top = box_points(height=0.2)
    top = top[top[:, 2] > 0.195]
    cfg = SDFConfig(xy_min=(0.3, -0.3), xy_max=(0.9, 0.5), z_above_table=0.4)
    sdf = SceneSDF.build(top, 0.0, camera_origin=np.array([1.3, 0.1, 0.75]), config=cfg)
    H = GaussianTargetLikelihood((0.45, 0.12, 0.0), alpha=20.0)
    raw = place_starts(top, 0.0, REGION, footprint(), H, CFG)
    conservative = place_starts(sdf.occupied_points(), 0.0, REGION, footprint(), H, CFG)
    assert conservative.n_free < raw.n_free
    fp = footprint()
    for start in conservative.xy_yaw:
        assert not inside_box(world_footprint(start, fp)).any()


def test_footprint_mask_is_solid_and_rotates() -> None:
    pts = np.array([[0.05, 0.0], [-0.05, 0.0], [0.0, 0.02], [0.0, -0.02]])
    ring = np.array([[0.03 * math.cos(a), 0.03 * math.sin(a)] for a in np.linspace(0, 6.28, 60)])
    m = footprint_mask(ring, 0.0, 0.01, 5)
    assert m.shape == (11, 11) and m[5, 5]  # hole filled
    m0 = footprint_mask(pts, 0.0, 0.01, 6)
    m90 = footprint_mask(pts, math.pi / 2, 0.01, 6)
    assert m0[11, 6] and not m0[6, 11]
    assert m90[6, 11] and not m90[11, 6]


def test_bad_inputs() -> None:
    H = GaussianTargetLikelihood((0.6, 0.1, 0.0), alpha=5.0)
    fp = footprint()
    with pytest.raises(InputError) as e:
        place_starts(box_points(), 0.0, ((0.8, 0.0), (0.5, 0.3)), fp, H, CFG)
    assert e.value.field == "place_region"
    with pytest.raises(InputError) as e:
        place_starts(box_points(), 0.0, REGION, np.zeros((0, 3)), H, CFG)
    assert e.value.field == "footprint_points"
    with pytest.raises(InputError) as e:
        place_starts(np.array([[0.5, np.nan, 0.1]]), 0.0, REGION, fp, H, CFG)
    assert e.value.field == "scene_points"
    with pytest.raises(InputError) as e:
        PlaceStartConfig(n_yaws=2)
    assert e.value.field == "place_starts.n_yaws"
