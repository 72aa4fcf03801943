"""How deep the true object reaches into the straight open fingers of the executed straight
grasps, against what the open-hand choice saw, and what a longer unseen side would change.

For every executed run of ``--method`` that opened the hand straight, the scene is rendered and
perceived again (the folder's seed) and :func:`app.planning.arm.straight_finger_depth` of the
run's grasp is taken of three point sets: the perceived object, the perceived object with its
unseen side (:func:`app.planning.arm.with_unseen_side`, the choice's own), and the true object
(its visual mesh's surface at its settled pose, from the simulation's ground truth). Prints the
runs per true-depth bucket with their full successes and how many had the fingers push the
object during the approach (contact impulse on it above ``--push``), then, for longer unseen
sides, how many straight grasps would have opened spread: among those the true object reaches
into, and among those it does not.

    .venv/bin/python scripts/open_hand_truth.py runs/bench-u:0 runs/bench-u-s5:5 [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from open_hand_depth import bucket_labels, depth_bucket

EDGES_MM = (0.0, 2.0, 4.0, 6.0)
UNSEEN_M = (0.01, 0.015, 0.02, 0.03, 0.04)


def _runs(folder: Path, seed: int, method: str, push: float):
    """One dict per executed straight grasp of ``method`` in ``folder``."""
    import numpy as np
    import torch
    import trimesh

    from app.objects.library import build_object
    from app.pipeline import load_planning_inputs
    from app.planning.arm import OPEN_SPREAD_DEPTH_M, straight_finger_depth, with_unseen_side
    from app.robot.model import HAND_DRIVES
    from app.scenes.spec import load_scene

    for f in sorted(Path(folder, "runs").glob(f"*__{method}__*.json")):
        r = json.loads(f.read_text())
        if r.get("status") != "executed" or r.get("plan") is None:
            continue
        g = r["plan"]["grasp"]
        if float(g["open_flex"]) != HAND_DRIVES.proximal_open:
            continue
        pick = r["pick"]
        contacts = r["outcome"]["contacts"]
        impulse = sum(
            c["impulse"] for c in contacts if c["phase"] == "approach" and c["body"] == pick
        )
        path = Path(folder, "scenes", f"{r['scene']}.yaml")
        spec = load_scene(path)
        inputs = load_planning_inputs(str(path), seed=seed)
        Z = torch.as_tensor(np.asarray(inputs.planning_scene.Z_O, dtype=np.float64))
        cam = torch.as_tensor(np.asarray(inputs.planning_scene.camera_origin, dtype=np.float64))
        obj = next(o for o in spec.objects if o.id == pick)
        truth = next(o for o in inputs.capture.truth["objects"] if o["id"] == pick)
        T_true = np.asarray(truth["T_world_obj"], dtype=np.float64)
        surface, _ = trimesh.sample.sample_surface(build_object(obj.spec).visual, 4000, seed=0)
        surface = surface @ T_true[:3, :3].T + T_true[:3, 3]
        T = torch.as_tensor(np.asarray(g["T_world_palm"], dtype=np.float64))[None]
        pre = torch.tensor([float(g["preshape"])], dtype=torch.float64)

        def depth_mm(points, T=T, pre=pre) -> float:
            P = torch.as_tensor(np.asarray(points, dtype=np.float64))
            p = (P[None] - T[:, None, :3, 3]) @ T[:, :3, :3]
            return 1e3 * float(straight_finger_depth(p, pre)[0])

        yield {
            "scene": r["scene"],
            "object": obj.spec.name or obj.spec.shape,
            "failure": r["failure"],
            "approach_impulse": impulse,
            "pushed": impulse > push,
            "perceived_mm": depth_mm(Z),
            "chosen_on_mm": depth_mm(with_unseen_side(Z, cam)),
            "true_mm": depth_mm(surface),
            "unseen_mm": {
                f"{d:g}": depth_mm(with_unseen_side(Z, cam, depth_m=d, steps=round(d / 0.005)))
                for d in UNSEEN_M
            },
            "threshold_mm": 1e3 * OPEN_SPREAD_DEPTH_M,
        }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", help="benchmark folders as FOLDER:SEED")
    parser.add_argument("--method", default="joint", choices=("joint", "sequential", "sampling"))
    parser.add_argument("--push", type=float, default=0.3, help="approach impulse (N s)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    import torch

    torch.set_num_threads(1)
    rows = []
    for item in args.folders:
        folder, _, seed = item.rpartition(":")
        if not folder or not seed.isdigit():
            parser.error(f"folders: expected FOLDER:SEED, got {item!r}")
        rows.extend(_runs(Path(folder), int(seed), args.method, args.push))
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    if not rows:
        print("no executed straight grasps")
        return 0
    thr = rows[0]["threshold_mm"]
    print(f"{len(rows)} executed straight grasps ({args.method}); threshold {thr:g} mm\n")
    print("| true depth (mm) | runs | full success | pushed in the approach |")
    print("|---|---:|---:|---:|")
    for label in bucket_labels(EDGES_MM):
        sel = [r for r in rows if depth_bucket(r["true_mm"], EDGES_MM) == label]
        ok = sum(r["failure"] == "none" for r in sel)
        print(f"| {label} | {len(sel)} | {ok} | {sum(r['pushed'] for r in sel)} |")
    reach = [r for r in rows if r["true_mm"] > thr]
    print(f"\nthe true object reaches more than {thr:g} mm into a straight finger: {len(reach)}\n")
    print("| unseen side (m) | would open spread: true reach | of them failed | no true reach |")
    print("|---:|---:|---:|---:|")
    for d in UNSEEN_M:
        k = f"{d:g}"
        good = [r for r in reach if r["unseen_mm"][k] > thr]
        bad = [r for r in rows if r["true_mm"] <= thr and r["unseen_mm"][k] > thr]
        failed = sum(r["failure"] != "none" for r in good)
        print(f"| {k} | {len(good)} | {failed} | {len(bad)} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
