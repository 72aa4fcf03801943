"""Many operators: a real `pnp serve` with 1, then 8 Server-Sent Event clients on one plan.

Starts the workstation (`python -m app.cli serve`, with its 3-D view) on free loopback ports and
a temporary history, waits until it answers, then for ``--clients`` 1 and N: posts a joint plan,
opens that many event streams at once and reads each to its ``result`` event. Prints, per round,
the plan's time from request to result as each client saw it, whether every client received
the same complete stream, and the server process's resident memory (VmRSS, its children
included) at the end.

    OMP_NUM_THREADS=1 .venv/bin/python scripts/bench_clients.py [--clients 8] [--rounds 2]
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _rss_mb(pid: int) -> float:
    """Resident memory of a process and its children (MB)."""
    total = 0
    pids = [pid]
    while pids:
        p = pids.pop()
        try:
            for line in Path(f"/proc/{p}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    total += int(line.split()[1])
            kids = Path(f"/proc/{p}/task/{p}/children").read_text().split()
            pids += [int(k) for k in kids]
        except OSError:
            continue
    return total / 1024.0


def _stream(client, url: str, t0: float, out: list, barrier: threading.Barrier) -> None:
    barrier.wait(timeout=60)
    n, done = 0, None
    event = None
    with client.stream("GET", url) as r:
        for line in r.iter_lines():
            if line.startswith("event: "):
                event = line[7:]
            elif line.startswith("data: "):
                n += 1
                if event == "result":
                    done = time.perf_counter() - t0
                    break
    out.append((n, done))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clients", type=int, default=8)
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()

    import httpx

    port, vport = _free_port(), _free_port()
    tmp = Path(tempfile.mkdtemp(prefix="pnp-bench-clients-"))
    env = dict(os.environ)
    cmd = [
        sys.executable,
        "-m",
        "app.cli",
        "serve",
        "--port",
        str(port),
        "--viser-port",
        str(vport),
        "--db",
        str(tmp / "history.sqlite3"),
    ]
    log = (tmp / "server.log").open("wb")
    server = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"
    try:
        t0 = time.monotonic()
        while True:
            try:
                if httpx.get(f"{base}/api/session", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if server.poll() is not None or time.monotonic() - t0 > 180:
                print((tmp / "server.log").read_text(errors="replace")[-2000:], file=sys.stderr)
                raise SystemExit("the server did not start")
            time.sleep(0.5)
        print("| clients | plan request to result, per client (s) | events per client | RSS (MB) |")
        print("|---:|---|---|---:|")
        for n_clients in [1, args.clients] * args.rounds:
            with httpx.Client(base_url=base, timeout=300.0) as c:
                while True:  # the session may still be warming up
                    r = c.post("/api/plans", json={"method": "joint"})
                    if r.status_code == 202:
                        break
                    time.sleep(0.5)
                t_req = time.perf_counter()
                pid = r.json()["id"]
                out: list = []
                barrier = threading.Barrier(n_clients)
                clients = [httpx.Client(base_url=base, timeout=300.0) for _ in range(n_clients)]
                threads = [
                    threading.Thread(
                        target=_stream,
                        args=(cl, f"/api/plans/{pid}/events", t_req, out, barrier),
                    )
                    for cl in clients
                ]
                for t in threads:
                    t.start()
                for t in threads:
                    t.join()
                for cl in clients:
                    cl.close()
            times = sorted(d for _, d in out if d is not None)
            counts = sorted({n for n, _ in out})
            print(
                f"| {n_clients} | median {statistics.median(times):.2f}, max {max(times):.2f} "
                f"| {counts} | {_rss_mb(server.pid):.0f} |",
                flush=True,
            )
    finally:
        server.terminate()
        try:
            server.wait(timeout=20)
        except subprocess.TimeoutExpired:
            server.kill()
        log.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
