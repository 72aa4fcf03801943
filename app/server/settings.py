"""Settings of ``pnp serve``: flags and ``PNP_*`` environment variables (pydantic-settings).

Flags win over the environment (``pnp serve --port 9000`` beats ``PNP_PORT=8001``). A server that
listens beyond localhost must have a ``token`` (``PNP_TOKEN``); :func:`check_settings` refuses
to start otherwise.
"""

from __future__ import annotations

import ipaddress
from pathlib import Path
from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from app.errors import InputError

__all__ = ["ServerSettings", "check_settings", "is_local_host"]

#: Where the history database lives unless ``PNP_DB`` says otherwise.
DEFAULT_DB = Path(".cache") / "pnp_history.sqlite3"


class ServerSettings(BaseSettings):
    """Everything ``pnp serve`` can be told (environment prefix ``PNP_``).

    Attributes:
        host, port: where the HTTP API and the operator page listen.
        viser_host, viser_port: where the viser 3-D view listens (``viser_host`` defaults to
            ``host``); ``viser``: False runs without the 3-D view (tests, headless use).
        scene: the scene loaded at start-up (a shipped name).
        seed: render seed of simulated scenes.
        db: the SQLite history file.
        token: the bearer token commits need (required when listening beyond localhost).
        driver: ``sim`` (SimulatedRobotDriver, SAPIEN) or ``file`` (TrajectoryFileDriver).
        driver_out: output folder of the ``file`` driver.
        driver_speed: simulated seconds per wall second of the ``sim`` driver (0: as fast as
            the CPU allows).
        weights: grasp-model weights (default: the shipped ones).
        allow_untrained: plan with an untrained grasp model when the weights are missing.
        n_starts, outer_iterations, inner_iterations, grasp_samples: planner size.
        warmup: run a tiny plan at start-up so that the first request is fast.
    """

    model_config = SettingsConfigDict(env_prefix="PNP_", frozen=True, extra="ignore")

    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    viser_host: str | None = None
    viser_port: int = Field(8080, ge=0, le=65535)
    viser: bool = True
    scene: str = "clutter-5-a"
    seed: int = 0
    db: Path = DEFAULT_DB
    token: str | None = None
    driver: Literal["sim", "file"] = "sim"
    driver_out: Path = Path(".cache") / "driver_out"
    driver_speed: float = Field(4.0, ge=0)
    weights: Path | None = None
    allow_untrained: bool = False
    n_starts: int = Field(32, ge=1)
    outer_iterations: int = Field(4, ge=1)
    inner_iterations: int = Field(12, ge=1)
    grasp_samples: int = Field(512, ge=8)
    warmup: bool = True

    @property
    def local(self) -> bool:
        """True when both servers listen on loopback addresses only."""
        return is_local_host(self.host) and is_local_host(self.viser_host or self.host)


def is_local_host(host: str) -> bool:
    """Whether ``host`` is a loopback address or ``localhost`` (not ``0.0.0.0``)."""
    if host.strip().lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip()).is_loopback
    except ValueError:
        return False


def check_settings(settings: ServerSettings) -> None:
    """Refuse settings the server must not start with.

    Raises:
        InputError: ``token`` when listening beyond localhost without one.
    """
    if not settings.local and not (settings.token and settings.token.strip()):
        raise InputError(
            "token",
            f"the server would listen on {settings.host!r} (beyond localhost) without a token: "
            "set PNP_TOKEN (or --token) so that commits to the robot need it, or listen on "
            "127.0.0.1",
        )
