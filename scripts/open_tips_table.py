"""How far the open fingertips are above the table at each executed grasp of a benchmark folder
(``pnp bench --out DIR``), against whether the approach touched the table.

For every executed run the plan's grasp (palm pose, preshape, open flex) gives the open hand's
points (:func:`app.planning.arm.hand_points_palm`, distal flex 0) in the world; the lowest one's
height above the table is printed with the run's table contact in the approach and its failure
kind, lowest first. The runs whose approach touched the table are what the planner's
approach clearance over the table keeps out.

    .venv/bin/python scripts/open_tips_table.py runs/bench-flex3 [--limit 40]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv: list[str] | None = None) -> int:
    import numpy as np
    import torch

    from app.planning.arm import hand_points_palm
    from app.scenes.spec import load_scene

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("--limit", type=int, default=40, help="rows printed, lowest first")
    args = ap.parse_args(argv)
    rows = []
    for f in sorted((args.folder / "runs").glob("*.json")):
        r = json.loads(f.read_text())
        if r.get("status") != "executed":
            continue
        g = r["plan"]["grasp"]
        T = np.asarray(g["T_world_palm"], dtype=np.float64)
        pre = torch.tensor([g["preshape"]], dtype=torch.float64)
        H = hand_points_palm(pre, proximal=g["open_flex"], distal=0.0, points_per_link=4)[0]
        z = float((H.numpy() @ T[:3, :3].T + T[:3, 3])[:, 2].min())
        h = float(load_scene(Path(r["scene_file"])).table.height)
        touched = any(
            c["body"] == "table" and c["phase"] == "approach" for c in r["outcome"]["contacts"]
        )
        rows.append((z - h, touched, r["failure"], r["pick"], f.name))
    rows.sort()
    print("tips above table (mm) | approach touched table | failure | pick | run")
    for d, touched, failure, pick, name in rows[: args.limit]:
        print(f"{1000 * d:7.1f} | {touched} | {failure} | {pick} | {name}")
    hit = [d for d, t, *_ in rows if t]
    clear = [d for d, t, *_ in rows if not t]
    if hit:
        print(f"touched: {len(hit)}, tips {1000 * min(hit):.1f} to {1000 * max(hit):.1f} mm")
    if clear:
        print(f"not touched: {len(clear)}, lowest tips {1000 * min(clear):.1f} mm")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
