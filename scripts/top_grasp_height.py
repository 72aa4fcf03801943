"""Straight-down grasps on a lone library object at several palm heights, yaw errors and offsets.

Floating-hand SAPIEN trials (the dataset's trial, the robot's hand and carry) with the palm's z
axis straight down over an object resting at (0.6, 0) on the table: for each palm height, yaw
error (deg, from ``--yaw``) and horizontal offset of the palm (mm, in four directions), how many
of the four trials succeed. Preshape 0 (fingers 1 and 2 close toward the thumb along palm x).

    .venv/bin/python scripts/top_grasp_height.py duplo_2x4 --heights 0.134,0.137,0.141,0.145
    .venv/bin/python scripts/top_grasp_height.py gelatin_box --yaw 90 --heights 0.13,0.137,0.141
"""

from __future__ import annotations

import argparse

import numpy as np


def palm_down(height: float, yaw: float, x: float, y: float) -> np.ndarray:
    """``T_world_palm`` with palm z straight down and palm x at ``yaw`` about world z."""
    R = np.zeros((3, 3))
    R[:, 0] = [np.cos(yaw), np.sin(yaw), 0.0]
    R[:, 2] = [0.0, 0.0, -1.0]
    R[:, 1] = np.cross(R[:, 2], R[:, 0])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = [x, y, height]
    return T


def main() -> int:
    from app.objects.library import build_object
    from app.objects.spec import preset
    from app.sim.grasp_trials import TrialConfig, run_trial

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("object", help="a library preset")
    p.add_argument("--heights", default="0.134,0.137,0.141,0.145", help="palm heights (m)")
    p.add_argument("--yaw", type=float, default=0.0, help="palm x direction (deg)")
    p.add_argument("--yaw-errors", default="0,10,20,30", help="deg")
    p.add_argument("--offsets", default="0,6,12,20", help="mm")
    a = p.parse_args()
    model = build_object(preset(a.object))
    T_obj = np.eye(4)
    T_obj[:3, 3] = [0.6, 0.0, 0.0]
    errors = [float(v) for v in a.yaw_errors.split(",")]
    offsets = [float(v) / 1000.0 for v in a.offsets.split(",")]
    config = TrialConfig()
    print(f"{a.object} extent {np.round(model.extent, 4)}; successes of 4 per cell")
    print("height  " + " | ".join(f"yaw err {e:g}: offsets {a.offsets} mm" for e in errors))
    for h in (float(v) for v in a.heights.split(",")):
        cells = []
        for e in errors:
            row = []
            for off in offsets:
                ok = 0
                for ang in (0.0, np.pi / 2, np.pi, 3 * np.pi / 2):
                    T = palm_down(
                        h, np.radians(a.yaw + e), 0.6 + off * np.cos(ang), off * np.sin(ang)
                    )
                    ok += run_trial(model.collision, T_obj, T, 0.0, config).success
                row.append(str(ok))
            cells.append(" ".join(row))
        print(f"{h:.3f}   " + " | ".join(cells))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
