"""`cagenet serve`: the HTTP service (SPEC §7) with the store's default model."""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
from types import FrameType
from typing import Any

from app.cli.common import int_at_least
from app.errors import InvalidInputError
from app.ports import check_port_free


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
    serve.add_argument(
        "--viewer",
        action="store_true",
        help="also run the live 3-D viewer in this process (on $CAGENET_VIEWER_HOST:$CAGENET_VIEWER_PORT, "
        "default 127.0.0.1:8080); needs --workers 1",
    )
    serve.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import uvicorn
    from pydantic import ValidationError

    from app.api.settings import Settings
    from app.api.threads import apply_thread_budget

    # glibc gives each of the thread pool's threads its own malloc arena, so a burst of concurrent
    # requests leaves a worker's RSS hundreds of MB above what it uses; two arenas keep it near its
    # working set. Worker processes read it at start (the serving process itself started already).
    os.environ.setdefault("MALLOC_ARENA_MAX", "2")
    # The mmap and trim thresholds are set in each worker when it starts (app/api/heap.py,
    # keep_freed_heap): freed memory stays for the next request, and the idle trims give it back.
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
    apply_thread_budget(settings.workers)  # before uvicorn spawns the workers, which read it at start
    if settings.port != 0:
        check_port_free(
            settings.host, settings.port, what="service", hint="pick another with --port (or CAGENET_PORT)"
        )
    viewer = _start_viewer(settings) if getattr(args, "viewer", False) else None
    # uvicorn re-raises the signal that stopped it once it is done, under the handlers it found: with
    # the default one a single-process service would die of its SIGTERM (exit -15) after draining, and
    # skip stopping the viewer. This one ends the process through the `finally` below, with exit 0, and
    # also stops a service that is still starting, before uvicorn listens for signals itself.
    previous = {sig: signal.signal(sig, _exit_cleanly) for sig in (signal.SIGINT, signal.SIGTERM)}
    options: dict[str, Any] = {
        "factory": True,
        "host": settings.host,
        "port": settings.port,
        "workers": settings.workers,
        "log_level": args.log_level,
        "proxy_headers": False,
        "timeout_keep_alive": 5,
        "http": "app.api.teardown:StagedCloseProtocol",  # answers before the body end in stages
        "timeout_graceful_shutdown": settings.graceful_shutdown_s,
    }
    try:
        if settings.workers == 1:
            uvicorn.run("app.api:create_app", **options)
        else:
            _supervise(uvicorn.Config("app.api:create_app", **options))
    finally:
        if viewer is not None:
            viewer.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0


def _exit_cleanly(signum: int, _: FrameType | None) -> None:
    raise SystemExit(0)


def _supervise(config: Any) -> None:
    """What ``uvicorn.run`` does with several workers, with two changes.

    Each worker listens on a socket of its own (``app/cli/reuseport.py``), so that connections opened
    together spread over the workers instead of all going to whichever accepts first.

    The supervisor's socket closes when the workers are told to stop. uvicorn's keeps its copy open
    until it exits: the port then still accepts connections that no worker will ever take, so a
    client hangs (and is reset at the end) instead of being refused and trying another replica.
    """
    from uvicorn.config import STARTUP_FAILURE
    from uvicorn.supervisors import Multiprocess

    from app.cli.reuseport import bind_shared_port, reuseport_available

    class Supervisor(Multiprocess):
        def terminate_all(self) -> None:
            for sock in self.sockets:
                sock.close()
            super().terminate_all()

    if reuseport_available() and config.uds is None and config.fd is None:
        try:
            sock = bind_shared_port(config.host, config.port, scheme="https" if config.is_ssl else "http")
        except OSError as error:
            logging.getLogger("uvicorn.error").error(error)
            sys.exit(STARTUP_FAILURE)
    else:
        sock = config.bind_socket()
    Supervisor(config, sockets=[sock]).run()


def _start_viewer(settings: Any) -> Any:
    """The live viewer in a thread of this process, following the results the service writes to its
    shared results folder; the web page links to it (CAGENET_VIEWER_URL, unless set)."""
    from app.cli.viewer import make_viewer

    if settings.workers != 1:
        raise InvalidInputError(
            "--viewer runs the viewer inside the serving process: use --workers 1, or run "
            "`cagenet viewer` beside a multi-worker service (it follows the same results folder)"
        )
    viewer = make_viewer(settings, settings.viewer_host, settings.viewer_port)
    viewer.start()  # a busy viewer port is a one-line error (exit 2) before the service starts
    os.environ.setdefault("CAGENET_VIEWER_URL", viewer.url)
    print(f"cagenet viewer on {viewer.url}", file=sys.stderr, flush=True)
    return viewer
