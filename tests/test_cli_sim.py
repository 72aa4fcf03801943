"""``pnp simulate``: a known-good plan file runs; malformed, motionless and foreign plans are
refused with a one-line message (exit 2, no traceback)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from app.cli import main as pnp_main
from app.pipeline import capture_digest
from app.plan_file import write_plan
from app.planning.arm import ArmKinematics, IKConfig, solve_ik
from app.planning.planner import GraspSolution, PlaceSolution, PlanResult
from app.scenes.spec import load_scene
from app.sim.executor import object_motion_from_palms
from app.sim.render import render_scene
from app.types import SE2, JointTrajectory, MotionSegment, PickPlaceMotion

R_DOWN = np.diag([-1.0, 1.0, -1.0])  # palm normal down, fingers closing along world x
BOX_XY, PLACE_XY, PALM_Z = (0.55, 0.0), (0.55, -0.18), 0.155
SCENE = {
    "name": "sim-cli-test",
    "table": {"center": [0.6, 0.0], "size": [0.8, 1.1], "height": 0.0},
    "objects": [
        {"id": "box", "shape": "box", "size": [0.06, 0.09, 0.15], "pose": [*BOX_XY, 0.0]},
        {"id": "tower", "shape": "box", "size": [0.06, 0.06, 0.25], "pose": [0.48, 0.17, 0.0]},
    ],
    "pick": "box",
    "place_region": {"min": [0.3, -0.45], "max": [0.9, 0.45]},
    "target": [*PLACE_XY, 0.0],
    "camera": {"model": "d455", "position": [1.3, 0.0, 0.75], "look_at": [0.6, 0.0, 0.0]},
}


def _palm(x: float, y: float, z: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R_DOWN
    T[:3, 3] = [x, y, z]
    return T


_ARM = ArmKinematics()
_IK = IKConfig(iterations=100, restarts=0)


def _ik(T: np.ndarray, q0: np.ndarray) -> np.ndarray:
    r = solve_ik(_ARM, torch.as_tensor(T)[None], torch.as_tensor(q0)[None], _IK)
    assert bool(r.success[0]), "test IK failed"
    return r.q[0].numpy().astype(np.float64)


def _line(T_a: np.ndarray, T_b: np.ndarray, q_a: np.ndarray, duration: float) -> JointTrajectory:
    t = np.linspace(0.0, duration, int(np.ceil(duration / 0.05)) + 1)
    s = t / duration
    s = 3 * s**2 - 2 * s**3
    qs, q = [q_a], q_a
    for v in s[1:]:
        T = T_a.copy()
        T[:3, 3] = (1 - v) * T_a[:3, 3] + v * T_b[:3, 3]
        q = _ik(T, q)
        qs.append(q)
    qs = np.array(qs)
    qd = np.gradient(qs, t, axis=0)
    qd[0] = qd[-1] = 0.0
    return JointTrajectory(t=t, q=qs, qd=qd, qdd=np.gradient(qd, t, axis=0))


def _known_good_plan() -> tuple[PickPlaceMotion, PlanResult]:
    """A top pick of the box and a place 18 cm sideways (the executor's known-good motion)."""
    T_g, T_pre = _palm(*BOX_XY, PALM_Z), _palm(*BOX_XY, PALM_Z + 0.10)
    T_lift, T_over = _palm(*BOX_XY, PALM_Z + 0.12), _palm(*PLACE_XY, PALM_Z + 0.12)
    T_p, T_ret = _palm(*PLACE_XY, PALM_Z), _palm(*PLACE_XY, PALM_Z + 0.10)
    q_home = _ik(_palm(*BOX_XY, 0.40), np.array([0.0, 0.5, 0.0, -1.6, 0.0, 1.0, 0.0]))
    segs: list[MotionSegment] = []
    q = q_home

    def add(phase: str, tr: JointTrajectory, gripper: str) -> np.ndarray:
        segs.append(MotionSegment(phase, tr, gripper, 0.0))
        return tr.q[-1]

    q = add("pre_grasp", _line(_palm(*BOX_XY, 0.40), T_pre, q, 1.0), "open")
    q = add("approach", _line(T_pre, T_g, q, 1.0), "open")
    q_g = q
    q = add("close", JointTrajectory.hold(q, 0.9), "close")
    q = add("lift", _line(T_g, T_lift, q, 1.0), "hold")
    q = add("transfer", _line(T_lift, T_over, q, 2.0), "hold")
    q = add("descend", _line(T_over, T_p, q, 1.0), "hold")
    q_p = q
    q = add("open", JointTrajectory.hold(q, 0.5), "open")
    add("retreat", _line(T_p, T_ret, q, 1.0), "open")
    T_move = object_motion_from_palms(T_g, T_p)
    result = PlanResult(
        method="joint",
        feasible=True,
        reason="",
        grasp=GraspSolution(q_g, 0.0, T_g),
        place=PlaceSolution(q_p, np.array([*PLACE_XY, 0.0]), T_p),
        p_grasp=0.9,
        p_place=1.0,
        p_joint=0.9,
        violations={},
        constraint_ok={},
        iterations=0,
        timings={"total": 0.0},
        T_move=T_move,
        start_feasible=np.array([True]),
        n_starts=1,
        target=SE2(*PLACE_XY, 0.0),
        alpha=10.0,
    )
    return PickPlaceMotion(segs), result


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("sim")
    scene_path = d / "sim-cli-test.yaml"
    scene_path.write_text(yaml.safe_dump(SCENE, sort_keys=False))
    digest = capture_digest(render_scene(load_scene(scene_path), seed=0))
    motion, result = _known_good_plan()
    common = {"scene_kind": "simulated", "pick_id": "box", "result": result}
    good = d / "good.json"
    write_plan(good, scene="sim-cli-test", capture_digest=digest, motion=motion, **common)
    foreign = d / "foreign.json"  # claims a shipped scene, made from another capture
    write_plan(foreign, scene="clutter-4-a", capture_digest=digest, motion=motion, **common)
    nomotion = d / "nomotion.json"
    write_plan(
        nomotion,
        scene="sim-cli-test",
        capture_digest=digest,
        motion=None,
        motion_reason="transfer: no collision-free path in 2.0 s",
        **common,
    )
    return {"dir": d, "scene": scene_path, "good": good, "foreign": foreign, "nomotion": nomotion}


def _refused(argv: list[str], capsys) -> str:
    assert pnp_main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    return err


def test_known_good_plan_simulates_and_records(files, capsys) -> None:
    rec = files["dir"] / "replay.json"
    argv = ["simulate", str(files["good"]), "--scene", str(files["scene"]), "--json"]
    assert pnp_main([*argv, "--record", str(rec)]) == 0
    d = json.loads(capsys.readouterr().out)
    for k in (
        "grasp_success",
        "place_success",
        "position_error_m",
        "yaw_error_deg",
        "max_other_displacement_m",
        "contacts",
        "reason",
        "sim_time_s",
        "wall_time_s",
        "real_time_factor",
    ):
        assert k in d, k
    assert d["grasp_success"] and d["place_success"], d["reason"]
    assert (d["failure"] == "none") == d["success"]
    assert d["lifted"] and d["held_after_lift"] and d["dropped_phase"] is None
    assert d["position_error_m"] < 0.03 and d["sim_time_s"] > 8.0
    # the release: put down where planned, every finger opened, barely moved after
    assert d["on_target_at_open"] and d["upright_at_open"] and d["fingers_blocked"] == []
    assert 0.0 <= d["release_shift_m"] < 0.01
    for c in d["contacts"]:
        assert set(c) >= {"phase", "link", "body", "impulse"}
    r = json.loads(rec.read_text())
    assert r["object_ids"] == ["box", "tower"] and r["n_states"] == len(r["states"]) > 100
    s0, s1 = r["states"][0], r["states"][-1]
    assert len(s0["arm_q"]) == 7 and len(s0["hand_q"]) == 8 and s0["phase"] == "pre_grasp"
    assert s1["objects"]["box"]["position"][1] == pytest.approx(PLACE_XY[1], abs=0.03)


def test_readable_table(files, capsys) -> None:
    assert pnp_main(["simulate", str(files["good"]), "--scene", str(files["scene"])]) == 0
    out = capsys.readouterr().out
    assert "grasp" in out and "place" in out and "real time" in out
    release = next(line for line in out.splitlines() if line.startswith("release"))
    assert "yes" in release and "after the hand began to open" in release
    assert "stopped" not in release


def test_malformed_plan_files_are_refused(files, capsys, tmp_path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert "not a JSON plan file" in _refused(["simulate", str(bad)], capsys)
    doc = json.loads(files["good"].read_text())
    doc["T_move"][0][3] += 0.05
    edited = tmp_path / "edited.json"
    edited.write_text(json.dumps(doc))
    assert "modified" in _refused(["simulate", str(edited)], capsys)
    assert "no plan file" in _refused(["simulate", str(tmp_path / "none.json")], capsys)


def test_plan_for_another_scene_or_capture_is_refused(files, capsys) -> None:
    err = _refused(["simulate", str(files["foreign"])], capsys)
    assert "made for another scene or capture" in err and "clutter-4-a" in err
    argv = ["simulate", str(files["good"]), "--scene", str(files["scene"]), "--seed", "1"]
    assert "made for another scene or capture" in _refused(argv, capsys)
    err = _refused(["simulate", str(files["good"]), "--scene", "clutter-4-a"], capsys)
    assert "made for scene 'sim-cli-test'" in err


def test_plan_without_motion_is_refused_with_its_reason(files, capsys) -> None:
    err = _refused(["simulate", str(files["nomotion"])], capsys)
    assert "no motion to simulate" in err and "no collision-free path" in err


def test_bad_record_suffix(files, capsys) -> None:
    argv = ["simulate", str(files["good"]), "--scene", str(files["scene"]), "--record", "x.txt"]
    assert ".json or .npz" in _refused(argv, capsys)
