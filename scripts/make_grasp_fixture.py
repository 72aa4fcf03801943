"""Cut the small held-out grasp set shipped with the tests from a generated dataset.

Takes ``--views`` views of the held-out object types (never seen in training) from a dataset made
by ``pnp grasp gen`` and writes their voxel grids (bit-packed), dims and every trial's grasp
config and label to ``tests/fixtures/grasp_heldout_small.npz``. Only views with at least one
successful trial are drawn, so that both classes are well represented in a small set (under the
label of held through the carry and within the placement's tolerance, about 8 % of the held-out
trials succeed).

    .venv/bin/python scripts/make_grasp_fixture.py --data data/grasps/run3/grasps.npz
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parents[1] / "tests" / "fixtures" / "grasp_heldout_small.npz"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="data/grasps/run3/grasps.npz")
    parser.add_argument("--views", type=int, default=60)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=str(OUT))
    args = parser.parse_args()
    d = np.load(args.data)
    heldout = set(d["heldout_objects"].tolist())
    has_success = np.zeros(len(d["view_object"]), dtype=bool)
    has_success[d["view_index"][d["label"] == 1]] = True
    is_heldout = np.array([n in heldout for n in d["view_object"].tolist()], dtype=bool)
    candidates = np.flatnonzero(is_heldout & has_success)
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
