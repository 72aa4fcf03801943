"""SAPIEN execution time of this checkout against another one, interleaved (for a noisy machine).

Writes the first ``--scenes`` generated benchmark scenes (seed 0, as `scripts/bench_methods.sh`)
to a temporary folder, then for ``--rounds`` rounds runs the joint benchmark on them once with
each checkout (``--base DIR``: another checkout with its own ``.venv``, e.g. ``git worktree add
/tmp/base COMMIT`` with this one's ``.venv`` linked in), one process each, the order of the two
swapped every round, one worker, one torch thread. Prints per round and checkout the summed
``simulate`` time of the runs (the SAPIEN execution and its judgement) and whether both
checkouts gave every run the same failure kind and lift (to the last digit).

    .venv/bin/python scripts/bench_execution_ab.py --base /tmp/base [--scenes 6] [--rounds 2]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_RUN = """
import json, sys
from pathlib import Path
import torch
torch.set_num_threads(1)
from app.bench.runner import BenchConfig, run_benchmark
paths = [Path(p) for p in sys.argv[2:]]
out = Path(sys.argv[1])
run_benchmark(paths, out, BenchConfig(methods=("joint",), workers=1, progress=False))
rows = []
for f in sorted(out.glob("runs/*.json")):
    d = json.loads(f.read_text())
    lift = d["outcome"]["lift_m"] if d["outcome"] else None
    rows.append([d["scene"], d["timings"].get("simulate", 0.0), d["failure"], lift])
print(json.dumps(rows))
"""


def _run(checkout: Path, out: Path, scenes: list[Path]) -> list:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(checkout)}
    cmd = [str(checkout / ".venv/bin/python"), "-c", _RUN, str(out), *map(str, scenes)]
    p = subprocess.run(cmd, cwd=checkout, env=env, capture_output=True, text=True, check=False)
    if p.returncode != 0:
        raise SystemExit(f"error: the run in {checkout} failed:\n{p.stderr[-2000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", required=True, help="the other checkout (with .venv)")
    parser.add_argument("--scenes", type=int, default=6)
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    base = Path(args.base).resolve()
    if not (base / ".venv/bin/python").exists():
        print(f"error: --base: no .venv/bin/python in {base}", file=sys.stderr)
        return 2
    sys.path.insert(0, str(ROOT))
    from app.bench.runner import write_scenes
    from app.bench.scenes import generate_scenes

    tmp = Path(tempfile.mkdtemp(prefix="pnp-exec-ab-"))
    scenes = write_scenes(generate_scenes(args.scenes, seed=0), tmp / "scenes")
    outcomes: dict[str, list] = {}
    for r in range(args.rounds):
        order = [("this", ROOT), ("base", base)]
        if r % 2:
            order.reverse()
        for name, checkout in order:
            rows = _run(checkout, tmp / f"{name}-{r}", scenes)
            total = sum(row[1] for row in rows)
            print(f"round {r} {name}: simulate {total:.2f} s over {len(rows)} runs", flush=True)
            outcomes.setdefault(name, [row[2:] for row in rows])
    same = outcomes["this"] == outcomes["base"]
    print("the same failure kind and lift in every run:", "yes" if same else "no")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
