"""Benchmark of app.planning.sdf: full build, incremental add_object, batched query.

Usage: ``.venv/bin/python scripts/bench_sdf.py [--objects 20] [--json]``

Builds the default-workspace SDF (1 cm voxels) of a cluttered table seen from a D455-like camera
position, then adds placed objects one at a time (each a box of random size at a random spot),
timing every :meth:`SceneSDF.add_object`, and times a batched query with its backward pass.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from app.planning.sdf import SceneSDF, SDFConfig


def _box_points(rng: np.random.Generator, center: np.ndarray, size: np.ndarray) -> np.ndarray:
    """Surface points (5 mm apart, like a downsampled Z_E) of a box resting on z = 0."""
    n = np.maximum(2, np.ceil(size / 0.005).astype(int))
    faces = []
    for ax in range(3):
        a, b = [i for i in range(3) if i != ax]
        A, B = np.meshgrid(np.linspace(-0.5, 0.5, n[a]), np.linspace(-0.5, 0.5, n[b]))
        for s in (-0.5, 0.5):
            P = np.zeros((A.size, 3))
            P[:, ax], P[:, a], P[:, b] = s, A.ravel(), B.ravel()
            faces.append(P)
    pts = np.concatenate(faces) * size + center
    return pts + rng.normal(scale=0.001, size=pts.shape)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, default=20, help="objects to add one by one")
    parser.add_argument("--json", action="store_true", help="print machine-readable results")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    config = SDFConfig()
    camera = np.array([1.3, 0.0, 0.75])

    scene = []
    for _ in range(6):
        size = rng.uniform([0.05, 0.05, 0.05], [0.16, 0.12, 0.25])
        center = np.array([rng.uniform(0.4, 0.9), rng.uniform(-0.45, 0.45), size[2] / 2])
        scene.append(_box_points(rng, center, size))
    Z_E = np.concatenate(scene)

    SceneSDF.build(Z_E[:10], 0.0, camera_origin=camera, config=config)  # warm up
    t0 = time.perf_counter()
    sdf = SceneSDF.build(Z_E, 0.0, camera_origin=camera, config=config)
    build_s = time.perf_counter() - t0

    add_ms = []
    for _ in range(args.objects):
        size = rng.uniform([0.04, 0.04, 0.04], [0.12, 0.10, 0.22])
        center = np.array([rng.uniform(0.4, 0.9), rng.uniform(-0.45, 0.45), size[2] / 2])
        pts = _box_points(rng, center, size)
        t0 = time.perf_counter()
        sdf.add_object(pts)
        add_ms.append(1e3 * (time.perf_counter() - t0))
    err = float(np.abs(sdf.grid.numpy() - sdf.rebuilt().grid.numpy()).max())

    q = torch.rand(64, 2000, 3, dtype=torch.float64) * torch.tensor([0.6, 0.9, 0.3]) + torch.tensor(
        [0.4, -0.45, 0.0]
    )
    q.requires_grad_(True)
    sdf.query(q).sum().backward()  # warm up
    t0 = time.perf_counter()
    reps = 5
    for _ in range(reps):
        q.grad = None
        sdf.query(q).sum().backward()
    query_ms = 1e3 * (time.perf_counter() - t0) / reps

    result = {
        "grid_shape": list(sdf.shape),
        "voxel_size": config.voxel_size,
        "n_points_Z_E": int(Z_E.shape[0]),
        "build_s": round(build_s, 4),
        "add_object_ms_median": round(float(np.median(add_ms)), 2),
        "add_object_ms_max": round(float(np.max(add_ms)), 2),
        "add_vs_rebuild_max_abs_err": err,
        "query_64x2000_fwd_bwd_ms": round(query_ms, 2),
        "torch_threads": torch.get_num_threads(),
    }
    if args.json:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k:28s} {v}")


if __name__ == "__main__":
    main()
