"""Cut the small held-out grasp set shipped with the tests from a generated dataset.

Takes ``--views`` views of the held-out object types (never seen in training) from a dataset made
by ``pnp grasp gen`` and writes their voxel grids (bit-packed), dims and every trial's grasp
config and label to ``tests/fixtures/grasp_heldout_small.npz``.

    .venv/bin/python scripts/make_grasp_fixture.py --data data/grasps/run1/grasps.npz
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parents[1] / "tests" / "fixtures" / "grasp_heldout_small.npz"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="data/grasps/run1/grasps.npz")
    parser.add_argument("--views", type=int, default=60)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=str(OUT))
    args = parser.parse_args()
    d = np.load(args.data)
    heldout = set(d["heldout_objects"].tolist())
    candidates = np.flatnonzero([n in heldout for n in d["view_object"].tolist()])
    rng = np.random.default_rng(args.seed)
    views = np.sort(rng.choice(candidates, size=min(args.views, len(candidates)), replace=False))
    trials = np.flatnonzero(np.isin(d["view_index"], views))
    remap = {v: i for i, v in enumerate(views.tolist())}
    np.savez_compressed(
        args.out,
        voxels_packed=np.packbits(d["voxels"][views].astype(bool), axis=-1),
        dims=d["dims"][views],
        view_object=d["view_object"][views],
        view_index=np.array([remap[v] for v in d["view_index"][trials].tolist()]),
        theta=d["theta"][trials],
        label=d["label"][trials],
    )
    print(
        f"wrote {args.out}: {len(views)} views, {len(trials)} trials, "
        f"{d['label'][trials].mean():.0%} successes"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
