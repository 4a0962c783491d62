"""`cagenet viewer`: the live 3-D viewer (viser) of the latest results, with an image upload that runs
the core. Settings: CAGENET_VIEWER_HOST, CAGENET_VIEWER_PORT, CAGENET_OBJECT_HEIGHT_MM, CAGENET_STORE."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from pathlib import Path
from types import FrameType
from typing import Any

from app.cli.common import int_at_least
from app.errors import InvalidInputError


def register(sub: Any) -> None:
    p = sub.add_parser("viewer", help="run the live 3-D viewer of the gripper, pins and caging set")
    p.add_argument("--host", default=None, help="bind address (default: $CAGENET_VIEWER_HOST or 127.0.0.1)")
    p.add_argument("--port", type=int_at_least(0), default=None, help="default: $CAGENET_VIEWER_PORT or 8080")
    p.add_argument(
        "--store",
        default=None,
        metavar="PATH",
        help="model store for uploads with the learned method, whose service results the viewer "
        "follows (default: $CAGENET_STORE or ./model_store)",
    )
    p.add_argument(
        "--api",
        default=None,
        metavar="URL",
        help="a running service: uploads are posted to it and its results can be opened by id",
    )
    p.set_defaults(run=run)


def viewer_settings(args: argparse.Namespace) -> Any:
    """The service's settings (the viewer reads the same CAGENET_* variables), with the flags applied."""
    from pydantic import ValidationError

    from app.api.settings import Settings

    overrides: dict[str, Any] = {}
    if getattr(args, "store", None) is not None:
        overrides["store"] = Path(args.store)
    try:
        return Settings(**overrides)
    except ValidationError as error:
        first = error.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        raise InvalidInputError(f"setting CAGENET_{where.upper()}: {first['msg']}") from None


def store_predictors(store_path: Path) -> Any:
    """Loads a model version from the store (cached while the default stays the same), or None when
    there is no store: uploads are then analytic only."""
    if not (store_path / "versions").is_dir():
        return None
    from app.store import ModelStore
    from app.training import load_predictor

    store = ModelStore(store_path)
    cache: dict[str, Any] = {}
    lock = threading.Lock()

    def load(version: str | None) -> tuple[Any, float]:
        wanted = version if version is not None else store.default_version()
        with lock:
            if wanted is not None and wanted in cache:
                return cache[wanted], 0.0
        started = time.perf_counter()
        stored = load_predictor(store, version)
        with lock:
            cache[stored.version] = stored
        return stored, 1e3 * (time.perf_counter() - started)

    return load


def make_viewer(settings: Any, host: str, port: int, api: str | None = None) -> Any:
    from app.viewer.live import LiveViewer

    return LiveViewer(
        host,
        port,
        results_dir=settings.resolved_results_dir,
        predictors=store_predictors(settings.store),
        api_url=api,
        object_height_mm=settings.object_height_mm,
        grid_shape=settings.grid,
    )


def run(args: argparse.Namespace) -> int:
    settings = viewer_settings(args)
    host = args.host if args.host is not None else settings.viewer_host
    port = args.port if args.port is not None else settings.viewer_port
    if args.api is not None and not args.api.startswith(("http://", "https://")):
        raise InvalidInputError(f"--api must be an http(s) URL, got {args.api!r}")
    stop = threading.Event()

    def on_signal(signum: int, _: FrameType | None) -> None:
        stop.set()

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    viewer = make_viewer(settings, host, port, args.api)
    try:
        viewer.start()  # a busy port raises PortInUseError: one line, exit 2
        print(f"cagenet viewer on {viewer.url} (Ctrl-C to stop)", file=sys.stderr, flush=True)
        while not stop.wait(0.5):
            pass
    finally:
        viewer.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    print("cagenet viewer stopped", file=sys.stderr, flush=True)
    return 0


__all__ = ["make_viewer", "register", "run", "store_predictors", "viewer_settings"]
