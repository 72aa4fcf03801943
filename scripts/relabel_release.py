"""Re-judge the releases of a mined grasp dataset (``pnp grasp mine --out SRC``) with the trial
code of today: every trial labelled a success is run again, the same trial on the same inputs,
and takes the new outcome (the release must now also leave the object where it was put down:
``knocked``, ``app/sim/grasp_trials.py``); every other trial keeps its outcome (its trial
ended before the release, which the change does not touch). Writes the chunks and the merged
``grasps.npz`` to ``OUT`` and prints how many successes kept their label, became ``knocked``,
or ended otherwise (a trial that no longer reproduces its outcome before the release).

A mined trial is fully given by its chunk (one per scene: the object's true pose, the palm
pose, preshape, open hand and carry) and its scene file (the pick object), so a rerun is the
same trial; sampled datasets (``pnp grasp gen``) do not store their views' size and friction
draws and are regenerated instead.

    OMP_NUM_THREADS=1 .venv/bin/python scripts/relabel_release.py data/grasps/mineE-pg \\
        data/grasps/mineE-pgk [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import shutil
import sys
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _relabel_chunk(job: tuple[Path, Path, Path]) -> dict[str, int]:
    from app.objects.library import build_object
    from app.scenes.spec import load_scene
    from app.sim.grasp_dataset import trial_outcome
    from app.sim.grasp_trials import TrialConfig, run_trial

    src, scene_path, dst = job
    with np.load(src) as z:
        data = {k: z[k] for k in z.files}
    needed = ("p_grasp", "open_flex", "release_ran", "released", "release_rise_m")
    missing = [k for k in needed if k not in data]
    if missing:
        raise SystemExit(f"{src}: no {missing}: not a mined set of the per-grasp trials")
    n = len(data["label"])
    counts: Counter[str] = Counter()
    for k in ("release_move_m", "release_turn_deg"):
        data[k] = np.full(n, np.nan, dtype=np.float32)
    if n and int(data["label"].sum()):
        spec = load_scene(scene_path)
        model = build_object(spec.object(spec.pick).spec, base_dir=scene_path.parent)
        base = replace(TrialConfig(), table_height=float(spec.table.height))
        for j in np.flatnonzero(data["label"] == 1):
            # stored as float32: the hand it was, straight or spread
            flex = min(
                (base.drives.proximal_open, base.drives.proximal_spread),
                key=lambda v, x=float(data["open_flex"][j]): abs(v - x),
            )
            drives = replace(base.drives, proximal_open=flex)
            r = run_trial(
                model.collision,
                data["T_world_obj"][int(data["view_index"][j])],
                data["T_world_palm"][j],
                float(data["preshape"][j]),
                replace(base, drives=drives),
                object_density=model.density,
                carry_heading=float(data["carry_heading"][j]),
                carry_turn_sign=float(data["carry_turn_sign"][j]),
            )
            counts[r.reason] += 1
            for k, v in trial_outcome(r).items():
                if k != "wall_s":
                    data[k][j] = v
    tmp = dst.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, **data)
    tmp.replace(dst)
    return dict(counts)


def main() -> int:
    from app.sim.grasp_dataset import DatasetConfig, merge_chunks

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("src", type=Path, help="a mined dataset folder (chunks/, scenes/)")
    ap.add_argument("out", type=Path)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    chunks = sorted((args.src / "chunks").glob("chunk_*.npz"))
    scenes = sorted((args.src / "scenes").glob("*.yaml"))
    if not chunks or len(chunks) != len(scenes):
        print(f"{args.src}: {len(chunks)} chunks for {len(scenes)} scenes", file=sys.stderr)
        return 2
    (args.out / "chunks").mkdir(parents=True, exist_ok=True)
    shutil.copytree(args.src / "scenes", args.out / "scenes", dirs_exist_ok=True)
    manifest = json.loads((args.src / "manifest.json").read_text())
    manifest["relabelled_from"] = str(args.src)
    (args.out / "manifest.json").write_text(json.dumps(manifest, indent=1))
    jobs = [
        (c, s, args.out / "chunks" / c.name)
        for c, s in zip(chunks, scenes, strict=True)
        if not (args.out / "chunks" / c.name).exists()
    ]
    total: Counter[str] = Counter()
    with mp.get_context("spawn").Pool(args.workers) as pool:
        for i, counts in enumerate(pool.imap_unordered(_relabel_chunk, jobs), 1):
            total.update(counts)
            print(f"\rchunks {i}/{len(jobs)}", end="", file=sys.stderr)
    print(file=sys.stderr)
    heldout = tuple(manifest.get("config", {}).get("heldout_objects", ()))
    path = merge_chunks(
        args.out, n_chunks=len(chunks), config=DatasetConfig(heldout_objects=heldout)
    )
    print(f"successes re-run: {sum(total.values())}, now: {dict(total)} -> {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
