"""Tests of the procedural object library (app/objects)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from app.errors import InputError
from app.objects.library import (
    PRESETS,
    LibraryConfig,
    ObjectSpec,
    RandomShapes,
    build_object,
    preset,
    random_shape,
    spec_from_dict,
    vary_size,
    yaw_symmetry,
)

MM = 1e-3

# Nominal (x, y, z) extents of the presets; None = not checked on that axis (a handle or spout).
NOMINAL = {
    "cracker_box": (0.16, 0.06, 0.21),
    "sugar_box": (0.09, 0.04, 0.175),
    "mustard_bottle": (0.095, 0.058, 0.19),
    "tomato_soup_can": (0.066, 0.066, 0.101),
    "pitcher": (None, 0.14, 0.24),
    "gelatin_box": (0.085, 0.073, 0.028),
    "potted_meat_can": (0.10, 0.05, 0.084),
    "bleach_bottle": (0.10, 0.065, 0.25),
    "mug": (None, 0.08, 0.08),
    "duplo_2x2": (0.032, 0.032, 0.0192 + 0.0045),
    "duplo_2x4": (0.032, 0.064, 0.0192 + 0.0045),
}


def _winding_number(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Generalised winding number ``(N,)`` of a closed mesh at ``points`` (1 inside, 0 outside)."""
    a = mesh.triangles[None, :, 0, :] - points[:, None, :]
    b = mesh.triangles[None, :, 1, :] - points[:, None, :]
    c = mesh.triangles[None, :, 2, :] - points[:, None, :]
    la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
    det = np.einsum("pfi,pfi->pf", a, np.cross(b, c))
    den = (
        la * lb * lc
        + np.einsum("pfi,pfi->pf", a, b) * lc
        + np.einsum("pfi,pfi->pf", b, c) * la
        + np.einsum("pfi,pfi->pf", c, a) * lb
    )
    return (2.0 * np.arctan2(det, den)).sum(axis=1) / (4.0 * np.pi)


def _inside(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    return _winding_number(mesh, np.atleast_2d(points)) > 0.5


def _max_plane_distance(piece: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Max over the hull's face planes of the signed plane distance, ``(N,)``.

    <= 0 inside the convex piece; a lower bound of the distance outside it.
    """
    n = piece.face_normals
    d = np.einsum("ij,ij->i", n, piece.triangles[:, 0, :])
    return (points @ n.T - d[None, :]).max(axis=1)


@pytest.fixture(scope="module")
def models():
    return {name: build_object(spec) for name, spec in PRESETS.items()}


def test_at_least_ten_presets_with_names():
    assert len(PRESETS) >= 10
    assert set(NOMINAL) <= set(PRESETS)
    for name, spec in PRESETS.items():
        assert spec.name == name
        assert preset(name) is spec


def test_every_preset_builds_watertight(models):
    for name, m in models.items():
        assert m.visual.is_watertight, name
        assert m.visual.volume > 0, name
        assert m.visual.body_count == 1, name
        assert m.name == name
        assert m.shape == PRESETS[name].shape


@pytest.mark.parametrize("name", sorted(NOMINAL))
def test_extents_match_nominal(models, name):
    m = models[name]
    for axis, nominal in enumerate(NOMINAL[name]):
        if nominal is not None:
            assert abs(m.extent[axis] - nominal) < 3 * MM, (name, axis, m.extent)
    assert np.allclose(m.extent, m.visual.extents)


def test_object_frame_bottom_centre(models):
    for name, m in models.items():
        assert abs(m.visual.bounds[0][2]) < 1e-6, name
        bottom = m.visual.vertices[m.visual.vertices[:, 2] < 1e-6]
        # The bottom face is centred on the z axis (handles and spouts stay above it).
        centre = 0.5 * (bottom.min(axis=0) + bottom.max(axis=0))
        assert np.abs(centre[:2]).max() < 1 * MM, (name, centre)
        assert np.all(np.concatenate([c.vertices[:, 2] for c in m.collision]) > -1e-6), name


def test_collision_pieces_are_convex_and_cover_visual(models):
    rng = np.random.default_rng(0)
    for name, m in models.items():
        assert 1 <= len(m.collision) <= 32, name
        for piece in m.collision:
            assert piece.is_convex, name
            assert piece.is_watertight, name
            assert piece.volume > 0, name
        pts, _ = trimesh.sample.sample_surface(m.visual, 2000, seed=int(rng.integers(1 << 31)))
        dist = np.stack([_max_plane_distance(c, pts) for c in m.collision]).min(axis=0)
        assert dist.max() < 3 * MM, (name, dist.max())


def test_collision_pieces_do_not_bloat_visual(models):
    # Every collision vertex is on or near the visual (pieces don't stick out into free space).
    for name, m in models.items():
        v = np.concatenate([c.vertices for c in m.collision])
        v = v[:: max(1, len(v) // 200)]
        outside = v[~_inside(m.visual, v)]
        _, d, _ = trimesh.proximity.closest_point_naive(m.visual, outside)
        assert d.size == 0 or d.max() < 3 * MM, (name, d.max())


@pytest.mark.parametrize("name", ["mug", "pitcher"])
def test_handles(models, name):
    m = models[name]
    r = PRESETS[name].radius
    # Not convex: the handle's opening.
    assert m.visual.volume < 0.95 * m.visual.convex_hull.volume
    # A handle reaches well beyond the body radius on +x, in the visual and in collision.
    assert m.visual.bounds[1][0] > r + 0.02
    reach = max(c.vertices[:, 0].max() for c in m.collision)
    assert reach > r + 0.02
    handle_pieces = [c for c in m.collision if c.vertices[:, 0].max() > r + 0.005]
    assert len(handle_pieces) >= 4
    # There is a clear gap between body and handle at mid height (a finger fits through).
    h = PRESETS[name].height
    probe = np.array([[r + 0.006, 0.0, 0.5 * h]])
    assert not _inside(m.visual, probe)[0]
    assert _inside(m.visual, np.array([[0.0, 0.0, 0.5 * h]]))[0]
    assert all(_max_plane_distance(c, probe)[0] > 0 for c in m.collision)


def test_pitcher_has_spout(models):
    m = models["pitcher"]
    r = PRESETS["pitcher"].radius
    top = m.visual.vertices[m.visual.vertices[:, 2] > 0.95 * PRESETS["pitcher"].height]
    assert top[:, 0].min() < -(r + 0.005)


def test_convex_shapes_are_convex(models):
    for name in ["cracker_box", "tomato_soup_can", "gelatin_box"]:
        assert models[name].visual.is_convex


def test_mass_density_inertia(models):
    for name, m in models.items():
        spec = PRESETS[name]
        assert m.mass == pytest.approx(spec.mass)
        assert m.density == pytest.approx(m.mass / m.visual.volume)
        assert m.inertia.shape == (3, 3)
        assert np.allclose(m.inertia, m.inertia.T)
        assert np.all(np.linalg.eigvalsh(m.inertia) > 0)
        assert m.center_of_mass.shape == (3,)
        assert 0 < m.center_of_mass[2] < m.extent[2]
    box = models["cracker_box"]
    a, b, c = PRESETS["cracker_box"].size
    assert box.inertia[2, 2] == pytest.approx(box.mass * (a * a + b * b) / 12, rel=1e-6)
    assert np.allclose(box.center_of_mass, [0, 0, c / 2])
    cfg = LibraryConfig(default_density=1000.0)
    can = build_object(ObjectSpec("cylinder", radius=0.03, height=0.1), config=cfg)
    assert can.mass == pytest.approx(1000.0 * can.visual.volume)
    assert can.mass == pytest.approx(1000.0 * np.pi * 0.03**2 * 0.1, rel=0.02)


def test_yaw_symmetry_of_the_presets_and_of_square_and_round_variants(models):
    """How often a standing object looks the same in one turn about its z (0: at every angle)."""
    got = {name: yaw_symmetry(models[name]) for name in NOMINAL}
    assert got == {
        "cracker_box": 2,
        "sugar_box": 2,
        "mustard_bottle": 2,
        "tomato_soup_can": 0,
        "pitcher": 1,
        "gelatin_box": 2,
        "potted_meat_can": 2,
        "bleach_bottle": 2,
        "mug": 1,
        "duplo_2x2": 4,
        "duplo_2x4": 2,
    }
    square_box = build_object(ObjectSpec("box", size=(0.05, 0.05, 0.1)))
    round_bottle = build_object(ObjectSpec("bottle", size=(0.06, 0.06), height=0.2))
    brick = build_object(ObjectSpec("brick", size=(0.032, 0.032, 0.0192)))
    assert [yaw_symmetry(m) for m in (square_box, round_bottle, brick)] == [4, 0, 4]


def test_custom_primitives():
    bottle = build_object(ObjectSpec("bottle", radius=0.03, height=0.2))
    assert np.allclose(bottle.extent, [0.06, 0.06, 0.2], atol=MM)
    b3 = build_object(spec_from_dict({"shape": "bottle", "size": [0.08, 0.05, 0.2]}))
    assert np.allclose(b3.extent, [0.08, 0.05, 0.2], atol=MM)
    brick = build_object(ObjectSpec("brick", size=(0.05, 0.03, 0.02)))
    assert np.allclose(brick.extent, [0.05, 0.03, 0.02 + 0.0045], atol=1e-6)
    assert len(brick.collision) == 1 + 3 * 2  # body + derived 3x2 studs
    duplo = build_object(ObjectSpec("brick", studs=(3, 1)))
    assert np.allclose(duplo.extent, [0.048, 0.016, 0.0237], atol=1e-6)
    mug = build_object(ObjectSpec("mug", radius=0.05, height=0.12))
    assert mug.extent[1] == pytest.approx(0.1, abs=MM)
    assert mug.extent[0] > 0.1 + 0.02


def test_cache_returns_independent_copies():
    spec = preset("mug")
    a = build_object(spec)
    a.visual.apply_translation([1.0, 0.0, 0.0])
    a.collision[0].apply_translation([1.0, 0.0, 0.0])
    b = build_object(spec)
    assert abs(b.visual.bounds[0][2]) < 1e-9
    assert b.visual.bounds[1][0] < 0.2
    assert b.collision[0].bounds[1][0] < 0.2


def test_building_all_presets_is_fast():
    cfg = LibraryConfig(default_density=401.0)  # a config nobody used: no cache hits
    t = time.perf_counter()
    for spec in PRESETS.values():
        build_object(spec, config=cfg)
    assert time.perf_counter() - t < 3.0


# ------------------------------------------------------------------------------------------
# Mesh files
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("ext", ["stl", "obj", "ply"])
def test_mesh_file_frame_and_scale(tmp_path: Path, ext: str):
    src = trimesh.creation.capsule(height=0.1, radius=0.02)  # centred, z from -0.07 to 0.07
    src.apply_translation([0.3, -0.2, 0.5])
    (tmp_path / "sub").mkdir()
    src.export(tmp_path / "sub" / f"cap.{ext}")
    spec = ObjectSpec("mesh", path=f"sub/cap.{ext}", scale=(2.0, 2.0, 1.0))
    m = build_object(spec, base_dir=tmp_path)
    lo, hi = m.visual.bounds
    assert np.allclose(lo, [-0.04, -0.04, 0.0], atol=1e-4)
    assert np.allclose(hi, [0.04, 0.04, 0.14], atol=1e-4)
    assert m.visual.is_watertight
    assert len(m.collision) == 1 and m.collision[0].is_convex
    pts, _ = trimesh.sample.sample_surface(m.visual, 500, seed=1)
    assert _max_plane_distance(m.collision[0], pts).max() < 1e-6
    assert m.name == "mesh"


def test_mesh_file_two_bodies_two_pieces(tmp_path: Path):
    a = trimesh.creation.box(extents=[0.05, 0.05, 0.05])
    b = trimesh.creation.box(extents=[0.05, 0.05, 0.05])
    b.apply_translation([0.1, 0.0, 0.0])
    trimesh.util.concatenate([a, b]).export(tmp_path / "two.stl")
    m = build_object(spec_from_dict({"shape": "mesh", "path": "two.stl", "scale": 0.5}), tmp_path)
    assert len(m.collision) == 2
    assert np.allclose(m.extent, [0.075, 0.025, 0.025], atol=1e-6)
    # An absolute path ignores base_dir.
    m2 = build_object(ObjectSpec("mesh", path=str(tmp_path / "two.stl")), Path("/nonexistent"))
    assert np.allclose(m2.extent, [0.15, 0.05, 0.05], atol=1e-6)


def test_mesh_file_errors(tmp_path: Path):
    with pytest.raises(InputError) as e:
        build_object(ObjectSpec("mesh", path="missing.stl"), tmp_path)
    assert e.value.field == "path" and "does not exist" in e.value.message
    (tmp_path / "junk.stl").write_bytes(b"\x00\x01garbage, not a mesh")
    with pytest.raises(InputError) as e:
        build_object(ObjectSpec("mesh", path="junk.stl"), tmp_path)
    assert e.value.field == "path"
    (tmp_path / "empty.obj").write_text("# nothing here\n")
    with pytest.raises(InputError) as e:
        build_object(ObjectSpec("mesh", path="empty.obj"), tmp_path)
    assert e.value.field == "path"
    # An open surface (a sphere with its top cut off) cannot be a solid object.
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.05)
    keep = ball.triangles_center[:, 2] < 0.02
    bowl = trimesh.Trimesh(ball.vertices, ball.faces[keep], process=False)
    bowl.export(tmp_path / "open.stl")
    with pytest.raises(InputError) as e:
        build_object(ObjectSpec("mesh", path="open.stl"), tmp_path)
    assert e.value.field == "path" and "closed" in e.value.message


# ------------------------------------------------------------------------------------------
# Specs and scene-file entries
# ------------------------------------------------------------------------------------------


def test_spec_from_dict_scene_forms():
    s = spec_from_dict({"id": "can1", "shape": "cylinder", "radius": 0.033, "height": 0.101,
                        "pose": [0.55, 0.25, 0.0]})  # fmt: skip
    assert s == ObjectSpec("cylinder", radius=0.033, height=0.101)
    s = spec_from_dict({"id": "box1", "shape": "box", "size": [0.16, 0.06, 0.21]})
    assert s.size == (0.16, 0.06, 0.21)
    assert spec_from_dict({"shape": "brick", "studs": [2, 4]}).studs == (2, 4)
    assert spec_from_dict({"preset": "mug", "id": "m"}) == preset("mug")
    bigger = spec_from_dict({"preset": "mug", "radius": 0.05})
    assert bigger.radius == 0.05 and bigger.height == preset("mug").height
    round_mustard = spec_from_dict({"preset": "mustard_bottle", "radius": 0.03})
    assert round_mustard.size is None and round_mustard.radius == 0.03
    taller = spec_from_dict({"preset": "bleach_bottle", "size": [0.1, 0.06, 0.3]})
    assert taller.size == (0.1, 0.06) and taller.height == 0.3 and taller.mass == 1.131
    assert spec_from_dict({"shape": "mesh", "path": "a.obj", "scale": 2}).scale == (2.0, 2.0, 2.0)
    assert hash(s) == hash(spec_from_dict({"shape": "box", "size": (0.16, 0.06, 0.21)}))


@pytest.mark.parametrize(
    ("entry", "field"),
    [
        ({"shape": "cylinder", "radius": -0.01, "height": 0.1}, "objects[2].radius"),
        ({"shape": "cylinder", "radius": 0.0, "height": 0.1}, "objects[2].radius"),
        ({"shape": "cylinder", "radius": "big", "height": 0.1}, "objects[2].radius"),
        ({"shape": "cylinder", "radius": True, "height": 0.1}, "objects[2].radius"),
        ({"shape": "cylinder", "radius": 33.0, "height": 0.1}, "objects[2].radius"),
        ({"shape": "cylinder", "radius": float("nan"), "height": 0.1}, "objects[2].radius"),
        ({"shape": "cylinder", "radius": 0.03}, "objects[2].height"),
        (
            {"shape": "cylinder", "radius": 0.03, "height": 0.1, "size": [1, 1, 1]},
            "objects[2].size",
        ),
        ({"shape": "box", "size": [0.1, 0.1]}, "objects[2].size"),
        ({"shape": "box", "size": [0.1, -0.1, 0.1]}, "objects[2].size"),
        ({"shape": "box", "size": "0.1 0.1 0.1"}, "objects[2].size"),
        ({"shape": "box"}, "objects[2].size"),
        ({"shape": "sphere", "radius": 0.1}, "objects[2].shape"),
        ({"shape": 3}, "objects[2].shape"),
        ({"radius": 0.1}, "objects[2].shape"),
        ({"shape": "box", "size": [0.1, 0.1, 0.1], "colour": "red"}, "objects[2].colour"),
        ({"shape": "bottle", "height": 0.2}, "objects[2].radius"),
        (
            {"shape": "bottle", "radius": 0.03, "size": [0.1, 0.05], "height": 0.2},
            "objects[2].radius",
        ),
        ({"shape": "bottle", "size": [0.1, 0.05, 0.2], "height": 0.3}, "objects[2].height"),
        ({"shape": "brick"}, "objects[2].studs"),
        ({"shape": "brick", "studs": [2, 0]}, "objects[2].studs"),
        ({"shape": "brick", "studs": [2, 2.5]}, "objects[2].studs"),
        ({"shape": "brick", "studs": [2, 2, 2]}, "objects[2].studs"),
        ({"shape": "mesh"}, "objects[2].path"),
        ({"shape": "mesh", "path": ""}, "objects[2].path"),
        ({"shape": "mesh", "path": "a.stl", "scale": 0}, "objects[2].scale"),
        ({"shape": "mesh", "path": "a.stl", "scale": [1, 2]}, "objects[2].scale"),
        ({"shape": "mug", "radius": 0.04, "height": 0.08, "mass": -1}, "objects[2].mass"),
        ({"preset": "nonesuch"}, "objects[2].preset"),
        ({"preset": "mug", "shape": "box"}, "objects[2].shape"),
        ({"preset": "mug", "radius": -1}, "objects[2].radius"),
    ],
)
def test_spec_from_dict_errors_name_the_field(entry, field):
    with pytest.raises(InputError) as e:
        spec_from_dict(entry, field_prefix="objects[2]")
    assert e.value.field == field
    assert str(e.value).startswith(field + ":")


def test_error_messages_are_actionable():
    with pytest.raises(InputError) as e:
        preset("coffee_can")
    assert e.value.field == "preset"
    assert "coffee_can" in e.value.message and "cracker_box" in e.value.message
    with pytest.raises(InputError) as e:
        spec_from_dict({"shape": "box", "size": [160, 60, 210]})
    assert e.value.field == "size" and "millimetres" in e.value.message
    with pytest.raises(InputError) as e:
        spec_from_dict(["box"], field_prefix="objects[0]")
    assert e.value.field == "objects[0]"
    with pytest.raises(InputError) as e:
        ObjectSpec("box", size=(0.1, 0.1, 0.1), radius=0.1)
    assert e.value.field == "radius" and "not used by shape 'box'" in e.value.message


def _volume(model) -> float:
    return float(model.visual.volume)


@pytest.mark.parametrize("name", ["gelatin_box", "mustard_bottle", "mug", "duplo_2x4", "pitcher"])
def test_vary_size_scales_each_dimension_within_the_fraction_and_the_mass_with_the_volume(name):
    spec = PRESETS[name]
    base = build_object(spec)
    lo_ext, hi_ext = np.inf, 0.0
    for seed in range(6):
        varied = vary_size(spec, np.random.default_rng(seed), 0.2)
        assert varied.name == spec.name and varied.shape == spec.shape
        model = build_object(varied)
        ratio = model.visual.extents / base.visual.extents
        # every extent within the fraction (a handle's reach follows the body it hangs on)
        assert np.all(ratio > 0.8 - 1e-6) and np.all(ratio < 1.2 + 1e-6), ratio
        lo_ext, hi_ext = min(lo_ext, ratio.min()), max(hi_ext, ratio.max())
        # the preset's mass scales with the volume: the density is kept
        assert varied.mass == pytest.approx(spec.mass * _volume(model) / _volume(base), rel=0.05)
    assert lo_ext < 0.95 and hi_ext > 1.05  # the sizes do vary
    # the same draw gives the same object; another draw another one
    a = vary_size(spec, np.random.default_rng(1), 0.2)
    assert a == vary_size(spec, np.random.default_rng(1), 0.2)
    assert a != vary_size(spec, np.random.default_rng(2), 0.2)


def test_vary_size_zero_is_the_preset_and_draws_nothing_and_the_fraction_is_bounded():
    rng = np.random.default_rng(0)
    state = rng.bit_generator.state
    assert vary_size(PRESETS["mug"], rng, 0.0) is PRESETS["mug"]
    assert rng.bit_generator.state == state
    for bad in (-0.1, 0.31, 1.0):
        with pytest.raises(InputError, match="fraction"):
            vary_size(PRESETS["mug"], rng, bad)


def test_random_shapes_are_boxes_and_cylinders_of_every_size_in_their_ranges():
    r = RandomShapes()
    rng = np.random.default_rng(0)
    boxes = [random_shape("random_box", rng) for _ in range(40)]
    cans = [random_shape("random_cylinder", rng) for _ in range(40)]
    assert {b.shape for b in boxes} == {"box"} and {c.shape for c in cans} == {"cylinder"}
    assert {b.name for b in boxes} == {"random_box"} and {c.name for c in cans} == {
        "random_cylinder"
    }
    size = np.array([b.size for b in boxes])
    assert np.all((size[:, :2] >= r.box_side_m[0]) & (size[:, :2] <= r.box_side_m[1]))
    assert np.all((size[:, 2] >= r.box_height_m[0]) & (size[:, 2] <= r.box_height_m[1]))
    radius = np.array([c.radius for c in cans])
    assert np.all((radius >= r.cylinder_radius_m[0]) & (radius <= r.cylinder_radius_m[1]))
    # they do span the ranges: footprints narrower than a duplo brick and wider than the hand
    assert size[:, :2].min() < 0.03 and size[:, :2].max() > 0.11
    assert radius.min() < 0.025 and radius.max() > 0.055
    # the mass is the drawn density times the built solid's volume (the 32-gon a little less)
    for spec in boxes[:3] + cans[:3]:
        density = spec.mass / _volume(build_object(spec))
        assert r.density_kg_m3[0] * 0.98 <= density <= r.density_kg_m3[1] * 1.02
    # the same draw gives the same object
    assert random_shape("random_box", np.random.default_rng(3)) == random_shape(
        "random_box", np.random.default_rng(3)
    )
    with pytest.raises(InputError) as e:
        random_shape("random_mug", rng)
    assert e.value.field == "name" and "random_box" in e.value.message
    with pytest.raises(InputError) as e:
        RandomShapes(box_side_m=(0.1, 0.05))
    assert e.value.field == "box_side_m"
