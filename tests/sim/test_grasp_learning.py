"""Dataset splits and the shipped grasp weights."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from app.errors import InputError
from app.objects.library import PRESETS, build_object
from app.planning.grasp_model import GraspModel
from app.sim.grasp_candidates import random_camera, render_object_cloud
from app.sim.grasp_learning import DEFAULT_WEIGHTS, split_dataset, with_heldout


def test_split_keeps_heldout_objects_and_views_apart():
    names = np.array(["a", "b", "c", "a", "b", "c"] * 5)
    data = {
        "view_object": names,
        "heldout_objects": np.array(["c"]),
        "view_index": np.repeat(np.arange(len(names)), 3),
    }
    s = split_dataset(data, heldout_view_fraction=0.2, seed=0)
    vi = data["view_index"]
    assert len(s.train) + len(s.heldout_trials) + len(s.heldout_objects) == len(vi)
    assert set(names[vi[s.heldout_objects]]) == {"c"}
    assert "c" not in set(names[vi[s.train]]) | set(names[vi[s.heldout_trials]])
    assert not set(vi[s.train]) & set(vi[s.heldout_trials])  # split by view
    assert len(set(vi[s.heldout_trials])) == 4  # 20 % of the 20 views of a and b


def _views(n_views: int, trials_per_view: int = 3) -> dict[str, np.ndarray]:
    names = np.array(["a", "b", "c"] * n_views)[:n_views]
    return {
        "format": np.array("test"),
        "heldout_objects": np.array(["c"]),
        "reasons": np.array(["ok"]),
        "view_object": names,
        "cloud_world": np.zeros((n_views, 2, 3)),
        "view_index": np.repeat(np.arange(n_views), trials_per_view),
        "label": np.zeros(n_views * trials_per_view, dtype=np.int8),
    }


def test_a_joined_dataset_holds_out_the_trials_each_of_its_datasets_would_alone():
    """A model trained on several datasets is measured on one of them without a view it saw."""
    from app.sim.grasp_dataset import concat_datasets

    a, b, c = _views(40), _views(25, 2), _views(30)
    joined = concat_datasets([a, concat_datasets([b, c])])
    assert joined["view_source"].tolist() == [0] * 40 + [1] * 25 + [2] * 30
    split = split_dataset(joined, heldout_view_fraction=0.2, seed=3)
    t0 = 0
    for d in (a, b, c):
        alone = split_dataset(d, heldout_view_fraction=0.2, seed=3)
        n = len(d["view_index"])
        for part in ("train", "heldout_trials", "heldout_objects"):
            got = getattr(split, part)
            mine = got[(got >= t0) & (got < t0 + n)] - t0
            np.testing.assert_array_equal(mine, getattr(alone, part))
        assert len(alone.heldout_trials) > 0
        t0 += n
    # One dataset splits as before (the draw over all its other views).
    vi = a["view_index"]
    others = np.flatnonzero(a["view_object"] != "c")
    want = np.random.default_rng(3).permutation(others)[: round(0.2 * len(others))]
    got = split_dataset(a, heldout_view_fraction=0.2, seed=3).heldout_trials
    np.testing.assert_array_equal(np.unique(vi[got]), np.sort(want))


def test_other_held_out_types_or_none():
    names = np.array(["a", "b", "c"] * 4)
    data = {
        "view_object": names,
        "heldout_objects": np.array(["c"]),
        "view_index": np.repeat(np.arange(len(names)), 2),
    }
    every = split_dataset(with_heldout(data, []), heldout_view_fraction=0.25, seed=0)
    assert len(every.heldout_objects) == 0
    assert set(names[data["view_index"][every.train]]) == {"a", "b", "c"}
    b_out = split_dataset(with_heldout(data, ["b"]), heldout_view_fraction=0.25, seed=0)
    assert set(names[data["view_index"][b_out.heldout_objects]]) == {"b"}
    assert data["heldout_objects"].tolist() == ["c"]  # the data itself is left as it was
    with pytest.raises(InputError, match=r"heldout.*teapot"):
        with_heldout(data, ["teapot"])


def test_shipped_weights_prefer_a_grasp_on_the_object_to_one_beside_it():
    model = GraspModel.load(DEFAULT_WEIGHTS)
    obj = build_object(PRESETS["sugar_box"])  # a held-out object: 0.09 x 0.04 x 0.175
    T = np.eye(4)
    T[:2, 3] = (0.6, 0.0)
    visual = obj.visual.copy()
    visual.apply_transform(T)
    rng = np.random.default_rng(0)
    cloud = render_object_cloud(visual, random_camera((0.6, 0.0, 0.09), rng), rng)
    scorer = model.for_object(cloud)

    def top(x: float) -> np.ndarray:  # palm down, fingers closing across the 4 cm side (y)
        P = np.eye(4)
        P[:3, 0] = (0.0, 1.0, 0.0)
        P[:3, 2] = (0.0, 0.0, -1.0)
        P[:3, 1] = np.cross(P[:3, 2], P[:3, 0])
        P[:3, 3] = (x, 0.0, 0.185)
        return P

    Ts = torch.as_tensor(np.stack([top(0.6), top(0.7)]))
    p = scorer.success(scorer.theta_from_world(Ts, torch.zeros(2))).numpy()
    assert p[0] > 0.5 > p[1], p
