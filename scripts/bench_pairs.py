"""Two benchmark folders (``pnp bench --out DIR``) on the same scenes, method by method: place
and grasp success of each, the scenes one placed and the other did not (exact sign test), the
failure kinds, and the placements per pick object.

    .venv/bin/python scripts/bench_pairs.py runs/bench-A runs/bench-B

Reads ``DIR/runs/*.json``; only the (scene, method) pairs both folders ran are compared.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter, defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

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
    parser.add_argument("b", help="the second benchmark folder")
    args = parser.parse_args()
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


if __name__ == "__main__":
    raise SystemExit(main())
