"""Many operators: eight Server-Sent Event clients on one plan while it streams, each over its own
HTTP connection to the live server, each receives the complete stream (every iterate in order,
then the result), the same events as the others."""

from __future__ import annotations

import json
import threading

import httpx


def _read_stream(url: str, out: list, errors: list, started: threading.Barrier) -> None:
    try:
        with httpx.Client(timeout=httpx.Timeout(300.0, connect=20.0)) as c:
            started.wait(timeout=60)
            with c.stream("GET", url) as r:
                assert r.status_code == 200, r.status_code
                event, ident = None, None
                for line in r.iter_lines():
                    if line.startswith("id: "):
                        ident = int(line[4:])
                    elif line.startswith("event: "):
                        event = line[7:]
                    elif line.startswith("data: "):
                        out.append((ident, event, json.loads(line[6:])))
    except Exception as exc:  # reported by the test
        errors.append(repr(exc))


def test_eight_clients_each_receive_the_whole_stream(live_server, idle):
    r = httpx.post(f"{live_server}/api/plans", json={"method": "joint"}, timeout=30)
    assert r.status_code == 202, r.text
    pid = r.json()["id"]
    url = f"{live_server}/api/plans/{pid}/events"
    streams: list[list] = [[] for _ in range(8)]
    errors: list[str] = []
    started = threading.Barrier(8)
    threads = [
        threading.Thread(target=_read_stream, args=(url, s, errors, started)) for s in streams
    ]
    for t in threads:
        t.start()
    # An API poller alongside them.
    polls = 0
    while any(t.is_alive() for t in threads):
        assert httpx.get(f"{live_server}/api/plans/{pid}", timeout=30).status_code == 200
        polls += 1
        for t in threads:
            t.join(timeout=0.2)
    assert not errors, errors
    final = httpx.get(f"{live_server}/api/plans/{pid}", timeout=30).json()
    assert final["status"] == "done", final["status"]
    for s in streams:
        ids = [i for i, _, _ in s]
        kinds = [e for _, e, _ in s]
        assert ids == list(range(len(s))), ids[:20]  # from the first event on, none missing
        assert kinds[-1] == "result" and kinds.count("iterate") == final["n_iterates"]
        assert [d for _, _, d in s] == [d for _, _, d in streams[0]]
    assert polls >= 1
