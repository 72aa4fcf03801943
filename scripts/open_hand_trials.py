"""The open hand: the same views and grasp candidates tried with the fingers opening straight
(flex 0) and spread (``--open`` rad, default -0.2), each with the fingers' open stop at its open
flex (``app.sim.grasp_hand.set_open_stop``: a finger its tendon holds open does not give way
outward).

    .venv/bin/python scripts/open_hand_trials.py [--objects mug,gelatin_box] [--chunks 50]
        [--trials-per-chunk 20] [--seed 11] [--workers 2] [--open -0.2] [--json]

Each chunk renders views of the objects and samples the grasp dataset's candidates
(:func:`app.sim.grasp_dataset.generate_chunk`, seeded by ``(seed, chunk)``): both hands get the
very same views, candidates, carries and physics, so the difference is the hand alone. Prints
per object and hand the trials, the successes (held through the carry and let go of), the
views with at least one success among their candidates, and the most frequent outcomes.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from dataclasses import replace
from multiprocessing import Pool
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

HANDS = ("straight", "spread")
KEYS = ("object", "view", "label", "reason")


def _config(hand: str, objects: tuple[str, ...], spread: float):
    from app.robot.model import HAND_DRIVES
    from app.sim.grasp_dataset import DatasetConfig
    from app.sim.grasp_trials import TrialConfig

    flex_open = HAND_DRIVES.proximal_open if hand == "straight" else spread
    trial = replace(TrialConfig(), drives=replace(HAND_DRIVES, proximal_open=flex_open))
    return DatasetConfig(objects=objects, heldout_objects=(), trial=trial)


def _chunk(args: tuple) -> dict:
    from app.sim.grasp_dataset import generate_chunk

    hand, objects, index, n, seed, spread = args
    ch = generate_chunk(index, n, seed, _config(hand, objects, spread))
    return {
        "hand": hand,
        "object": ch["view_object"][ch["view_index"]].tolist(),
        "view": [f"{index}:{v}" for v in ch["view_index"].tolist()],
        "label": ch["label"].tolist(),
        "reason": ch["reason"].tolist(),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", default="mug,gelatin_box")
    parser.add_argument("--chunks", type=int, default=50)
    parser.add_argument("--trials-per-chunk", type=int, default=20)
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--open", type=float, default=-0.2, help="spread open flex (rad)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    from app.sim.grasp_trials import REASONS

    objects = tuple(args.objects.split(","))
    spread = args.open
    jobs = [
        (hand, objects, i, args.trials_per_chunk, args.seed, spread)
        for hand in HANDS
        for i in range(args.chunks)
    ]
    with Pool(args.workers) as pool:
        chunks = pool.map(_chunk, jobs)
    rows = []
    for name in objects:
        for hand in HANDS:
            trials = [
                (v, lab, REASONS[r])
                for c in chunks
                if c["hand"] == hand
                for o, v, lab, r in zip(*(c[k] for k in KEYS), strict=True)
                if o == name
            ]
            views: dict[str, int] = {}
            for v, lab, _ in trials:
                views[v] = max(views.get(v, 0), lab)
            rows.append(
                {
                    "object": name,
                    "hand": hand,
                    "trials": len(trials),
                    "successes": sum(lab for _, lab, _ in trials),
                    "views": len(views),
                    "views_with_success": sum(views.values()),
                    "reasons": dict(Counter(r for _, _, r in trials).most_common(4)),
                }
            )
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print("| object | open hand | trials | successes | views with a success | most frequent |")
    print("|---|---|---:|---:|---:|---|")
    for r in rows:
        rate = 100.0 * r["successes"] / max(r["trials"], 1)
        top = ", ".join(f"{k} {v}" for k, v in r["reasons"].items())
        print(
            f"| {r['object']} | {r['hand']} | {r['trials']} | {r['successes']} ({rate:.1f} %) "
            f"| {r['views_with_success']} / {r['views']} | {top} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
