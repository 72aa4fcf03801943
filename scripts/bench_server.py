"""Server latency: from the plan request to "ready to simulate" (the plan's result event, after
the motion is built), on the shipped scenes, with the server's default planner settings.

Starts the workstation's session in this process (no viser, a temporary history), serves the
HTTP API under uvicorn on a free loopback port and, for each shipped simulated scene, selects it,
posts ``POST /api/plans {"method": "joint"}`` and reads the plan's Server-Sent Events until the
``result`` event; the time from the request to that event is the latency. Prints each scene's
median over ``--repeats`` plans and the median over the scenes.

    OMP_NUM_THREADS=1 .venv/bin/python scripts/bench_server.py [--repeats 3] [--json]
"""

from __future__ import annotations

import argparse
import json
import socket
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()

    import httpx
    import torch
    import uvicorn

    from app.scenes.catalog import list_scenes
    from app.server.api import create_app
    from app.server.history import History
    from app.server.session import Session
    from app.server.settings import ServerSettings

    torch.set_num_threads(1)
    scenes = [e.name for e in list_scenes() if e.kind == "simulated"]
    tmp = Path(tempfile.mkdtemp(prefix="pnp-bench-server-"))
    settings = ServerSettings(db=tmp / "history.sqlite3", viser=False, scene=scenes[0])
    session = Session(settings, History(settings.db))
    session.start()
    port = _free_port()
    server = uvicorn.Server(
        uvicorn.Config(
            create_app(settings, session), host="127.0.0.1", port=port, log_level="warning"
        )
    )
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    while not server.started:
        time.sleep(0.05)
    base = f"http://127.0.0.1:{port}"
    out: dict[str, list[float]] = {}
    motion: dict[str, list[float]] = {}
    try:
        with httpx.Client(base_url=base, timeout=120.0) as c:
            for name in scenes:
                r = c.post("/api/session/scene", json={"name": name})
                r.raise_for_status()
                out[name], motion[name] = [], []
                for _ in range(args.repeats):
                    t0 = time.perf_counter()
                    r = c.post("/api/plans", json={"method": "joint"})
                    r.raise_for_status()
                    pid = r.json()["id"]
                    event = None
                    with c.stream("GET", f"/api/plans/{pid}/events") as s:
                        for line in s.iter_lines():
                            if line.startswith("event: "):
                                event = line[7:]
                            elif line.startswith("data: ") and event == "result":
                                break
                    out[name].append(time.perf_counter() - t0)
                    plan = c.get(f"/api/plans/{pid}").json()
                    motion[name].append(float((plan.get("motion") or {}).get("time_s") or 0.0))
                print(f"{name}: {statistics.median(out[name]):.2f} s", file=sys.stderr)
    finally:
        server.should_exit = True
        thread.join(timeout=10)
        session.close()
    med = {n: statistics.median(v) for n, v in out.items()}
    summary = {
        "scenes": med,
        "motion_s": {n: statistics.median(v) for n, v in motion.items()},
        "median_s": statistics.median(med.values()),
        "repeats": args.repeats,
    }
    if args.json:
        print(json.dumps(summary))
        return 0
    print("| scene | request to ready to simulate, median (s) | of it the motion (s) |")
    print("|---|---:|---:|")
    for n in med:
        print(f"| {n} | {med[n]:.2f} | {summary['motion_s'][n]:.2f} |")
    print(f"\nmedian over scenes: {summary['median_s']:.2f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
