"""schemathesis over the live app's OpenAPI: every check (server errors, status codes, content
types, response schemas, schema-valid data accepted, schema-invalid data rejected, unsupported
methods, ...) in every phase (examples, coverage, fuzzing, and the stateful phase that follows the
OpenAPI links from a started plan to the operations on it), at least 1000 generated requests,
zero failures."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

#: Generated cases per operation in the fuzzing phase (the coverage and stateful phases add
#: theirs): enough for >= 1000 requests over the 21 operations.
MAX_EXAMPLES = 40


def test_the_api_keeps_its_contract(live_server, idle, tmp_path):
    st = Path(sys.executable).parent / "schemathesis"
    exe = str(st) if st.exists() else shutil.which("schemathesis")
    assert exe, "schemathesis is part of the test dependencies"
    report = tmp_path / "report.json"
    try:
        proc = subprocess.run(
            [
                exe,
                "run",
                f"{live_server}/openapi.json",
                "--checks",
                "all",
                "--phases",
                "examples,coverage,fuzzing,stateful",
                "--max-examples",
                str(MAX_EXAMPLES),
                "--request-timeout",
                "120",
                "--workers",
                "1",
                "--seed",
                "0",
                "--generation-deterministic",
                "--no-shrink",
                "--no-color",
                "--report",
                "json",
                "--report-json-path",
                str(report),
            ],
            capture_output=True,
            text=True,
            timeout=600,
            cwd=tmp_path,
        )
    finally:
        # Leave the shared session as the other tests expect it.
        jobs = [j for j in (idle.latest_plan(), idle.latest_sequence()) if j is not None]
        for job in jobs:
            if not job.finished:
                job.cancel_requested.set()
        t0 = time.monotonic()
        while idle.committing and time.monotonic() - t0 < 120:
            time.sleep(0.2)
        while any(not j.finished for j in jobs) and time.monotonic() - t0 < 120:
            time.sleep(0.2)
        idle.load_scene("clutter-5-a")  # the scene as loaded: its own pick and target
        t = idle.target  # ... and the default alpha (the fuzzer sets any alpha > 0)
        idle.set_target(t.x, t.y, t.yaw, alpha=1.0)
    out = proc.stdout
    assert proc.returncode == 0, out[-6000:] + proc.stderr[-2000:]
    m = re.search(r"(\d+) generated, (\d+) passed", out)
    assert m, out[-3000:]
    generated, passed = int(m.group(1)), int(m.group(2))
    assert generated >= 1000 and passed == generated, out[-3000:]
    # Every operation of the schema was tested.
    import httpx

    paths = httpx.get(f"{live_server}/openapi.json").json()["paths"]
    n_ops = sum(len(ops) for ops in paths.values())
    assert f"Tested: {n_ops}" in out, (n_ops, out[-3000:])
    # Every phase ran, the stateful one included.
    # (the examples phase has nothing to run where the schema gives no examples)
    assert "❌ Examples" not in out and "🚫 Examples" not in out, out[-3000:]
    for phase in ("Coverage", "Fuzzing", "Stateful"):
        assert f"✅ {phase}" in out, (phase, out[-3000:])
    if report.is_file():
        doc = json.loads(report.read_text())
        assert not doc.get("failures"), doc.get("failures")
