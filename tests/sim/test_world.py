"""Tests of the scene world (app/sim/world.py): build and settle scene files in SAPIEN."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from app.scenes.spec import scene_from_dict
from app.sim.world import WorldConfig, build_world

SCENE = {
    "name": "settle",
    "table": {"center": [0.6, 0.0], "size": [0.8, 1.0], "height": 0.1},
    "objects": [
        {"id": "box", "shape": "box", "size": [0.09, 0.04, 0.175], "pose": [0.55, -0.2, 0.4]},
        {"id": "can", "preset": "tomato_soup_can", "pose": [0.65, 0.2, 0.0]},
    ],
    "pick": "can",
    "place_region": {"min": [0.4, -0.3], "max": [0.8, 0.3]},
    "target": [0.6, 0.0, 0.0],
    "camera": {"model": "d455", "position": [1.3, 0.0, 0.75], "look_at": [0.6, 0.0, 0.1]},
}


def test_box_and_can_settle_upright_at_table_height() -> None:
    spec = scene_from_dict(SCENE)
    world = build_world(spec)
    res = world.settle(1.0)
    assert res.ok and res.fell_off == () and res.toppled == ()
    assert res.seconds == pytest.approx(1.0, abs=1e-9)
    for obj in res.objects:
        T = obj.T_world_obj
        assert T[2, 3] == pytest.approx(0.1, abs=0.002)  # bottom face on the table top
        assert obj.tilt_rad < np.radians(1.0)
        assert obj.displacement_m < 0.005
    box = res.object("box").T_world_obj
    yaw = np.arctan2(box[1, 0], box[0, 0])
    assert yaw == pytest.approx(0.4, abs=0.01)
    assert np.allclose(res.T_world_obj["can"][:2, 3], [0.65, 0.2], atol=0.005)


def test_toppling_and_falling_objects_are_reported() -> None:
    # The scene validation refuses such poses, so move valid objects in physics before settling.
    spec = scene_from_dict(copy.deepcopy(SCENE))
    world = build_world(spec, WorldConfig())
    T = world.pose("can")
    T[0, 3] = 1.2  # beyond the table's far edge (x max 1.0)
    world.physx.set_body_pose(world.bodies["can"], T)
    Tb = world.pose("box")
    # Lying on its side: object z along world -y, object y (0.04 m thick) up.
    Tb[:3, :3] = [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]
    Tb[2, 3] = 0.1 + 0.02 + 0.002
    world.physx.set_body_pose(world.bodies["box"], Tb)
    res = world.settle(1.0)
    assert not res.ok
    assert res.fell_off == ("can",)
    assert res.toppled == ("box",)
    assert res.object("can").T_world_obj[2, 3] < 0.0
    assert res.object("box").tilt_rad > np.radians(60)
