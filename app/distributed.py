"""Ray: run independent, seeded jobs (grasp chunks, benchmark runs) as Ray tasks.

The one module that imports ``ray``, and only inside its functions: without ``--ray`` nothing
here is imported and the local process pools stay the default.

:func:`ray_map` submits ``fn(*job)`` for each job as a task that asks for one CPU and pins torch
and OMP to one thread, keeps at most one task per CPU of the cluster in flight (so the object
store holds at most that many results), and yields ``(job index, result)`` in the order the
tasks finish. The caller (the driver) writes each result as it arrives, so an interrupted run
resumes from what is on disk; a task whose worker dies is retried by Ray (``max_retries``); a
task that raises is not (the jobs are pure functions of their inputs: it would raise again).

Where Ray runs (:class:`RayConfig`): ``address=None`` joins a Ray started on this machine with
``ray start --head`` or else starts a local one with ``num_cpus`` CPUs; ``address="HOST:PORT"``
(or ``ray://HOST:PORT``) joins that cluster, after a TCP check bounded by
``connect_timeout_s`` so that a wrong address fails fast with a one-line message.
Ray's dashboard and usage statistics are off; a local start keeps token authentication on with
a token held in this process's environment (nothing written under ``~/.ray``).
"""

from __future__ import annotations

import argparse
import logging
import os
import secrets
import socket
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from app.errors import PnpError

__all__ = ["RayConfig", "RayConnectError", "add_ray_argument", "ray_map", "ray_session"]

#: Environment of every task: one OMP / MKL thread (torch is pinned inside the task too).
TASK_ENV: dict[str, str] = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


class RayConnectError(PnpError):
    """No Ray cluster could be reached at the given ``--ray`` address."""


@dataclass(frozen=True)
class RayConfig:
    """Where and how the tasks run.

    Attributes:
        address: None: join the Ray started on this machine (``ray start --head``) or start a
            local one; ``"HOST:PORT"``, ``"ray://HOST:PORT"`` or ``"auto"``: join that cluster.
        num_cpus: CPUs of a local start (None: every core of this machine).
        max_retries: times a task is resubmitted after its worker died.
        connect_timeout_s: bound on the TCP check of ``address``.
    """

    address: str | None = None
    num_cpus: int | None = None
    max_retries: int = 3
    connect_timeout_s: float = 5.0

    @classmethod
    def from_flag(cls, value: str | None) -> RayConfig | None:
        """The config of a ``--ray`` value: None (no flag) -> None, ``""`` (``--ray`` alone)
        -> this machine's Ray, ``"HOST:PORT"`` -> that cluster."""
        if value is None:
            return None
        return cls(address=value.strip() or None)

    def validate(self) -> None:
        if self.num_cpus is not None and self.num_cpus < 1:
            raise PnpError(f"--ray: num_cpus must be >= 1, got {self.num_cpus}")
        if self.max_retries < 0:
            raise PnpError(f"--ray: max_retries must be >= 0, got {self.max_retries}")

    def check(self) -> None:
        """Validate, and check that ``address`` (if any) answers, before anything is written.

        Raises:
            RayConnectError: a malformed or unreachable address.
        """
        self.validate()
        if self.address is not None:
            _check_reachable(self.address, self.connect_timeout_s)


def add_ray_argument(parser: argparse.ArgumentParser, what: str) -> None:
    """Add ``--ray [ADDRESS]`` to a command's parser (read it with :meth:`RayConfig.from_flag`)."""
    parser.add_argument(
        "--ray",
        nargs="?",
        const="",
        default=None,
        metavar="ADDRESS",
        help=f"run the {what} as Ray tasks: alone, on the Ray of this machine (`ray start "
        "--head`, else a local one with --workers CPUs); HOST:PORT: on that cluster",
    )


def _host_port(address: str) -> tuple[str, int] | None:
    """``(host, port)`` of ``HOST:PORT`` / ``ray://HOST:PORT``; None for ``auto``."""
    a = address.strip()
    if a == "auto":
        return None
    for prefix in ("ray://", "http://", "https://"):
        if a.startswith(prefix):
            a = a[len(prefix) :]
    host, sep, port = a.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise RayConnectError(
            f"--ray: {address!r} is not an address; give HOST:PORT (e.g. 10.0.0.5:6379, the "
            "head's `ray start --head` port) or ray://HOST:10001"
        )
    return host.strip("[]"), int(port)


def _check_reachable(address: str, timeout_s: float) -> None:
    hp = _host_port(address)
    if hp is None:
        return
    try:
        with socket.create_connection(hp, timeout=timeout_s):
            pass
    except OSError as e:
        why = "timed out" if isinstance(e, TimeoutError) else (e.strerror or str(e))
        raise RayConnectError(
            f"--ray: no Ray cluster at {address} ({why} after at most {timeout_s:g} s); start "
            "one with `ray start --head` there, or give `--ray` alone for a local Ray"
        ) from None


def _project_root() -> str:
    """The folder holding this ``app`` package (first on the tasks' ``PYTHONPATH``)."""
    return str(Path(__file__).resolve().parent.parent)


def _runtime_env() -> dict[str, Any]:
    path = [_project_root(), *filter(None, os.environ.get("PYTHONPATH", "").split(os.pathsep))]
    return {"env_vars": {**TASK_ENV, "PYTHONPATH": os.pathsep.join(dict.fromkeys(path))}}


def _local_cluster_address() -> str | None:
    """The address of a Ray on this machine to join: ``RAY_ADDRESS``, or the one the last
    ``ray start`` recorded (``ray_current_cluster`` in Ray's temp folder); None: none."""
    if os.environ.get("RAY_ADDRESS"):
        return os.environ["RAY_ADDRESS"]
    root = Path(os.environ.get("RAY_TMPDIR") or "/tmp") / "ray" / "ray_current_cluster"
    try:
        return root.read_text().strip() or None
    except OSError:
        return None


def _connect(config: RayConfig) -> bool:
    """Connect this process to Ray; True when it started (and must shut down) the session."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    local_start = config.address is None and _local_cluster_address() is None
    if local_start and "RAY_AUTH_MODE" not in os.environ and "ray" not in sys.modules:
        # token authentication as Ray's default, but with the token in this process's
        # environment (inherited by the processes Ray starts) instead of ~/.ray/auth_token;
        # set before ray is imported, which reads the mode once
        os.environ["RAY_AUTH_MODE"] = "token"
        if "RAY_AUTH_TOKEN" not in os.environ and "RAY_AUTH_TOKEN_PATH" not in os.environ:
            os.environ["RAY_AUTH_TOKEN"] = secrets.token_hex(32)
    if config.address is not None:
        _check_reachable(config.address, config.connect_timeout_s)
    import ray

    if ray.is_initialized():
        return False
    kw: dict[str, Any] = {
        "include_dashboard": False,
        "logging_level": logging.WARNING,
        "log_to_driver": True,
        "runtime_env": _runtime_env(),
    }
    if config.address is not None:
        try:
            ray.init(address=config.address, **kw)
        except (ConnectionError, RuntimeError, TimeoutError, ValueError) as e:
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise RayConnectError(
                f"--ray: cannot join the Ray cluster at {config.address}: {first}"
            ) from None
    elif not local_start:  # a Ray started here with `ray start --head`
        ray.init(address="auto", **kw)
    else:
        ray.init(num_cpus=config.num_cpus, **kw)
    return True


@contextmanager
def ray_session(config: RayConfig | None = None) -> Iterator[None]:
    """Keep one Ray connection open around several :func:`ray_map` calls (they reuse it);
    shut it down at the end when this call started it."""
    config = config or RayConfig()
    config.validate()
    started = _connect(config)
    try:
        yield
    finally:
        if started:
            import ray

            ray.shutdown()


def _pinned(fn: Callable[..., Any], args: tuple) -> Any:
    """The task body: one torch thread, then ``fn(*args)``."""
    for k, v in TASK_ENV.items():
        os.environ[k] = v
    import torch

    torch.set_num_threads(1)
    return fn(*args)


def ray_map(
    fn: Callable[..., Any], jobs: Sequence[tuple], config: RayConfig | None = None
) -> Iterator[tuple[int, Any]]:
    """Run ``fn(*jobs[i])`` for every ``i`` as Ray tasks; yield ``(i, result)`` as they finish.

    ``fn`` must be a module-level function (workers import it by name). At most one task per
    CPU of the cluster is in flight; the next is submitted when one finishes. Closing the
    generator early (an exception in the caller, Ctrl-C) cancels the tasks still in flight and
    shuts Ray down when this call started it.

    Raises:
        RayConnectError: no cluster at ``config.address``.
        Exception: what ``fn`` raised in a task (re-raised here, with Ray's task context).
    """
    config = config or RayConfig()
    config.validate()
    if not jobs:
        return
    started = _connect(config)
    import ray

    remote = ray.remote(num_cpus=1, max_retries=config.max_retries, retry_exceptions=False)(_pinned)
    limit = max(1, int(ray.cluster_resources().get("CPU", 1)))
    in_flight: dict[Any, int] = {}
    todo = iter(range(len(jobs)))
    try:
        for i in todo:
            in_flight[remote.remote(fn, tuple(jobs[i]))] = i
            if len(in_flight) >= limit:
                break
        while in_flight:
            ready, _ = ray.wait(list(in_flight), num_returns=1)
            ref = ready[0]
            i = in_flight.pop(ref)
            try:
                result = ray.get(ref)
            except ray.exceptions.RayTaskError as e:
                if isinstance(e.cause, PnpError):  # a user error: its one-line message
                    raise e.cause from None
                raise e.as_instanceof_cause() from None
            del ref, ready  # the driver holds the result now; the store may drop the object
            nxt = next(todo, None)
            if nxt is not None:
                in_flight[remote.remote(fn, tuple(jobs[nxt]))] = nxt
            yield i, result
    finally:
        for ref in in_flight:
            ray.cancel(ref, force=True)
        in_flight.clear()
        if started:
            ray.shutdown()
