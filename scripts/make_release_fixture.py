"""Write the release test's fixture: a generated scene whose joint plan puts a finger across the
picked object's top, so the object stops it when the hand opens at the placement.

Generates scene ``gen-s0-057`` of the benchmark's generator (seed 0: a duplo brick picked with
a top grasp), renders and perceives it, plans it with the joint planner and the shipped weights
(the benchmark's settings) and builds its motion; writes the scene file, the plan file (with
the motion, gzipped) and the capture's object poses (the executor's ``truth``) to
``tests/fixtures/release_blocked/``. The test executes that motion, so it depends neither on
the planner nor on the weights.

    .venv/bin/python scripts/make_release_fixture.py
"""

from __future__ import annotations

import argparse
import gzip
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

OUT = ROOT / "tests" / "fixtures" / "release_blocked"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--index", type=int, default=57, help="scene index of the generator")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=str(OUT))
    args = parser.parse_args()

    import torch

    from app.bench.runner import BenchConfig, _planner, write_scenes
    from app.bench.scenes import generate_scene
    from app.pipeline import load_planning_inputs
    from app.plan_file import write_plan
    from app.planning.motion import build_motion
    from app.planning.planner import PlanRequest
    from app.scenes.spec import load_scene

    torch.set_num_threads(1)
    config = BenchConfig(seed=args.seed)
    spec = generate_scene(args.index, args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        (scene_path,) = write_scenes([spec], Path(tmp))
        (out / "scene.yaml").write_text(scene_path.read_text())
    scene_path = out / "scene.yaml"
    spec = load_scene(scene_path)
    inputs = load_planning_inputs(str(scene_path), seed=config.seed)
    request = PlanRequest(target=spec.target, alpha=float(config.alpha), method="joint")
    result = _planner(config).plan(inputs.planning_scene, request)
    motion = build_motion(result, inputs.planning_scene, config.motion)
    if not (result.feasible and motion.success):
        print(f"no feasible plan and motion for {spec.name}: {motion.reason}", file=sys.stderr)
        return 1
    plan_path = write_plan(
        out / "plan.json",
        scene=spec.name,
        scene_kind="simulated",
        capture_digest="",
        pick_id=spec.pick,
        result=result,
        motion=motion.motion,
    ).path
    (out / "plan.json.gz").write_bytes(gzip.compress(plan_path.read_bytes(), mtime=0))
    plan_path.unlink()
    (out / "truth.json").write_text(json.dumps(inputs.capture.truth, indent=1))
    print(f"{spec.name}: F {result.p_grasp:.3f}, H {result.p_place:.3f} -> {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
