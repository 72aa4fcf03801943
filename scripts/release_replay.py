"""Re-plan and re-execute benchmark scenes with the open and retreat segments opening the hand
to a given flex, against the motion as built (its own release).

For each scene of a benchmark folder (``pnp bench --out DIR``) the scene is rendered, perceived
and planned again with the benchmark's seed and alpha 10, its motion built, then executed twice
in SAPIEN: as built, and with the ``open`` and ``retreat`` segments' ``open_flex`` replaced by
``--flex``. Prints each execution's success and the executor's verdict.

    .venv/bin/python scripts/release_replay.py runs/bench-flex3 gen-s0-062 gen-s0-092 \\
        --method joint --flex 0.0 [--weights W]
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv: list[str] | None = None) -> int:
    import torch

    from app.bench.runner import BenchConfig, _planner
    from app.pipeline import load_planning_inputs
    from app.planning.motion import build_motion
    from app.planning.planner import PlanRequest
    from app.robot.model import check_open_flex
    from app.scenes.spec import load_scene
    from app.sim.executor import execute_motion

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("scenes", nargs="+")
    ap.add_argument("--method", default="joint", choices=("joint", "sequential", "sampling"))
    ap.add_argument("--flex", type=float, required=True, help="release flex (rad)")
    ap.add_argument("--weights", type=Path, default=None, help="grasp weights (default: shipped)")
    args = ap.parse_args(argv)
    flex = check_open_flex(args.flex, "flex")
    torch.set_num_threads(1)
    cfg = BenchConfig(seed=0, weights=args.weights)
    for name in args.scenes:
        path = args.folder / "scenes" / f"{name}.yaml"
        spec = load_scene(path)
        inputs = load_planning_inputs(str(path), seed=cfg.seed)
        request = PlanRequest(target=spec.target, alpha=10.0, method=args.method)
        result = _planner(cfg).plan(inputs.planning_scene, request)
        motion = build_motion(result, inputs.planning_scene, cfg.motion)
        print(f"{name}: grasp opens {result.grasp.open_flex:+.2f} rad, motion {motion.success}")
        if not motion.success:
            print(f"  {motion.reason}")
            continue
        m = motion.motion
        release = ("open", "retreat")
        swapped = type(m)(
            [replace(s, open_flex=flex) if s.phase in release else s for s in m.segments]
        )
        for label, mo in (("as built", m), (f"release {flex:+.2f}", swapped)):
            out = execute_motion(
                spec,
                mo,
                spec.pick,
                result.T_move,
                truth=inputs.capture.truth,
                config=cfg.executor,
                seed=cfg.seed,
            )
            print(f"  {label}: success {out.success}, {out.reason}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
