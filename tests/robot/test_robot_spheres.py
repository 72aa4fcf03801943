"""The sphere model covers each link's collision geometry."""

from __future__ import annotations

import numpy as np
import trimesh

from app.robot import model as m
from app.robot.spheres import link_collision_mesh, link_spheres, sphere_link_names


def test_every_collision_link_has_spheres() -> None:
    spheres = link_spheres()
    assert tuple(spheres) == sphere_link_names()
    assert set(m.ARM_LINK_NAMES) <= set(spheres) and m.PALM_LINK not in spheres
    for link, s in spheres.items():
        assert s.ndim == 2 and s.shape[1] == 4 and len(s) >= 1, link
        assert np.all(s[:, 3] > 0.0) and np.all(s[:, 3] < 0.15), link
    assert sum(len(s) for s in spheres.values()) < 120  # fast enough for batched queries
    assert tuple(link_spheres(hand=False)) == m.ARM_LINK_NAMES


def test_spheres_cover_random_surface_points() -> None:
    rng = np.random.default_rng(12345)  # not the seed used to build the spheres
    for link, s in link_spheres().items():
        mesh = link_collision_mesh(link)
        pts = trimesh.sample.sample_surface(mesh, 2000, seed=rng)[0]
        d = np.linalg.norm(pts[:, None] - s[None, :, :3], axis=2) - s[None, :, 3]
        outside = d.min(axis=1)
        assert outside.max() < 0.01, f"{link}: a point {outside.max():.4f} m outside"
        assert np.mean(outside > 0.0) < 0.01, link


def test_hand_spheres_hug_the_primitives() -> None:
    s = link_spheres()
    palm = s[m.HAND_BASE_LINK]
    # the palm's contact surface is at z = 0.05 in reflex_base: spheres stick out < 15 mm
    assert (palm[:, 2] + palm[:, 3]).max() < 0.05 + 0.015
    prox = s["reflex_proximal_link_1"]
    assert np.abs(prox[:, 0]).max() < 1e-12 and (prox[:, 3].max() < 0.02)
