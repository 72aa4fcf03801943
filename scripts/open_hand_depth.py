"""How deep the grasped object reaches into a straight open finger, against the executed outcome,
for benchmark folders made with different open hands (``pnp bench --out DIR``).

For every run with a plan, the scene is rendered and perceived again (the benchmark's seed) and
:func:`app.planning.arm.straight_finger_depth` is taken of the run's grasp (palm pose and
preshape) on the perceived object; the runs are counted per depth bucket with their grasp and
place successes, one column pair per folder. Folders made with a straight and with a spread open
hand on the same scenes say from which depth on the spread hand does better: the threshold
``OPEN_SPREAD_DEPTH_M`` of :func:`app.planning.arm.open_flex_for`.

    .venv/bin/python scripts/open_hand_depth.py runs/bench-base runs/bench-spread [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

EDGES_MM = (-5.0, 0.0, 2.0, 4.0, 6.0, 10.0)


def depth_bucket(depth_mm: float, edges: tuple[float, ...] = EDGES_MM) -> str:
    """The label of the bucket of ``edges`` (mm) that ``depth_mm`` falls in."""
    lo = None
    for e in edges:
        if depth_mm < e:
            return f"< {e:g}" if lo is None else f"{lo:g} to {e:g}"
        lo = e
    return f">= {edges[-1]:g}"


def bucket_labels(edges: tuple[float, ...] = EDGES_MM) -> list[str]:
    """Every bucket's label of ``edges``, in order."""
    return [depth_bucket(e - 1e-6, edges) for e in edges] + [depth_bucket(edges[-1], edges)]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", help="benchmark output folders (same scenes)")
    parser.add_argument("--seed", type=int, default=0, help="the benchmark's render seed")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()

    import numpy as np
    import torch

    from app.pipeline import load_planning_inputs
    from app.planning.arm import straight_finger_depth

    clouds: dict[str, np.ndarray] = {}
    table: dict[str, dict[str, list[int]]] = {
        f: defaultdict(lambda: [0, 0, 0]) for f in args.folders
    }
    for folder in args.folders:
        for f in sorted(Path(folder, "runs").glob("*.json")):
            r = json.loads(f.read_text())
            if r.get("plan") is None or r.get("outcome") is None:
                continue
            scene = r["scene"]
            if scene not in clouds:
                path = Path(folder, "scenes", f"{scene}.yaml")
                inputs = load_planning_inputs(str(path), seed=args.seed)
                clouds[scene] = np.asarray(inputs.planning_scene.Z_O, dtype=np.float64)
            g = r["plan"]["grasp"]
            T = torch.as_tensor(np.asarray(g["T_world_palm"], dtype=np.float64))[None]
            pts = torch.as_tensor(clouds[scene])
            p = (pts[None] - T[:, None, :3, 3]) @ T[:, :3, :3]
            d = float(straight_finger_depth(p, torch.tensor([float(g["preshape"])]))[0]) * 1e3
            row = table[folder][depth_bucket(d)]
            row[0] += 1
            row[1] += bool(r["grasp_success"])
            row[2] += bool(r["place_success"])
    out = {
        f: {k: dict(zip(("runs", "grasped", "placed"), v, strict=True)) for k, v in t.items()}
        for f, t in table.items()
    }
    if args.json:
        print(json.dumps(out, indent=1))
        return 0
    head = " | ".join(f"{Path(f).name}: runs, grasped, placed" for f in args.folders)
    print(f"| straight-finger depth (mm) | {head} |")
    print("|---|" + "---:|" * len(args.folders))
    for label in bucket_labels():
        cells = []
        for f in args.folders:
            v = table[f].get(label)
            cells.append("0" if v is None else f"{v[0]}, {v[1]}, {v[2]}")
        print(f"| {label} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
