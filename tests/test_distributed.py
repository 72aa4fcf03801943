"""Ray tasks (app.distributed): the same grasp chunks and benchmark runs as the local pool, a
killed run resumed on Ray, a dead worker's task retried, a wrong --ray address refused."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from app.cli import main as pnp_main
from app.distributed import RayConfig, RayConnectError, ray_map, ray_session
from app.sim.grasp_dataset import DatasetConfig, generate_dataset, load_dataset

ROOT = Path(__file__).resolve().parent.parent
OBJECTS = ("cracker_box", "tomato_soup_can")
# 12 chunks of 2 trials (one view each): enough chunks that a run can be killed while some are
# on disk; the settings of `pnp grasp gen --chunk 2 --objects ... --heldout tomato_soup_can`
TINY = DatasetConfig(objects=OBJECTS, heldout_objects=("tomato_soup_can",), chunk_trials=2)
N_TRIALS, SEED = 24, 5
#: run-record fields that are wall-clock timings (everything else must be equal)
TIMING_KEYS = {
    "timings",
    "plan_time_s",
    "time_s",
    "first_iterate_s",
    "wall_s",
    "wall_time_s",
    "real_time_factor",
    "median_plan_time_s",
}


@pytest.fixture(scope="module")
def ray_cpus2():
    """One local Ray with 2 CPUs for the whole module (ray_map calls reuse it)."""
    with ray_session(RayConfig(num_cpus=2)):
        yield


@pytest.fixture(scope="module")
def pool_dataset(tmp_path_factory) -> Path:
    """The reference: the local process pool, 2 workers."""
    out = tmp_path_factory.mktemp("pool") / "grasps"
    generate_dataset(out, N_TRIALS, workers=2, seed=SEED, config=TINY, progress=False)
    return out


def _chunks(out: Path) -> list[Path]:
    return sorted((out / "chunks").glob("chunk_*.npz"))


def _assert_same_arrays(a: Path, b: Path, skip: tuple[str, ...] = ("wall_s",)) -> None:
    """Every array of two .npz files equal, bit for bit, except the timings in ``skip`` (the
    files' bytes differ only by those and the zip members' write times)."""
    with np.load(a) as za, np.load(b) as zb:
        assert za.files == zb.files
        for k in za.files:
            if k in skip:
                assert za[k].shape == zb[k].shape, k
                continue
            x, y = za[k], zb[k]
            assert x.dtype == y.dtype and x.shape == y.shape, k
            assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), f"{a.name}: {k} differs"


def test_ray_chunks_equal_the_local_pool(ray_cpus2, pool_dataset, tmp_path) -> None:
    out = tmp_path / "grasps"
    s = generate_dataset(
        out, N_TRIALS, workers=2, seed=SEED, config=TINY, progress=False, ray=RayConfig()
    )
    assert s.n_trials == N_TRIALS and s.chunks_total == 12 and s.chunks_skipped == 0
    ref = _chunks(pool_dataset)
    got = _chunks(out)
    assert [p.name for p in got] == [p.name for p in ref] and len(got) == 12
    for a, b in zip(ref, got, strict=True):
        _assert_same_arrays(a, b)
    _assert_same_arrays(pool_dataset / "grasps.npz", out / "grasps.npz")
    assert not list((out / "chunks").glob(".*"))  # no temporary file left behind


def test_a_killed_ray_run_resumes_on_ray(ray_cpus2, pool_dataset, tmp_path) -> None:
    out = tmp_path / "grasps"
    argv = [
        sys.executable,
        "-m",
        "app.cli",
        "grasp",
        "gen",
        "--out",
        str(out),
        "--trials",
        str(N_TRIALS),
        "--chunk",
        "2",
        "--seed",
        str(SEED),
        "--objects",
        ",".join(OBJECTS),
        "--heldout",
        "tomato_soup_can",
        "--workers",
        "2",
        "--ray",
        "--no-progress",
    ]
    # its own process group: the driver and the Ray it starts are killed together
    proc = subprocess.Popen(
        argv,
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=True,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    try:
        deadline = time.monotonic() + 150
        while not _chunks(out) and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        proc.stderr.close()
    before = {p.name: p.stat().st_mtime_ns for p in _chunks(out)}
    assert 1 <= len(before) < 12, before
    assert not (out / "grasps.npz").exists()

    s = generate_dataset(
        out, N_TRIALS, workers=2, seed=SEED, config=TINY, progress=False, ray=RayConfig()
    )
    assert s.chunks_total == 12 and s.chunks_skipped >= len(before)
    after = _chunks(out)
    assert [p.name for p in after] == [f"chunk_{i:05d}.npz" for i in range(12)]
    for p in after:  # what was on disk was kept, not written again
        if p.name in before:
            assert p.stat().st_mtime_ns == before[p.name]
    for a, b in zip(_chunks(pool_dataset), after, strict=True):
        _assert_same_arrays(a, b)
    d, ref = load_dataset(out), load_dataset(pool_dataset)
    assert len(d["label"]) == N_TRIALS
    for k in ("label", "reason", "view_index", "view_object", "T_world_palm", "theta"):
        assert np.array_equal(d[k], ref[k]), k


def test_a_dead_workers_task_is_retried(ray_cpus2, tmp_path) -> None:
    marker = str(tmp_path / "marker")

    def die_once(marker: str, x: int) -> int:  # nested: Ray ships it by value
        """Kill the worker process on the first call (the marker file does not exist yet)."""
        import os
        from pathlib import Path

        m = Path(marker)
        if not m.exists():
            m.write_text("died")
            os._exit(1)
        return 10 * x

    got = dict(ray_map(die_once, [(marker, i) for i in range(3)], RayConfig(max_retries=2)))
    assert got == {0: 0, 1: 10, 2: 20}
    assert Path(marker).read_text() == "died"


def _time_span():
    def time_span(seconds: float) -> tuple[float, float]:  # nested: Ray ships it by value
        import time

        t0 = time.time()
        time.sleep(seconds)
        return t0, time.time()

    return time_span


class _Jobs(Sequence):
    """Jobs that count how many were taken (``ray_map`` takes a job when it submits it)."""

    def __init__(self, n: int) -> None:
        self.n, self.taken = n, 0

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i):
        self.taken += 1
        return (0.2,)


def test_ray_map_keeps_at_most_one_task_per_cpu_in_flight(ray_cpus2) -> None:
    jobs = _Jobs(7)
    seen = []
    for i, _span in ray_map(_time_span(), jobs):
        # when a result arrives, at most 2 (the CPUs) were submitted beyond those yielded
        # before it, and the one that replaced it
        assert jobs.taken <= len(seen) + 1 + 2
        seen.append(i)
    assert sorted(seen) == list(range(7)) and jobs.taken == 7


def _strip_timings(d):
    if isinstance(d, dict):
        return {k: _strip_timings(v) for k, v in d.items() if k not in TIMING_KEYS}
    if isinstance(d, list):
        return [_strip_timings(v) for v in d]
    return d


def test_a_two_scene_benchmark_on_ray_equals_the_local_one(
    ray_cpus2, tmp_path, monkeypatch
) -> None:
    from app.bench.runner import BenchConfig, default_weights_path, run_benchmark, write_scenes
    from app.bench.scenes import generate_scenes
    from app.planning.optim import ALConfig, LBFGSConfig
    from app.planning.planner import PlannerConfig

    if not default_weights_path().is_file():
        import torch

        from app.planning.grasp_model import GraspModel

        torch.manual_seed(0)
        weights = tmp_path / "untrained.pt"
        GraspModel().save(weights)
    else:
        weights = default_weights_path()
    planner = PlannerConfig(
        n_starts=8,
        n_grasp_samples=128,
        al=ALConfig(outer_iterations=2, inner=LBFGSConfig(max_iterations=5)),
    )
    paths = write_scenes(generate_scenes(2, seed=0), tmp_path / "scenes")
    base = BenchConfig(
        methods=("joint", "sequential"),
        workers=2,
        weights=weights,
        planner=planner,
        progress=False,
    )
    local = run_benchmark(paths, tmp_path / "local", base)
    on_ray = run_benchmark(paths, tmp_path / "ray", replace(base, ray=RayConfig()))
    assert local.runs_run == on_ray.runs_run == 4
    files = sorted(p.name for p in (tmp_path / "local" / "runs").glob("*.json"))
    assert files == sorted(p.name for p in (tmp_path / "ray" / "runs").glob("*.json"))
    assert len(files) == 4
    for name in files:
        a = json.loads((tmp_path / "local" / "runs" / name).read_text())
        b = json.loads((tmp_path / "ray" / "runs" / name).read_text())
        assert _strip_timings(a) == _strip_timings(b), name
    # a node that does not see the driver's scene file runs the text the task carries
    from app.bench.runner import run_shipped

    name = files[0]
    a = json.loads((tmp_path / "local" / "runs" / name).read_text())
    elsewhere = str(tmp_path / "not-on-this-node" / Path(a["scene_file"]).name)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "node-tmp"))
    (tmp_path / "node-tmp").mkdir()
    rec = run_shipped(elsewhere, Path(a["scene_file"]).read_text(), a["method"], base)
    rec = json.loads(json.dumps(rec))  # as stored
    assert rec["scene_file"] == elsewhere
    assert _strip_timings({**rec, "scene_file": a["scene_file"]}) == _strip_timings(a)
    assert not (tmp_path / "not-on-this-node").exists()
    assert not list((tmp_path / "node-tmp").iterdir())  # the copy is removed after the run
    sa = json.loads((tmp_path / "local" / "summary.json").read_text())
    sb = json.loads((tmp_path / "ray" / "summary.json").read_text())
    assert _strip_timings(sa["methods"]) == _strip_timings(sb["methods"])


def test_an_unreachable_ray_address_is_one_clear_line(tmp_path, capsys) -> None:
    import socket

    with socket.socket() as s:  # a port that nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"127.0.0.1:{port}"
    with pytest.raises(RayConnectError, match=r"--ray: no Ray cluster at 127\.0\.0\.1"):
        list(ray_map(_time_span(), [(0.0,)], RayConfig(address=address)))
    t0 = time.monotonic()
    argv = ["grasp", "gen", "--out", str(tmp_path / "g"), "--trials", "2", "--no-progress"]
    code = pnp_main([*argv, "--ray", address])
    err = capsys.readouterr().err.strip()
    assert code == 2 and time.monotonic() - t0 < 10
    assert err.startswith("error: --ray: no Ray cluster at " + address)
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "g").exists()  # refused before anything was written
    bench = ["bench", "--generate", "1", "--out", str(tmp_path / "b"), "--ray", address]
    assert pnp_main(bench) == 2
    assert capsys.readouterr().err.startswith("error: --ray: no Ray cluster at " + address)
    assert not (tmp_path / "b").exists()
    assert pnp_main([*argv, "--ray", "no-port-here"]) == 2
    assert "--ray: 'no-port-here' is not an address" in capsys.readouterr().err


def test_ray_is_imported_by_one_module_and_only_when_asked_for() -> None:
    import re

    pattern = re.compile(r"^\s*(import ray\b|from ray\b)", re.MULTILINE)
    importers = sorted(
        str(p.relative_to(ROOT))
        for folder in ("app", "tests", "scripts")
        for p in (ROOT / folder).rglob("*.py")
        if pattern.search(p.read_text(encoding="utf-8"))
    )
    assert importers == ["app/distributed.py"]
    # the CLI with both commands' parsers and the modules that can use Ray: no ray imported
    code = (
        "import sys, app.cli, app.sim.grasp_dataset, app.bench.runner, app.distributed;"
        "app.cli.build_parser().parse_args(['grasp', 'gen', '--out', 'x', '--trials', '1', "
        "'--ray']); print('ray' in sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "False"
