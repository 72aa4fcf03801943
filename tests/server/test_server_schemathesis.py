"""schemathesis over the live app's OpenAPI: generated requests to every endpoint never get a
5xx (bounded: a few dozen examples per operation)."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path


def test_no_server_errors(live_server, idle):
    st = Path(sys.executable).parent / "schemathesis"
    exe = str(st) if st.exists() else shutil.which("schemathesis")
    assert exe, "schemathesis is part of the test dependencies"
    try:
        proc = subprocess.run(
            [
                exe,
                "run",
                f"{live_server}/openapi.json",
                "--checks",
                "not_a_server_error",
                "--phases",
                "examples,coverage,fuzzing",
                "--max-examples",
                "25",
                "--request-timeout",
                "20",
                "--generation-deterministic",
                "--no-color",
            ],
            capture_output=True,
            text=True,
            timeout=240,
        )
    finally:
        # Leave the shared session as the other tests expect it.
        job = idle.latest_plan()
        if job is not None and not job.finished:
            idle.cancel_plan(job.id)
        if idle.scene.name != "clutter-5-a":
            idle.load_scene("clutter-5-a")
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
    m = re.search(r"(\d+) generated, (\d+) passed", proc.stdout)
    assert m, proc.stdout[-3000:]
    generated, passed = int(m.group(1)), int(m.group(2))
    assert generated >= 14 * 10 and passed == generated, proc.stdout[-3000:]
    assert "Operations:       14 selected" in proc.stdout or "Tested: 14" in proc.stdout
