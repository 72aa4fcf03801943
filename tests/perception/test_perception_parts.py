"""The perception building blocks: back-projection, voxel grid, RANSAC plane, clustering."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.errors import CaptureError
from app.perception.cloud import backproject, transform_points, voxel_downsample
from app.perception.cluster import attach_floating_clusters, euclidean_clusters
from app.perception.plane import fit_plane_ransac
from app.types import CameraIntrinsics

K = CameraIntrinsics(width=4, height=3, fx=100.0, fy=200.0, cx=1.5, cy=1.0, depth_scale=0.001)


def test_backproject_pinhole_and_pixel_indices():
    depth = np.zeros((3, 4), np.uint16)
    depth[2, 3] = 1000  # u = 3, v = 2 at 1 m
    depth[0, 0] = 500
    points, pixels = backproject(depth, K)
    np.testing.assert_array_equal(pixels, [0, 2 * 4 + 3])
    np.testing.assert_allclose(points[1], [(3 - 1.5) / 100.0, (2 - 1.0) / 200.0, 1.0])
    np.testing.assert_allclose(points[0], [-1.5 / 100 * 0.5, -1.0 / 200 * 0.5, 0.5])


def test_backproject_rejects_bad_images():
    with pytest.raises(CaptureError, match="2-D"):
        backproject(np.zeros((3, 4, 3), np.uint16), K)
    with pytest.raises(CaptureError, match="4x3"):
        backproject(np.ones((4, 3), np.uint16), K)
    with pytest.raises(CaptureError, match="depth_scale"):
        backproject(np.ones((3, 4), np.uint16), CameraIntrinsics(4, 3, 1.0, 1.0, 0, 0, 0.0))


def test_transform_points():
    T = np.eye(4)
    T[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    T[:3, 3] = [1, 2, 3]
    np.testing.assert_allclose(transform_points(T, np.array([[1.0, 0, 0]])), [[1, 3, 3]])


def test_voxel_downsample_means_per_cube():
    pts = np.array([[0.001, 0, 0], [0.003, 0, 0], [0.011, 0, 0], [0.0, 0.02, 0]])
    centroids, inverse = voxel_downsample(pts, 0.005)
    assert len(centroids) == 3
    np.testing.assert_array_equal(inverse[0], inverse[1])
    np.testing.assert_allclose(centroids[inverse[0]], [0.002, 0, 0])
    assert len({int(i) for i in inverse[1:]}) == 3
    assert voxel_downsample(np.zeros((0, 3)), 0.005)[0].shape == (0, 3)


def _plane_cloud(n=4000, outliers=2000, tilt_deg=5.0, seed=1):
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-0.5, 0.5, size=(n, 2))
    t = math.radians(tilt_deg)
    z = 0.3 + math.tan(t) * xy[:, 0] + rng.normal(0, 0.001, n)
    noise = rng.uniform(-0.5, 0.5, size=(outliers, 3)) + np.array([0.0, 0.0, 0.3])
    return np.vstack([np.column_stack([xy, z]), noise]), t


def test_ransac_recovers_a_plane_among_outliers():
    pts, tilt = _plane_cloud()
    up = np.array([0.0, 0.0, 1.0])
    fit = fit_plane_ransac(pts, 0.005, 300, seed=0, up=up, max_tilt=math.radians(15))
    assert fit.found
    np.testing.assert_allclose(fit.normal, [-math.sin(tilt), 0, math.cos(tilt)], atol=0.01)
    assert abs(fit.tilt - tilt) < 0.01
    assert fit.n_inliers >= 3900 and fit.inlier_rms < 0.0015
    again = fit_plane_ransac(pts, 0.005, 300, seed=0, up=up, max_tilt=math.radians(15))
    np.testing.assert_array_equal(fit.coefficients, again.coefficients)


def test_ransac_rejects_tilted_planes_and_says_how_tilted():
    pts, _ = _plane_cloud(tilt_deg=40.0, outliers=100)
    up = np.array([0.0, 0.0, 1.0])
    fit = fit_plane_ransac(pts, 0.005, 300, seed=0, up=up, max_tilt=math.radians(15))
    assert fit.best_tilt_rejected is not None
    assert abs(math.degrees(fit.best_tilt_rejected) - 40.0) < 3.0
    assert not fit.found or fit.n_inliers < 100  # only a chance plane through the outliers


def test_ransac_orients_toward_the_viewpoint():
    pts, _ = _plane_cloud(tilt_deg=0.0, outliers=0)
    fit = fit_plane_ransac(pts, 0.005, 50, seed=0, viewpoint=np.array([0.0, 0.0, -1.0]))
    assert fit.normal[2] < -0.99


def _blob(centre, n=400, r=0.02, seed=0):
    rng = np.random.default_rng(seed)
    return np.asarray(centre) + rng.uniform(-r, r, size=(n, 3))


def test_clusters_numbered_by_size_noise_marked():
    pts = np.vstack([_blob([0, 0, 0.05], 300), _blob([0.2, 0, 0.05], 900, r=0.03), [[1, 1, 1]]])
    labels, sizes = euclidean_clusters(pts, 0.005, 0.012, 4)
    assert len(sizes) == 2 and sizes[0] > sizes[1]
    assert np.all(labels[300:1200] == 0) and np.all(labels[:300] == 1)
    assert labels[-1] == -1


def test_floating_piece_joins_the_object_below_it():
    body = _blob([0.0, 0.0, 0.04], 800, r=0.03)  # rests on the table (lowest ~1 cm)
    lid = _blob([0.0, 0.0, 0.09], 200, r=0.01)  # 1.5 cm above the body's top
    far = _blob([0.3, 0.0, 0.2], 200, r=0.01)  # floats, nothing near
    pts = np.vstack([body, lid, far])
    heights = pts[:, 2]
    labels, sizes = euclidean_clusters(pts, 0.005, 0.012, 4)
    assert len(sizes) == 3
    joined, joined_sizes = attach_floating_clusters(pts, labels, heights, 0.005, 0.03, 0.02)
    assert len(joined_sizes) == 2
    assert len(np.unique(joined[:1000])) == 1
    assert joined[1000] != joined[0] and np.all(joined[1000:] == joined[1000])
