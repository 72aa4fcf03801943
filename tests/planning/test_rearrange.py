"""The rearrangement core: task validation, order, the scene after each task (incremental SDF),
and a planned sequence on a shipped scene."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from app.errors import InputError
from app.planning.arm import with_unseen_side
from app.planning.rearrange import (
    OrderError,
    PickIndex,
    PickPoint,
    RearrangeScene,
    SequencePlan,
    SequenceStarted,
    TaskPlanned,
    parse_sequence,
    plan_sequence,
    resolve_tasks,
    task_dependencies,
    task_order,
)
from app.planning.sdf import SceneSDF, SDFConfig
from app.types import PlaceRegion, se2_to_matrix

VS = 0.01
CFG = SDFConfig(voxel_size=VS, xy_min=(0.3, -0.4), xy_max=(0.9, 0.4), z_above_table=0.3)
CAMERA = np.array([1.3, 0.0, 0.75])
REGION = PlaceRegion((0.35, -0.35), (0.85, 0.35))


def visible_box(center, size, n=14) -> np.ndarray:
    """The faces of an axis-aligned box that the camera at ``CAMERA`` sees (top, +x, and the
    side facing it in y): what a depth capture observes."""
    c, s = np.asarray(center, float), np.asarray(size, float)
    g = np.linspace(-0.5, 0.5, n)
    A, B = np.meshgrid(g, g)
    faces = []
    for ax, sign in ((2, 0.5), (0, 0.5), (1, 0.5 if CAMERA[1] > c[1] else -0.5)):
        a, b = [i for i in range(3) if i != ax]
        P = np.zeros((A.size, 3))
        P[:, ax], P[:, a], P[:, b] = sign, A.ravel(), B.ravel()
        faces.append(P)
    return np.concatenate(faces) * s + c


BOXES = [
    ((0.55, -0.15, 0.05), (0.06, 0.06, 0.10)),  # object 0
    ((0.55, 0.15, 0.04), (0.05, 0.08, 0.08)),  # object 1
    ((0.70, 0.0, 0.03), (0.06, 0.06, 0.06)),  # object 2
]


@pytest.fixture(scope="module")
def scene() -> RearrangeScene:
    clouds = [visible_box(c, s) for c, s in BOXES]
    return RearrangeScene(clouds, np.zeros((0, 3)), 0.0, REGION, CAMERA, CFG)


def _move_to(scene: RearrangeScene, k: int, x: float, y: float, yaw: float = 0.0) -> np.ndarray:
    """The rigid motion taking object ``k``'s current centroid to ``(x, y)``, turned by yaw."""
    c = scene.objects[k].mean(axis=0)
    return se2_to_matrix(x, y, yaw) @ np.linalg.inv(se2_to_matrix(c[0], c[1], 0.0))


# --------------------------------------------------------------------------------------------
# Task file validation
# --------------------------------------------------------------------------------------------


def test_a_valid_task_document() -> None:
    seq = parse_sequence(
        {
            "order": "given",
            "tasks": [
                {"pick": {"index": 2}, "target": [0.5, 0.1, 0.0], "alpha": 10},
                {"pick": {"point": [0.6, 0.1, 0.05]}, "target": [0.6, -0.1, 1.57], "alpha": 1.5},
            ],
        }
    )
    assert seq.order == "given" and len(seq.tasks) == 2
    assert seq.tasks[0].pick == PickIndex(2) and seq.tasks[0].alpha == 10.0
    assert seq.tasks[1].pick == PickPoint((0.6, 0.1, 0.05)) and seq.tasks[1].target.yaw == 1.57
    assert parse_sequence(seq.to_dict()) == seq  # the document round-trips
    assert parse_sequence({"tasks": seq.to_dict()["tasks"]}).order == "auto"  # the default


GOOD = {"pick": {"index": 0}, "target": [0.5, 0.1, 0.0], "alpha": 10}


@pytest.mark.parametrize(
    ("doc", "field"),
    [
        ([GOOD], "tasks"),
        ({}, "tasks"),
        ({"tasks": []}, "tasks"),
        ({"tasks": [GOOD] * 9}, "tasks"),
        ({"tasks": [GOOD], "order": "fastest"}, "order"),
        ({"tasks": [GOOD], "extra": 1}, "extra"),
        ({"tasks": [GOOD, {**GOOD, "target": [0.5, 0.1]}]}, "tasks[1].target"),
        ({"tasks": [GOOD, {**GOOD, "target": [0.5, "a", 0.0]}]}, "tasks[1].target[1]"),
        ({"tasks": [GOOD, {**GOOD, "target": [0.5, float("nan"), 0.0]}]}, "tasks[1].target[1]"),
        ({"tasks": [{**GOOD, "alpha": 0}]}, "tasks[0].alpha"),
        ({"tasks": [{**GOOD, "alpha": True}]}, "tasks[0].alpha"),
        ({"tasks": [GOOD, GOOD, {"pick": {"index": 0}, "target": [0, 0, 0]}]}, "tasks[2].alpha"),
        ({"tasks": [{**GOOD, "pick": {"index": -1}}]}, "tasks[0].pick.index"),
        ({"tasks": [{**GOOD, "pick": {"index": 1.0}}]}, "tasks[0].pick.index"),
        ({"tasks": [{**GOOD, "pick": {"index": 1, "point": [0, 0, 0]}}]}, "tasks[0].pick"),
        ({"tasks": [{**GOOD, "pick": {"mask": "m.png"}}]}, "tasks[0].pick"),
        ({"tasks": [{**GOOD, "pick": {"point": [0, 0]}}]}, "tasks[0].pick.point"),
        ({"tasks": [GOOD, {**GOOD, "speed": 2}]}, "tasks[1]"),
        ({"tasks": [GOOD, "move it"]}, "tasks[1]"),
    ],
)
def test_invalid_task_documents_name_the_task_and_field(doc, field) -> None:
    with pytest.raises(InputError) as exc:
        parse_sequence(doc)
    assert exc.value.field == field, str(exc.value)
    assert "\n" not in str(exc.value)


def test_tasks_are_checked_against_the_scene(scene: RearrangeScene) -> None:
    def resolve(*tasks):
        return resolve_tasks(parse_sequence({"tasks": list(tasks)}), scene)

    ok = resolve(GOOD, {**GOOD, "pick": {"point": [0.70, 0.01, 0.06]}})
    assert [t.pick for t in ok] == [0, 2]  # the point is on object 2
    with pytest.raises(InputError) as exc:
        resolve(GOOD, {**GOOD, "pick": {"index": 3}})
    assert exc.value.field == "tasks[1].pick.index"
    with pytest.raises(InputError) as exc:
        resolve({**GOOD, "pick": {"point": [0.4, 0.3, 0.05]}})
    assert exc.value.field == "tasks[0].pick.point"
    with pytest.raises(InputError) as exc:
        resolve(GOOD, GOOD, {**GOOD, "target": [1.2, 0.0, 0.0]})
    assert exc.value.field == "tasks[2].target" and "place region" in str(exc.value)


# --------------------------------------------------------------------------------------------
# Order
# --------------------------------------------------------------------------------------------


def _tasks(scene, *pairs):
    """Tasks ``(pick, (x, y))`` in list order."""
    doc = {
        "tasks": [{"pick": {"index": k}, "target": [x, y, 0.0], "alpha": 10} for k, (x, y) in pairs]
    }
    return resolve_tasks(parse_sequence(doc), scene)


def test_a_target_occupied_by_a_later_task_s_object_reorders(scene: RearrangeScene) -> None:
    # Task 0 puts object 2 where object 1 stands; task 1 moves object 1 away first.
    tasks = _tasks(scene, (2, (0.55, 0.15)), (1, (0.45, 0.25)))
    deps = task_dependencies(tasks, scene)
    assert [(d.before, d.after, d.obj) for d in deps] == [(1, 0, 1)]
    assert task_order(tasks, deps) == (1, 0)
    # Free targets keep the list order.
    free = _tasks(scene, (2, (0.45, 0.25)), (1, (0.75, -0.25)))
    assert task_dependencies(free, scene) == () and task_order(free, ()) == (0, 1)
    # Two tasks moving the same object keep their list order, whatever else is free.
    same = _tasks(scene, (0, (0.45, 0.25)), (0, (0.75, -0.25)))
    assert task_order(same, task_dependencies(same, scene)) == (0, 1)


def test_a_cycle_of_targets_is_an_error_naming_the_tasks(scene: RearrangeScene) -> None:
    swap = _tasks(scene, (0, (0.55, 0.15)), (1, (0.55, -0.15)))  # 0 and 1 trade places
    deps = task_dependencies(swap, scene)
    with pytest.raises(OrderError) as exc:
        task_order(swap, deps)
    msg = str(exc.value)
    assert "tasks 0, 1" in msg and "object 1, which task 1 moves" in msg
    assert "object 0, which task 0 moves" in msg and "\n" not in msg


# --------------------------------------------------------------------------------------------
# The scene after each task
# --------------------------------------------------------------------------------------------


def test_the_first_environment_is_the_single_plan_s(scene: RearrangeScene) -> None:
    # Nothing moved: the environment of a pick is the SDF a single plan builds from Z_E.
    for k in range(3):
        others = np.concatenate([c for i, c in enumerate(scene.captured) if i != k])
        ref = SceneSDF.build(others, 0.0, CAMERA, CFG)
        env = scene.environment(k)
        np.testing.assert_allclose(env.grid.numpy(), ref.grid.numpy(), atol=VS + 1e-9)
        assert np.mean(env.occupancy != ref.occupancy) < 1e-3
    assert scene.update_ms["remove"] < 1000.0


def test_incremental_remove_and_add_equals_a_rebuild_from_the_moved_clouds(scene) -> None:
    s1 = scene.carried(0, _move_to(scene, 0, 0.45, 0.25, 0.7))
    assert set(s1.update_ms) == {"remove", "add"}
    np.testing.assert_allclose(s1.sdf.grid.numpy(), s1.rebuilt_sdf().grid.numpy(), atol=VS)
    # The same object again, then another one into the spot object 0 left.
    s2 = s1.carried(0, _move_to(s1, 0, 0.75, -0.25))
    s3 = s2.carried(2, _move_to(s2, 2, 0.55, -0.15))
    for s in (s2, s3):
        ref = s.rebuilt_sdf()
        np.testing.assert_allclose(s.sdf.grid.numpy(), ref.grid.numpy(), atol=VS)
        assert np.array_equal(s.sdf.occupancy, ref.occupancy)
    # The input scene is unchanged (each carried scene is a new one).
    assert not scene.moved[0] and np.array_equal(scene.objects[0], scene.captured[0])
    assert s3.moved == (True, False, True)


def test_what_was_hidden_behind_a_moved_object_stays_unknown(scene: RearrangeScene) -> None:
    c, size = BOXES[0]
    moved = scene.carried(0, _move_to(scene, 0, 0.45, 0.25))
    q = lambda s, p: float(s.sdf.query(np.array([p]), include_table=False)[0])  # noqa: E731
    top = [c[0] + 0.01, c[1], 0.08]  # inside the box, under its visible top: free once moved
    # Behind the box (away from the camera), beyond its carried depth: never seen.
    behind = [c[0] - size[0] / 2 - 0.03, c[1] - 0.01, 0.02]
    assert q(scene, top) < 0.0 and q(scene, behind) < 0.0
    assert q(moved, top) > 0.0  # the box's own footprint is free
    assert q(moved, behind) < 0.0  # its shadow stays occupied (unknown)
    # The box is solid where it went, its hidden back included (carried with it).
    assert q(moved, [0.45, 0.25, 0.05]) < 0.0
    new = moved.objects[0]
    assert np.allclose(new.mean(axis=0)[:2], [0.45, 0.25], atol=1e-9)


def test_carrying_is_the_plan_s_rigid_motion(scene: RearrangeScene) -> None:
    T = _move_to(scene, 1, 0.45, -0.25, 1.2)
    moved = scene.carried(1, T)
    pts = scene.objects[1]
    np.testing.assert_allclose(moved.objects[1], pts @ T[:3, :3].T + T[:3, 3], atol=1e-12)
    np.testing.assert_allclose(moved.T_world_moved[1], T, atol=1e-12)
    with pytest.raises(InputError):
        scene.carried(1, np.eye(3))


def test_a_moved_object_s_unseen_side_is_carried_with_it(scene: RearrangeScene) -> None:
    # Turned half a turn, the box shows the camera the faces it hid: its unseen side must be
    # read along the rays it was seen along, not from the camera at its new pose.
    T = _move_to(scene, 1, 0.45, -0.25, np.pi)
    moved = scene.carried(1, T)
    assert scene.planning_scene(1).pick_camera_origin is None  # not moved: the camera's
    np.testing.assert_array_equal(scene.planning_scene(1).pick_camera, CAMERA)
    ps = moved.planning_scene(1)
    np.testing.assert_array_equal(ps.camera_origin, CAMERA)  # the SDF's shadows: the camera's
    cam = torch.as_tensor(CAMERA)
    seen = with_unseen_side(torch.as_tensor(scene.objects[1]), cam).numpy()
    carried = with_unseen_side(torch.as_tensor(ps.Z_O), torch.as_tensor(ps.pick_camera)).numpy()
    np.testing.assert_allclose(carried, seen @ T[:3, :3].T + T[:3, 3], atol=1e-9)
    # From the camera itself the extension would go the other way, out of the box's far side.
    naive = with_unseen_side(torch.as_tensor(ps.Z_O), cam).numpy()
    assert np.abs(naive - carried).max() > 0.005
    # An object not moved keeps the camera's rays.
    assert moved.planning_scene(0).pick_camera_origin is None


# --------------------------------------------------------------------------------------------
# A planned sequence on a shipped scene
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def clutter():
    from app.pipeline import load_planning_inputs, rearrange_scene

    inputs = load_planning_inputs("clutter-5-a")
    return inputs, rearrange_scene(inputs)


@pytest.fixture(scope="module")
def planner():
    from app.pipeline import load_grasp_model
    from app.planning.optim import ALConfig, LBFGSConfig
    from app.planning.planner import JointPlanner, PlannerConfig

    config = PlannerConfig(
        n_starts=8,
        n_grasp_samples=256,
        n_place_grasps=2,
        al=ALConfig(outer_iterations=3, inner=LBFGSConfig(max_iterations=6), mu_initial=1e3),
    )
    return JointPlanner(load_grasp_model(), config)


def test_a_second_target_held_by_the_first_object_is_planned_in_an_order_that_works(
    clutter, planner
) -> None:
    _, scene = clutter
    # clutter-5-a: object 0 is the potted meat can at (0.50, 0.15), object 4 the gelatin box.
    meat = scene.objects[0].mean(axis=0)
    assert np.allclose(meat[:2], [0.50, 0.15], atol=0.03)
    # Listed first: the gelatin box onto the meat can's spot; second: the meat can away.
    doc = {
        "tasks": [
            {"pick": {"index": 4}, "target": [float(meat[0]), float(meat[1]), 0.0], "alpha": 10},
            {"pick": {"point": meat.tolist()}, "target": [0.62, 0.26, 0.0], "alpha": 10},
        ]
    }
    seq = parse_sequence(doc)
    tasks = resolve_tasks(seq, scene)
    events = list(plan_sequence(planner, scene, tasks, seq.order))
    start, plan = events[0], events[-1]
    assert isinstance(start, SequenceStarted) and isinstance(plan, SequencePlan)
    assert start.order == (1, 0) and plan.order == (1, 0)
    planned = [e.plan for e in events if isinstance(e, TaskPlanned)]
    assert [p.task for p in planned] == [1, 0]
    assert plan.feasible, [p.result.reason or p.motion.reason for p in planned]
    first, second = plan.steps
    # The meat can left its spot before the gelatin box went there: the second task planned
    # on the scene the first left, and the gelatin box lands where it would overlap the meat
    # can had the can stayed (centres closer than the can's radius plus the box's half width).
    x_p = second.result.place.x_p
    can_xy = scene.objects[0][:, :2]
    can_radius = float(np.linalg.norm(can_xy - meat[:2], axis=1).max())
    box_xy = scene.objects[4][:, :2]
    box_half_width = 0.5 * float((box_xy.max(axis=0) - box_xy.min(axis=0)).min())
    assert np.hypot(x_p[0] - meat[0], x_p[1] - meat[1]) < can_radius + box_half_width
    moved_meat = plan.scenes[1].objects[0]
    assert np.hypot(*(moved_meat.mean(axis=0)[:2] - first.result.place.x_p[:2])) < 1e-6
    env2 = plan.scenes[1].environment(4)
    centre = moved_meat.mean(axis=0)
    assert float(env2.query(np.array([centre]), include_table=False)[0]) < 0.0
    # The motions chain: the second starts where the first ends.
    q_end = first.motion.motion.segments[-1].trajectory.q[-1]
    q_start = second.motion.motion.segments[0].trajectory.q[0]
    np.testing.assert_allclose(q_start, q_end, atol=1e-9)
    # "given" keeps the list order and says which one it needs.
    given = list(plan_sequence(planner, scene, tasks, "given", motions=False))
    g = given[0]
    assert g.order == (0, 1) and g.needed_order == (1, 0) and g.conflicts
    summary = plan.summary()
    assert summary["order"] == [1, 0] and summary["feasible"] is True
    assert all(t["planned"] and t["feasible"] for t in summary["tasks"])
