"""Two benchmark folders (``pnp bench --out DIR``) on the same scenes, method by method: place
and grasp success of each, the scenes one placed and the other did not (exact sign test), the
failure kinds, and the placements per pick object.

    .venv/bin/python scripts/bench_pairs.py runs/bench-A runs/bench-B

Reads ``DIR/runs/*.json``; only the (scene, method) pairs both folders ran are compared.

With one folder: joint against each baseline in it, the scenes where the joint plan is the
baseline's own plan (the same grasp and place joints to 1e-6 rad) apart from the rest, with
joint's wins and losses on each part.

    .venv/bin/python scripts/bench_pairs.py runs/bench-A
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter, defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from app.bench.stats import paired_comparison, wilson_interval


def _runs(folder: str) -> dict[tuple[str, str], dict]:
    out = {}
    for f in sorted(Path(folder, "runs").glob("*.json")):
        r = json.loads(f.read_text())
        out[r["scene"], r["method"]] = r
    return out


def _rate(k: int, n: int) -> str:
    lo, hi = wilson_interval(k, n)
    return f"{k}/{n} [{100 * lo:.0f}, {100 * hi:.0f}]"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a", help="the first benchmark folder")
    parser.add_argument("b", nargs="?", help="the second benchmark folder")
    args = parser.parse_args()
    if args.b is None:
        return _same_plans(_runs(args.a), args.a)
    A, B = _runs(args.a), _runs(args.b)
    keys = sorted(set(A) & set(B))
    order = ("joint", "sequential", "sampling")
    methods = sorted({m for _, m in keys}, key=lambda m: (order.index(m) if m in order else 9, m))
    print(f"{len(keys)} runs in both: A = {args.a}, B = {args.b}\n")
    print(
        "| method | grasp A | grasp B | placed A [95 % CI] | placed B [95 % CI] "
        "| B wins | B losses | p |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for m in methods:
        ks = [k for k in keys if k[1] == m]
        a = {k[0]: bool(A[k]["place_success"]) for k in ks}
        b = {k[0]: bool(B[k]["place_success"]) for k in ks}
        pair = paired_comparison(b, a)
        ga = sum(bool(A[k]["grasp_success"]) for k in ks)
        gb = sum(bool(B[k]["grasp_success"]) for k in ks)
        print(
            f"| {m} | {ga} | {gb} | {_rate(sum(a.values()), len(ks))} | "
            f"{_rate(sum(b.values()), len(ks))} | {pair.wins} | {pair.losses} "
            f"| {pair.p_value:.2g} |"
        )
    print("\nFailure kinds (A / B):\n")
    for m in methods:
        ks = [k for k in keys if k[1] == m]
        fa = Counter(A[k]["failure"] for k in ks)
        fb = Counter(B[k]["failure"] for k in ks)
        kinds = [f for f in dict.fromkeys([*fa, *fb]) if f != "none"]
        print(f"- {m}: " + ", ".join(f"`{f}` {fa[f]} / {fb[f]}" for f in kinds))
    print("\nPlaced per pick object (A / B):\n")
    per: dict[str, dict[str, list[int]]] = defaultdict(lambda: defaultdict(lambda: [0, 0, 0]))
    for k in keys:
        obj = str(A[k]["pick"]).removesuffix("_pick")
        cell = per[obj][k[1]]
        cell[0] += 1
        cell[1] += bool(A[k]["place_success"])
        cell[2] += bool(B[k]["place_success"])
    print("| pick object | scenes | " + " | ".join(methods) + " |")
    print("|---|---:|" + "---:|" * len(methods))
    for obj in sorted(per):
        n = per[obj][methods[0]][0]
        cells = " | ".join(f"{per[obj][m][1]} / {per[obj][m][2]}" for m in methods)
        print(f"| {obj} | {n} | {cells} |")
    return 0


def _same_plan(a: dict, b: dict) -> bool:
    pa, pb = a.get("plan") or {}, b.get("plan") or {}
    if not (pa.get("feasible") and pb.get("feasible")):
        return False
    return all(
        np.allclose(pa[side]["q"], pb[side]["q"], rtol=0.0, atol=1e-6)
        for side in ("grasp", "place")
    )


def _same_plans(A: dict, folder: str) -> int:
    scenes = sorted({s for s, m in A if m == "joint"})
    print(f"joint against each baseline in {folder} ({len(scenes)} joint runs)\n")
    print(
        "| baseline | scenes | same plan | joint wins / losses there | other plan "
        "| joint wins / losses there |"
    )
    print("|---|---:|---:|---:|---:|---:|")
    for base in ("sequential", "sampling"):
        both = [s for s in scenes if (s, base) in A]
        if not both:
            continue
        same = {s: _same_plan(A[s, "joint"], A[s, base]) for s in both}
        cells = []
        for part in (True, False):
            ks = [s for s in both if same[s] == part]
            w = sum(
                bool(A[s, "joint"]["place_success"]) and not A[s, base]["place_success"] for s in ks
            )
            lo = sum(
                bool(A[s, base]["place_success"]) and not A[s, "joint"]["place_success"] for s in ks
            )
            cells += [str(len(ks)), f"{w} / {lo}"]
        print(f"| {base} | {len(both)} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
