"""``pnp serve``: the planning workstation (HTTP API, operator page, 3-D view).

``pnp serve [--host 127.0.0.1] [--port 8000] [--viser-port 8080] [--scene NAME] [--token T]
[--db FILE] [--driver sim|file] [--no-viser] [--allow-untrained]``. Every flag also has a
``PNP_*`` environment variable (``PNP_PORT``, ``PNP_TOKEN``, ...); flags win.
"""

from __future__ import annotations

import argparse

__all__ = ["register", "settings_from_args"]


def settings_from_args(args: argparse.Namespace):
    """:class:`app.server.settings.ServerSettings` from the environment, overridden by flags."""
    from app.server.settings import ServerSettings

    given = {
        "host": args.host,
        "port": args.port,
        "viser_port": args.viser_port,
        "scene": args.scene,
        "token": args.token,
        "db": args.db,
        "driver": args.driver,
        "weights": args.weights,
        "seed": args.seed,
    }
    kw = {k: v for k, v in given.items() if v is not None}
    if args.no_viser:
        kw["viser"] = False
    if args.allow_untrained:
        kw["allow_untrained"] = True
    return ServerSettings(**kw)


def _cmd_serve(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from app.errors import InputError
    from app.server.main import serve

    try:
        settings = settings_from_args(args)
    except ValidationError as exc:
        e = exc.errors()[0]
        field = ".".join(str(p) for p in e.get("loc", ()))
        raise InputError(field, e.get("msg", "invalid")) from None
    return serve(settings)


def register(subparsers, parser_class: type[argparse.ArgumentParser] | None = None) -> None:
    """Add ``serve`` to ``pnp``'s subparsers."""
    p = subparsers.add_parser("serve", help="the planning workstation: API, page and 3-D view")
    p.add_argument("--host", default=None, help="listen address (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=None, help="HTTP port (default 8000)")
    p.add_argument("--viser-port", type=int, default=None, help="3-D view port (default 8080)")
    p.add_argument("--scene", default=None, help="scene loaded at start (default clutter-5-a)")
    p.add_argument("--token", default=None, help="commit token (needed beyond localhost)")
    p.add_argument("--db", default=None, help="history SQLite file (.cache/pnp_history.sqlite3)")
    p.add_argument("--driver", choices=("sim", "file"), default=None, help="robot driver")
    p.add_argument("--weights", default=None, help="grasp-model weights (.pt)")
    p.add_argument("--seed", type=int, default=None, help="render seed of simulated scenes")
    p.add_argument("--no-viser", action="store_true", help="run without the 3-D view")
    p.add_argument(
        "--allow-untrained",
        action="store_true",
        help="plan with an untrained grasp model when the weights are missing",
    )
    p.set_defaults(func=_cmd_serve)
