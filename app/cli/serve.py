"""`cagenet serve`: the HTTP service (SPEC §7) with the store's default model."""

from __future__ import annotations

import argparse
import errno
import os
import socket
from typing import Any

from app.cli.common import int_at_least
from app.errors import InvalidInputError


def register(sub: Any) -> None:
    serve = sub.add_parser("serve", help="run the HTTP service (settings: CAGENET_* variables)")
    serve.add_argument("--host", default=None, help="bind address (default: $CAGENET_HOST or 127.0.0.1)")
    serve.add_argument("--port", type=int_at_least(0), default=None, help="default: $CAGENET_PORT or 8000")
    serve.add_argument("--workers", type=int_at_least(1), default=None, help="worker processes (default 1)")
    serve.add_argument(
        "--store", default=None, metavar="PATH", help="model store (default: $CAGENET_STORE or ./model_store)"
    )
    serve.add_argument(
        "--log-level", default="info", choices=["critical", "error", "warning", "info", "debug"]
    )
    serve.set_defaults(run=run)


def _check_port_free(host: str, port: int) -> None:
    # uvicorn logs a busy port and exits 1 after the workers started; say it plainly instead
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind((host, port))
        except OSError as error:
            if error.errno == errno.EADDRINUSE:
                raise InvalidInputError(
                    f"port {port} on {host} is in use: pick another with --port"
                ) from None
            raise InvalidInputError(f"cannot bind {host}:{port}: {error.strerror}") from None


def run(args: argparse.Namespace) -> int:
    import uvicorn
    from pydantic import ValidationError

    from app.api.settings import Settings

    # The flags become the settings' variables so that every worker process reads the same ones.
    for flag, variable in (("host", "HOST"), ("port", "PORT"), ("workers", "WORKERS"), ("store", "STORE")):
        value = getattr(args, flag)
        if value is not None:
            os.environ[f"CAGENET_{variable}"] = str(value)
    try:
        settings = Settings()
    except ValidationError as error:
        first = error.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        raise InvalidInputError(f"setting CAGENET_{where.upper()}: {first['msg']}") from None
    if not (settings.store / "versions").is_dir():
        raise InvalidInputError(f"no model store at {settings.store}: pass --store or set CAGENET_STORE")
    if settings.port != 0:
        _check_port_free(settings.host, settings.port)
    uvicorn.run(
        "app.api:create_app",
        factory=True,
        host=settings.host,
        port=settings.port,
        workers=settings.workers,
        log_level=args.log_level,
        proxy_headers=False,
        timeout_keep_alive=5,
    )
    return 0
