"""perceive() on simulated captures (SAPIEN-settled scenes rendered by the simulated D455).

Ground truth is the capture's ``labels`` (per-pixel object index, 0 = none) and
``truth['objects']``. The reference centroid of an object is the centroid of its *visible* part:
the mean of the world points (back-projected with the capture's own depth, intrinsics and
``T_world_camera``) of every valid pixel labelled with that object. Perception must find every
object (one cluster each, the right count) and put each cluster's centroid within 1 cm of that
reference (it drops the bottom ``min_height`` of each object with the table, a few mm at most).

The shipped scenes come from ``app.scenes.catalog`` (``list_scenes()``), rendered by
``app.pipeline.load_capture(entry, seed=0)``; while the catalogue does not exist those cases
skip. One inline scene rendered through ``app.sim.render`` runs regardless.
"""

from __future__ import annotations

import importlib
import importlib.util

import numpy as np
import pytest

from app.perception import perceive
from app.perception.cloud import backproject, transform_points
from app.pipeline import load_capture
from app.types import Capture

CENTROID_TOLERANCE = 0.01


def _has_module(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except ModuleNotFoundError:
        return False


def _catalog_entries() -> tuple[list, str | None]:
    if not _has_module("app.scenes.catalog"):
        return [], "app.scenes.catalog does not exist yet (list_scenes / load_capture)"
    catalog = importlib.import_module("app.scenes.catalog")
    # Simulated scenes only: recorded captures carry no ground truth to compare with.
    entries = [e for e in catalog.list_scenes() if e.kind == "simulated"]
    if not entries:
        return [], "app.scenes.catalog.list_scenes() returned no scene"
    return entries, None


ENTRIES, SKIP_REASON = _catalog_entries()


def _entry_id(entry) -> str:
    return str(getattr(entry, "name", entry))


def check_capture(capture: Capture) -> None:
    """Every visible object is one cluster, its centroid within 1 cm of the visible part's."""
    assert capture.labels is not None and capture.truth is not None
    points_camera, pixels = backproject(capture.depth, capture.intrinsics)
    points = transform_points(capture.T_world_camera, points_camera)
    labels = np.asarray(capture.labels).ravel()
    point_labels = labels[pixels]
    expected = {}
    for obj in capture.truth["objects"]:
        if obj.get("fell_off"):
            continue
        visible = points[point_labels == obj["index"]]
        assert len(visible) > 0, f"{capture.name}: object {obj['id']} is not visible at all"
        expected[obj["index"]] = (obj["id"], visible.mean(axis=0))

    result = perceive(capture)
    found = {}
    for cluster in result.objects:
        votes = np.bincount(labels[cluster.pixels], minlength=1)
        votes[0] = 0
        index = int(np.argmax(votes))
        assert votes[index] > 0.9 * cluster.n_points, (
            f"{capture.name}: cluster {cluster.index} is a mix of labels {np.flatnonzero(votes)}"
        )
        assert index not in found, f"{capture.name}: object index {index} split in two clusters"
        found[index] = cluster
    assert sorted(found) == sorted(expected), (
        f"{capture.name}: clusters of objects {sorted(found)}, expected {sorted(expected)}"
    )
    for index, (obj_id, centroid) in expected.items():
        err = float(np.linalg.norm(found[index].centroid - centroid))
        assert err < CENTROID_TOLERANCE, f"{capture.name}: {obj_id} centroid off by {err:.4f} m"

    pick_index = capture.truth.get("pick_index")
    if capture.task is not None and pick_index in found:
        assert result.pick is found[pick_index]


@pytest.mark.skipif(SKIP_REASON is not None, reason=SKIP_REASON or "")
@pytest.mark.parametrize("entry", ENTRIES, ids=[_entry_id(e) for e in ENTRIES])
def test_shipped_scene(entry):
    check_capture(load_capture(entry, seed=0))


INLINE_SCENE = {
    "name": "perception-inline",
    "table": {"center": [0.60, 0.0], "size": [0.80, 1.10], "height": 0.0},
    "objects": [
        {
            "id": "can1",
            "shape": "cylinder",
            "radius": 0.033,
            "height": 0.101,
            "pose": [0.55, 0.25, 0.0],
        },
        {"id": "box1", "shape": "box", "size": [0.16, 0.06, 0.21], "pose": [0.65, -0.05, 0.6]},
        {"id": "mug1", "shape": "mug", "radius": 0.04, "height": 0.08, "pose": [0.45, -0.25, 0.3]},
    ],
    "pick": "can1",
    "place_region": {"min": [0.45, 0.05], "max": [0.80, 0.45]},
    "target": [0.62, 0.20, 0.0],
    "camera": {"model": "d455", "position": [1.3, 0.0, 0.75], "look_at": [0.6, 0.1, 0.0]},
}


@pytest.mark.skipif(
    not (_has_module("app.sim.render") and _has_module("app.scenes.spec")),
    reason="app.sim.render / app.scenes.spec are missing",
)
def test_inline_rendered_scene():
    from app.scenes.spec import scene_from_dict
    from app.sim.render import render_scene

    check_capture(render_scene(scene_from_dict(INLINE_SCENE), seed=0))
