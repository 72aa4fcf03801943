"""Tests of app.planning.sdf against analytic shapes on a table."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from app.errors import InputError
from app.planning.costs import transform_points
from app.planning.sdf import SceneSDF, SDFConfig

VS = 0.01
# A small workspace keeps every build fast.
CFG = SDFConfig(voxel_size=VS, xy_min=(0.3, -0.3), xy_max=(0.9, 0.4), z_above_table=0.4)
CAMERA = np.array([1.3, 0.0, 0.75])


def box_surface(center, size, n=25) -> np.ndarray:
    """Points ``(6 n^2, 3)`` on the faces of an axis-aligned box."""
    g = np.linspace(-0.5, 0.5, n)
    A, B = np.meshgrid(g, g)
    faces = []
    for ax in range(3):
        a, b = [i for i in range(3) if i != ax]
        for s in (-0.5, 0.5):
            P = np.zeros((A.size, 3))
            P[:, ax], P[:, a], P[:, b] = s, A.ravel(), B.ravel()
            faces.append(P)
    return np.concatenate(faces) * np.asarray(size) + np.asarray(center)


def box_sdf(p: np.ndarray, center, size) -> np.ndarray:
    q = np.abs(p - np.asarray(center)) - 0.5 * np.asarray(size)
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    inside = np.minimum(q.max(axis=-1), 0.0)
    return outside + inside


def sphere_surface(center, r, n=4000) -> np.ndarray:
    rng = np.random.default_rng(0)
    v = rng.normal(size=(n, 3))
    return np.asarray(center) + r * v / np.linalg.norm(v, axis=1, keepdims=True)


BOX_C, BOX_S = (0.6, 0.0, 0.1), (0.1, 0.12, 0.2)  # resting on the table at z = 0


@pytest.fixture(scope="module")
def box_scene() -> SceneSDF:
    return SceneSDF.build(box_surface(BOX_C, BOX_S), 0.0, config=CFG)


def test_box_sign_and_distance(box_scene: SceneSDF) -> None:
    rng = np.random.default_rng(1)
    p = rng.uniform([0.35, -0.25, 0.005], [0.85, 0.25, 0.35], size=(400, 3))
    truth = np.minimum(box_sdf(p, BOX_C, BOX_S), p[:, 2])  # box united with the table
    got = box_scene.query(torch.from_numpy(p)).numpy()
    # Compare where the truncated field is meaningful.
    m = (truth < CFG.truncation_outside - VS) & (truth > -CFG.truncation_inside + VS)
    assert m.sum() > 100
    assert np.max(np.abs(got[m] - truth[m])) <= 1.2 * VS
    # Clear signs away from the surface.
    assert np.all(got[truth > 1.5 * VS] > 0.0)
    assert np.all(got[truth < -1.5 * VS] < 0.0)
    centre = box_scene.query(torch.tensor([BOX_C], dtype=torch.float64)).item()
    assert centre < -0.04


@pytest.mark.parametrize(
    ("point", "normal"),
    [
        ((0.7, 0.0, 0.1), (1.0, 0.0, 0.0)),
        ((0.6, -0.12, 0.1), (0.0, -1.0, 0.0)),
        ((0.6, 0.0, 0.26), (0.0, 0.0, 1.0)),
        ((0.45, 0.15, 0.06), (0.0, 0.0, 1.0)),  # far from the box: the table is nearest
        ((0.6, 0.0, 0.17), (0.0, 0.0, 1.0)),  # inside, nearest to the top face
    ],
)
def test_box_gradient_points_outward(box_scene: SceneSDF, point, normal) -> None:
    p = torch.tensor([point], dtype=torch.float64, requires_grad=True)
    box_scene.query(p).sum().backward()
    g = p.grad[0].numpy()
    assert abs(np.linalg.norm(g) - 1.0) < 0.15
    assert np.dot(g / np.linalg.norm(g), normal) > 0.95


def test_sphere_distance_and_radial_gradient() -> None:
    c, r = np.array([0.6, 0.05, 0.15]), 0.06
    sdf = SceneSDF.build(sphere_surface(c, r), 0.0, config=CFG)
    # Directions in the upper hemisphere (the columns fill below the sphere).
    for d in ([0, 0, 1], [1, 0, 1], [0, -1, 1], [-1, 1, 1.5]):
        d = np.asarray(d, float) / np.linalg.norm(d)
        for dist in (0.02, 0.05):
            p = torch.from_numpy(c + (r + dist) * d[None]).requires_grad_(True)
            v = sdf.query(p)
            v.sum().backward()
            assert abs(v.item() - dist) <= VS
            g = p.grad[0].numpy()
            assert abs(np.linalg.norm(g) - 1.0) < 0.2
            assert np.dot(g / np.linalg.norm(g), d) > 0.9


def test_occluded_space_behind_object_is_occupied() -> None:
    # Only the faces a camera at +x (high up) sees: the top and the +x side.
    pts = box_surface(BOX_C, BOX_S)
    lo = np.asarray(BOX_C) - 0.5 * np.asarray(BOX_S)
    hi = np.asarray(BOX_C) + 0.5 * np.asarray(BOX_S)
    seen = (np.abs(pts[:, 2] - hi[2]) < 1e-9) | (np.abs(pts[:, 0] - hi[0]) < 1e-9)
    visible = pts[seen]
    with_cam = SceneSDF.build(visible, 0.0, camera_origin=CAMERA, config=CFG)
    no_cam = SceneSDF.build(
        visible, 0.0, config=SDFConfig(**{**CFG.__dict__, "fill_columns": False})
    )
    # Behind the box's back face (x < lo[0]) near the table: hidden from the camera.
    behind = torch.tensor(
        [[lo[0] - 0.03, 0.0, 0.03], [lo[0] - 0.05, 0.02, 0.02], [0.6, 0.0, 0.1]],
        dtype=torch.float64,
    )
    assert torch.all(with_cam.query(behind) < 0.0)
    assert torch.all(no_cam.query(behind) > 0.0)  # the hollow view alone leaves it free
    # In front of the box (camera side) stays free.
    front = torch.tensor([[hi[0] + 0.05, 0.0, 0.05]], dtype=torch.float64)
    assert with_cam.query(front).item() > 0.03


def test_table_and_below_and_outside_grid() -> None:
    sdf = SceneSDF.build(np.zeros((0, 3)), 0.2, config=CFG)
    p = torch.tensor(
        [[0.6, 0.0, 0.25], [0.6, 0.0, 0.17], [0.6, 0.0, -0.5], [3.0, 2.0, 0.24], [0.6, 0.0, 0.201]],
        dtype=torch.float64,
        requires_grad=True,
    )
    v = sdf.query(p)
    np.testing.assert_allclose(v.detach().numpy()[[0, 1, 2, 4]], [0.05, -0.03, -0.7, 0.001])
    assert 0.0 < v[3].item() <= 0.04 + 1e-9
    v.sum().backward()
    assert torch.all(torch.isfinite(p.grad))
    np.testing.assert_allclose(p.grad[2].numpy(), [0.0, 0.0, 1.0])


def test_outside_grid_adds_distance_to_box(box_scene: SceneSDF) -> None:
    # Beyond the grid's x max (0.9) at a height the table plane does not win.
    hi_x = box_scene.origin[0] + (box_scene.shape[0] - 1) * VS
    edge = torch.tensor([[hi_x, 0.0, 0.3]], dtype=torch.float64)
    out = torch.tensor([[hi_x + 0.02, 0.0, 0.3]], dtype=torch.float64, requires_grad=True)
    v_edge, v_out = box_scene.query(edge).item(), box_scene.query(out)
    assert v_out.item() == pytest.approx(v_edge + 0.02)
    v_out.sum().backward()
    assert out.grad[0, 0].item() == pytest.approx(1.0)


def _fd_gradient(sdf: SceneSDF, p: np.ndarray, include_table: bool = True) -> np.ndarray:
    """Central differences of ``sdf.query`` at points ``p (..., 3)``, per axis."""
    eps = 1e-6
    fd = np.zeros_like(p)
    for a in range(3):
        dp = np.zeros(3)
        dp[a] = eps
        fp = sdf.query(torch.from_numpy(p + dp), include_table=include_table).numpy()
        fm = sdf.query(torch.from_numpy(p - dp), include_table=include_table).numpy()
        fd[..., a] = (fp - fm) / (2 * eps)
    return fd


def test_query_gradient_matches_finite_differences(box_scene: SceneSDF) -> None:
    rng = np.random.default_rng(2)
    p = rng.uniform([0.45, -0.15, 0.01], [0.75, 0.15, 0.25], size=(2, 20, 3))
    pt = torch.from_numpy(p).requires_grad_(True)
    v = box_scene.query(pt)
    assert v.shape == (2, 20)
    v.sum().backward()
    np.testing.assert_allclose(pt.grad.numpy(), _fd_gradient(box_scene, p), atol=1e-5)


def test_float32_points_keep_dtype(box_scene: SceneSDF) -> None:
    p = torch.tensor([[0.7, 0.0, 0.1]], dtype=torch.float32, requires_grad=True)
    v = box_scene.query(p)
    v.sum().backward()
    assert v.dtype == torch.float32 and p.grad.dtype == torch.float32


@pytest.mark.parametrize(
    "second",
    [
        ((0.6, 0.25, 0.05), (0.06, 0.06, 0.1)),  # apart from the box
        ((0.6, 0.11, 0.04), (0.05, 0.05, 0.08)),  # next to it: windows overlap its field
    ],
)
def test_add_object_equals_full_rebuild(second) -> None:
    base = SceneSDF.build(box_surface(BOX_C, BOX_S), 0.0, camera_origin=CAMERA, config=CFG)
    before = base.grid.clone()
    c2, s2 = second
    base.add_object(box_surface(c2, s2))
    ref = base.rebuilt()
    np.testing.assert_allclose(base.grid.numpy(), ref.grid.numpy(), atol=1e-12)
    assert not torch.equal(before, base.grid)
    # The new object is solid, and the field around it is the analytic one.
    assert base.query(torch.tensor([c2], dtype=torch.float64)).item() < 0.0
    p = np.asarray(c2) + np.array([[s2[0] / 2 + 0.04, 0.0, 0.0], [0.0, 0.0, s2[2] / 2 + 0.03]])
    if c2[1] > 0.2:
        np.testing.assert_allclose(
            base.query(torch.from_numpy(p)).numpy(), box_sdf(p, c2, s2), atol=VS
        )


def test_a_copy_is_independent_and_adds_objects_like_a_rebuild() -> None:
    base = SceneSDF.build(box_surface(BOX_C, BOX_S), 0.0, camera_origin=CAMERA, config=CFG)
    before = base.grid.clone()
    dup = base.copy()
    assert torch.equal(dup.grid, base.grid)
    assert torch.equal(dup.outside_distance, base.outside_distance)
    dup.add_object(box_surface((0.6, 0.25, 0.05), (0.06, 0.06, 0.1)))
    assert torch.equal(base.grid, before)  # the original is untouched
    ref = base.rebuilt()
    ref.add_object(box_surface((0.6, 0.25, 0.05), (0.06, 0.06, 0.1)))
    np.testing.assert_allclose(dup.grid.numpy(), ref.grid.numpy(), atol=1e-12)
    # The outside distance is the exact distance between voxel centres (0 where occupied).
    occ = dup.occupancy
    d = dup.outside_distance.numpy()
    assert np.all(d[occ] == 0.0) and np.all(d[~occ] >= VS - 1e-12)
    centres = dup.occupied_points()
    i, j, k = 20, 30, 12
    p = dup.origin + np.array([i, j, k]) * VS
    exact = np.min(np.linalg.norm(centres - p, axis=1))
    assert d[i, j, k] == pytest.approx(min(exact, CFG.truncation_outside), abs=1e-12)


def test_add_object_without_new_voxels_is_a_no_op(box_scene: SceneSDF) -> None:
    sdf = SceneSDF.build(box_surface(BOX_C, BOX_S), 0.0, config=CFG)
    before = sdf.grid.clone()
    sdf.add_object(box_surface(BOX_C, (0.05, 0.05, 0.1)))  # inside the (filled) box
    sdf.add_object(np.array([[5.0, 5.0, 0.1]]))  # outside the grid
    assert torch.equal(before, sdf.grid)


def test_occupied_points_include_shadows() -> None:
    pts = box_surface(BOX_C, BOX_S)
    sdf = SceneSDF.build(pts[pts[:, 2] > 0.199], 0.0, camera_origin=CAMERA, config=CFG)
    occ = sdf.occupied_points()
    assert occ.shape[1] == 3 and np.all(occ[:, 2] > 0.0)
    # The hidden box below its top face is there, and the shadow reaches beyond the back face.
    assert np.any(np.linalg.norm(occ - np.array([0.6, 0.0, 0.05]), axis=1) < VS)
    assert occ[:, 0].min() < 0.55 - 0.05


def test_bad_inputs() -> None:
    with pytest.raises(InputError) as e:
        SceneSDF.build(np.array([[0.5, 0.0, np.nan]]), 0.0, config=CFG)
    assert e.value.field == "Z_E"
    with pytest.raises(InputError):
        SceneSDF.build(np.zeros((4, 2)), 0.0, config=CFG)
    with pytest.raises(InputError) as e:
        SceneSDF.build(np.zeros((0, 3)), float("inf"), config=CFG)
    assert e.value.field == "table_height"
    with pytest.raises(InputError) as e:
        SceneSDF.build(box_surface(BOX_C, BOX_S), 0.0, camera_origin=[1.0, 0.0], config=CFG)
    assert e.value.field == "camera_origin"
    with pytest.raises(InputError) as e:
        SDFConfig(voxel_size=0.0)
    assert e.value.field == "sdf.voxel_size"
    sdf = SceneSDF.build(np.zeros((0, 3)), 0.0, config=CFG)
    with pytest.raises(InputError):
        sdf.query(torch.zeros(4, 2))


def test_environment_only_distance_ignores_the_table() -> None:
    """``include_table=False`` measures clearance to the objects alone (for placed objects)."""
    # A 10 cm cube of surface points standing on the table at x = 0.6.
    g = np.linspace(-0.05, 0.05, 21)
    X, Y, Z = np.meshgrid(g, g, np.linspace(0.0, 0.1, 21), indexing="ij")
    cube = np.stack([X.ravel() + 0.6, Y.ravel(), Z.ravel()], 1)
    sdf = SceneSDF.build(cube, table_height=0.0)
    # A point 1 cm above the table, 5 cm beside the cube.
    p = torch.tensor([[0.70, 0.0, 0.01], [0.60, 0.0, 0.20]], dtype=torch.float64)
    with_table = sdf.query(p)
    objects_only = sdf.query(p, include_table=False)
    assert with_table[0] == pytest.approx(0.01, abs=1e-9)  # the table is nearest
    assert objects_only[0] == pytest.approx(0.05, abs=0.012)  # the cube is 5 cm away
    assert objects_only[1] == pytest.approx(0.10, abs=0.012)  # 10 cm above the cube's top
    # Points inside the table are only negative when the table counts.
    below = torch.tensor([[1.0, 0.5, -0.02]], dtype=torch.float64)
    assert sdf.query(below).item() < 0 < sdf.query(below, include_table=False).item()


def test_a_batch_mixing_points_inside_and_outside_the_grid(box_scene: SceneSDF) -> None:
    """Outside points get the value at the grid's nearest point plus the distance to the grid
    (and its gradient), points inside are untouched, in the same query."""
    lo = box_scene.origin
    hi = lo + (np.array(box_scene.shape) - 1) * VS
    rng = np.random.default_rng(5)
    inside = rng.uniform(lo + 0.02, hi - 0.02, size=(30, 3))
    outside = rng.uniform(lo - 0.1, hi + 0.1, size=(30, 3))
    outside[:, 0] = np.where(rng.random(30) < 0.5, lo[0] - 0.05, hi[0] + 0.05)
    p = np.vstack([inside, outside])
    pt = torch.from_numpy(p).requires_grad_(True)
    v = box_scene.query(pt, include_table=False)
    nearest = np.clip(p, lo, hi)
    expect = box_scene.query(torch.from_numpy(nearest), include_table=False).numpy()
    expect = expect + np.linalg.norm(p - nearest, axis=1)
    np.testing.assert_allclose(v.detach().numpy(), expect, atol=1e-12)
    v.sum().backward()
    fd = _fd_gradient(box_scene, p, include_table=False)
    np.testing.assert_allclose(pt.grad.numpy(), fd, atol=1e-5)


@pytest.mark.parametrize("reach", [3, 14])
def test_truncated_distance_equals_scipys_exact_transform_within_its_reach(reach) -> None:
    from scipy import ndimage

    from app.planning.sdf import _squared_distance

    rng = np.random.default_rng(reach)
    mask = rng.random((37, 29, 23)) < 0.004
    mask[16:] = False  # the far end stays beyond the reach of 14 voxels
    mask[5:12, 20:26, 3:9] = True  # a solid block among the scattered voxels
    ref = ndimage.distance_transform_edt(~mask)
    full = np.sqrt(_squared_distance(mask, reach), dtype=np.float64)
    near = ref <= reach
    assert near.any() and (~near).any()
    np.testing.assert_array_equal(full[near], ref[near])
    assert np.all(full[~near] > reach)
    # A box of the grid: the same values as the box of the whole transform (edges included).
    box = (slice(0, 30), slice(4, 29), slice(7, 20))
    part = np.sqrt(_squared_distance(mask, reach, box), dtype=np.float64)
    assert part.shape == (30, 25, 13)
    np.testing.assert_array_equal(part[near[box]], ref[box][near[box]])
    assert np.all(part[~near[box]] > reach)
    # Nothing set: everything beyond the reach.
    assert np.all(_squared_distance(np.zeros((4, 5, 6), bool), reach) > reach**2)


def _rigid(n: int, g: torch.Generator) -> torch.Tensor:
    """``(n, 4, 4)`` random rigid transforms (rotations from QR, translations near the box)."""
    q, r = torch.linalg.qr(torch.randn(n, 3, 3, generator=g, dtype=torch.float64))
    q = q * torch.sign(torch.diagonal(r, dim1=1, dim2=2))[:, None, :]
    q = q * torch.sign(torch.linalg.det(q))[:, None, None]
    T = torch.eye(4, dtype=torch.float64).repeat(n, 1, 1)
    T[:, :3, :3] = q
    T[:, :3, 3] = torch.tensor([0.5, 0.0, 0.1]) + 0.1 * torch.randn(n, 3, generator=g)
    return T


def test_moved_points_distances_and_their_sparse_gradient_equal_query(box_scene) -> None:
    """``query_transformed`` of ``(T, local)`` pairs (local points shared ``(P, 3)`` or per row
    ``(B, P, 3)``; ``T`` None: world points) gives :meth:`query` of the moved points, and its
    backward (only through the points with a non-zero incoming gradient) the same gradient as
    autograd through the moved points, also when most incoming gradients are zero and for
    points outside the grid."""
    g = torch.Generator().manual_seed(0)
    T = _rigid(5, g).requires_grad_(True)
    shared = 0.2 * torch.randn(40, 3, generator=g, dtype=torch.float64)
    shared[0] = torch.tensor([3.0, 0.0, 0.0])  # moved far outside the grid
    per_row = (0.2 * torch.randn(5, 30, 3, generator=g, dtype=torch.float64)).requires_grad_(True)
    world = (torch.tensor([0.5, 0.0, 0.1]) + 0.15 * torch.randn(5, 20, 3, generator=g)).to(
        torch.float64
    )
    world.requires_grad_(True)
    a, b, w = box_scene.query_transformed((T, shared), (T, per_row), (None, world))

    ra = box_scene.query(transform_points(T, shared), include_table=False)
    rb = box_scene.query(transform_points(T, per_row), include_table=False)
    rw = box_scene.query(world, include_table=False)
    assert torch.equal(a, ra) and torch.equal(b, rb) and torch.equal(w, rw)
    keep = torch.rand(5, 40, generator=g) < 0.2  # most incoming gradients zero
    wa = torch.randn(5, 40, generator=g, dtype=torch.float64) * keep
    wa[:, 0] = 1.0  # the point outside the grid counts
    wb = torch.randn(5, 30, generator=g, dtype=torch.float64)
    ww = torch.randn(5, 20, generator=g, dtype=torch.float64)
    got = torch.autograd.grad((a * wa).sum() + (b * wb).sum() + (w * ww).sum(), [T, per_row, world])
    ref = torch.autograd.grad(
        (ra * wa).sum() + (rb * wb).sum() + (rw * ww).sum(), [T, per_row, world]
    )
    for x, y in zip(got, ref, strict=True):
        assert float(y.abs().max()) > 0.1
        assert torch.allclose(x, y, rtol=1e-12, atol=1e-12)
    # No incoming gradient at all: zero gradients.
    (c,) = box_scene.query_transformed((T, shared))
    (gT,) = torch.autograd.grad((c * 0.0).sum(), [T])
    assert torch.all(gT == 0)
