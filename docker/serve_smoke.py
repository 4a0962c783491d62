"""Smoke test of `cagenet serve`: start it on a free loopback port, wait until ready, compute one
caging set over HTTP, stop it. Run by the image at build time and by tests/test_packaging.py."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def main() -> int:
    port = _free_port()
    env = os.environ | {
        "CAGENET_HOST": "127.0.0.1",
        "CAGENET_PORT": str(port),
        "CAGENET_GRID": "[41, 41, 90]",
    }
    exe = Path(sys.executable).parent / "cagenet"
    server = subprocess.Popen([str(exe), "serve", "--log-level", "warning"], env=env)
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 120
        while True:
            try:
                with urllib.request.urlopen(f"{base}/readyz", timeout=2) as r:
                    if json.load(r)["ready"]:
                        break
            except OSError:
                pass
            if server.poll() is not None or time.monotonic() > deadline:
                print("serve smoke test: the service did not become ready", file=sys.stderr)
                return 1
            time.sleep(0.3)
        square = {"polygon_mm": [[0, 0], [40, 0], [40, 40], [0, 40]], "method": "both"}
        request = urllib.request.Request(
            f"{base}/v1/cages", json.dumps(square).encode(), {"Content-Type": "application/json"}
        )
        with urllib.request.urlopen(request, timeout=120) as r:
            doc = json.load(r)
        if doc["caging_set"]["analytic"]["status"] != "caged" or "learned" not in doc["caging_set"]:
            print(f"serve smoke test: unexpected result {doc['caging_set']}", file=sys.stderr)
            return 1
    finally:
        server.send_signal(signal.SIGTERM)
        try:
            server.wait(timeout=20)
        except subprocess.TimeoutExpired:
            server.kill()
    print("cagenet serve smoke test passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
