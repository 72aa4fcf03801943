"""Replay a benchmark's executed grasps as floating-hand trials: where the grasp gap opens.

For every executed run in ``OUT/runs/*.json`` (a ``pnp bench`` folder, e.g. runs/bench-100), the
planned palm pose and preshape are run (a) as a floating-hand trial on the pick object alone at
its true pose, (b) the same with the scene's other objects present (when the trial takes
neighbours), and compared with (c) the arm's executed grasp. Prints the success rates with Wilson
95 % intervals and the cross-tabs (:mod:`app.bench.replay`); writes ``OUT/replay.md``,
``OUT/replay.json`` and one cached result per run in ``OUT/replay/`` (a rerun reuses those whose
inputs and trial settings are unchanged; ``--fresh`` reruns all).

    OMP_NUM_THREADS=1 .venv/bin/python scripts/replay_grasps.py runs/bench-100 [--methods joint]
        [--workers 2] [--limit N] [--fresh] [--json]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.bench.records import write_json_atomic
from app.bench.replay import (
    ReplayCase,
    ReplayResult,
    case_key,
    replay_cases,
    replay_markdown,
    replay_one,
    summarize_replay,
    trial_config_for,
)

CACHE_DIR = "replay"


def _job(args: tuple[ReplayCase, str]) -> tuple[str, dict]:
    case, key = args
    return key, replay_one(case, trial_config_for(case)).to_dict()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", help="the benchmark folder (with runs/ and scenes/)")
    parser.add_argument("--methods", default=None, help="comma-separated (default: all)")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--limit", type=int, default=None, help="the first N executed runs")
    parser.add_argument("--fresh", action="store_true", help="ignore the cached results")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    args = parser.parse_args()

    out = Path(args.out)
    methods = None if args.methods is None else [m.strip() for m in args.methods.split(",")]
    cases = replay_cases(out, methods)
    if args.limit is not None:
        cases = cases[: args.limit]
    if not cases:
        print(
            f"error: no executed runs of the current record format in {out}/runs", file=sys.stderr
        )
        return 2
    cache = out / CACHE_DIR
    results: list[ReplayResult] = []
    todo: list[tuple[ReplayCase, str]] = []
    for case in cases:
        key = case_key(case, trial_config_for(case))
        f = cache / f"{Path(case.run).stem}.json"
        if not args.fresh and f.is_file():
            d = json.loads(f.read_text(encoding="utf-8"))
            if d.get("key") == key:
                results.append(ReplayResult.from_dict(d["result"]))
                continue
        todo.append((case, key))
    print(
        f"{len(cases)} executed runs: {len(results)} cached, {len(todo)} to replay",
        file=sys.stderr,
    )

    def store(key: str, d: dict) -> None:
        write_json_atomic(cache / f"{Path(d['run']).stem}.json", {"key": key, "result": d})
        results.append(ReplayResult.from_dict(d))
        print(f"  {len(results)}/{len(cases)} {d['run']}", file=sys.stderr)

    if args.workers <= 1 or len(todo) <= 1:
        for job in todo:
            store(*_job(job))
    else:
        with mp.get_context("spawn").Pool(args.workers) as pool:
            for key, d in pool.imap_unordered(_job, todo):
                store(key, d)

    results.sort(key=lambda r: r.run)
    summary = summarize_replay(results)
    write_json_atomic(
        out / "replay.json", {"summary": summary, "runs": [r.to_dict() for r in results]}
    )
    md = replay_markdown(summary)
    (out / "replay.md").write_text(md, encoding="utf-8")
    print(json.dumps(summary, indent=2) if args.json else md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
