"""Place success per pick object and method of a benchmark folder (``pnp bench --out DIR``).

Reads ``DIR/runs/*.json`` and prints, per pick object (the library preset of the scene's pick),
how many scenes picked it and how many each method placed; a last row sums the scenes whose
pick is not one of ``--hard`` (the objects the hand can hardly hold).

    .venv/bin/python scripts/bench_by_object.py runs/bench-100 [--hard mug,gelatin_box,duplo_2x4]
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", help="a benchmark output folder")
    parser.add_argument("--hard", default="mug,gelatin_box,duplo_2x4")
    args = parser.parse_args()
    hard = set(filter(None, args.hard.split(",")))
    scenes: dict[str, set[str]] = defaultdict(set)
    placed: dict[tuple[str, str], int] = defaultdict(int)
    methods: list[str] = []
    for f in sorted(Path(args.out, "runs").glob("*.json")):
        r = json.loads(f.read_text())
        obj = str(r["pick"]).removesuffix("_pick")
        scenes[obj].add(r["scene"])
        placed[obj, r["method"]] += bool(r["place_success"])
        if r["method"] not in methods:
            methods.append(r["method"])
    print("| pick object | scenes | " + " | ".join(f"{m} placed" for m in methods) + " |")
    print("|---|---:|" + "---:|" * len(methods))
    for obj in sorted(scenes):
        row = " | ".join(str(placed[obj, m]) for m in methods)
        print(f"| {obj} | {len(scenes[obj])} | {row} |")
    easy = [o for o in scenes if o not in hard]
    n = sum(len(scenes[o]) for o in easy)
    row = " | ".join(str(sum(placed[o, m] for o in easy)) for m in methods)
    print(f"| all but {', '.join(sorted(hard))} | {n} | {row} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
