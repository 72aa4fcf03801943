"""Generated benchmark scenes: valid, varied, reachable, the target in a gap."""

from __future__ import annotations

import numpy as np
import pytest

from app.bench.scenes import (
    GeneratorConfig,
    generate_scene,
    generate_scenes,
    polygon_distance,
    target_footprint,
)
from app.errors import InputError
from app.scenes.spec import footprint_xy, scene_from_dict


@pytest.fixture(scope="module")
def batch():
    return generate_scenes(20, seed=0)


def test_scenes_are_valid_and_round_trip(batch) -> None:
    names = [s.name for s in batch]
    assert len(set(names)) == len(names)
    for s in batch:
        again = scene_from_dict(s.to_dict())
        assert again.object_ids == s.object_ids
        assert 4 <= len(s.objects) <= 7
        assert s.place_region.contains(s.target.x, s.target.y)
        assert -np.pi / 2 < s.target.yaw <= np.pi / 2


def test_batch_has_at_least_ten_object_types(batch) -> None:
    types = {o.spec.name for s in batch for o in s.objects}
    assert len(types) >= 10, types


def test_objects_apart_and_within_reach(batch) -> None:
    c = GeneratorConfig()
    for s in batch:
        fps = [footprint_xy(o.spec, o.pose) for o in s.objects]
        for o in s.objects:
            assert c.reach_x[0] <= o.pose.x <= c.reach_x[1], (s.name, o.id)
            assert abs(o.pose.y) < c.reach_abs_y, (s.name, o.id)
        for i in range(len(fps)):
            for j in range(i):
                assert polygon_distance(fps[i], fps[j]) >= c.min_gap - 1e-9, (s.name, i, j)
        pick = s.object(s.pick)
        # The pick object starts on the other side of the table from its target, in the open.
        assert np.sign(pick.pose.y) == -np.sign(s.target.y)
        pfp = footprint_xy(pick.spec, pick.pose)
        others = [f for o, f in zip(s.objects, fps, strict=True) if o.id != s.pick]
        assert min(polygon_distance(pfp, f) for f in others) >= c.pick_clearance - 1e-9


def test_target_lies_in_a_gap_between_two_objects(batch) -> None:
    for s in batch:
        ghost = target_footprint(s)
        centre = ghost.mean(axis=0)
        near = []
        for o in s.objects:
            if o.id == s.pick:
                continue
            fp = footprint_xy(o.spec, o.pose)
            d = polygon_distance(ghost, fp)
            assert d > 0.0, (s.name, o.id)  # the target itself is free
            if d <= 0.08:
                near.append(fp.mean(axis=0) - centre)
        assert len(near) >= 2, s.name
        # Two of the near objects sit on opposite sides of the target.
        dirs = [v / np.linalg.norm(v) for v in near]
        assert min(float(a @ b) for a in dirs for b in dirs) < -0.9, s.name
        # Each of the two closest neighbours leaves at most a few centimetres of play.
        ds = sorted(
            polygon_distance(ghost, footprint_xy(o.spec, o.pose))
            for o in s.objects
            if o.id != s.pick
        )
        assert ds[0] + ds[1] <= 0.085, (s.name, ds[:2])


def test_a_flanker_that_would_overhang_the_table_is_laid_out_again() -> None:
    """Scene 158 of seed 4 first drew a flanker (a pitcher) 0.445 m to the side, its handle over
    the table's edge; the generator draws again instead of producing a scene the scene loader
    refuses, and every object of it stands on the table."""
    s = generate_scene(158, seed=4)
    for o in s.objects:
        fp = footprint_xy(o.spec, o.pose)
        assert s.table.contains(fp, slack=0.0), (o.id, fp.min(0), fp.max(0))


def test_deterministic_and_prefix_stable() -> None:
    a = generate_scenes(3, seed=5)
    b = generate_scenes(5, seed=5)
    assert [s.to_dict() for s in a] == [s.to_dict() for s in b[:3]]
    assert generate_scene(1, seed=5).to_dict() == a[1].to_dict()
    assert generate_scenes(1, seed=6)[0].to_dict() != a[0].to_dict()


def test_bad_count_is_refused() -> None:
    with pytest.raises(InputError) as e:
        generate_scenes(0)
    assert e.value.field == "n"
