"""Smoke test of `cagenet serve`: start it on a free loopback port, wait until ready, compute one
caging set from a polygon and one from an image over HTTP, stop it. Run by the image at build time
and by tests/test_packaging.py. At build time it also fills the image's numba cache: the workers'
warm-up and the image request compile the vision and caging kernels, which a container's start
would otherwise pay for (about 40 s)."""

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

from app.api.warmup import WARM_UP_MM_PER_PX, warm_up_image


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def _form(boundary: str, fields: dict[str, bytes], upload: tuple[str, str, bytes]) -> bytes:
    """A multipart/form-data body (urllib has no encoder for one)."""
    parts = [
        f'--{boundary}\r\nContent-Disposition: form-data; name="{name}"\r\n\r\n'.encode() + value + b"\r\n"
        for name, value in fields.items()
    ]
    name, filename, data = upload
    parts.append(
        f'--{boundary}\r\nContent-Disposition: form-data; name="{name}"; filename="{filename}"\r\n'
        "Content-Type: image/png\r\n\r\n".encode()
        + data
        + b"\r\n"
    )
    return b"".join(parts) + f"--{boundary}--\r\n".encode()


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
        # the workers' warm-up compiles the kernels before /readyz says ready: 47 s on a 2-core machine
        deadline = time.monotonic() + 300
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
        boundary = "cagenet-smoke"
        # the 40 mm square a worker warms up on (app/api/warmup.py)
        fields = {"method": b"both", "mm_per_px": str(WARM_UP_MM_PER_PX).encode()}
        body = _form(boundary, fields, ("image", "square.png", warm_up_image()))
        request = urllib.request.Request(
            f"{base}/v1/cages", body, {"Content-Type": f"multipart/form-data; boundary={boundary}"}
        )
        with urllib.request.urlopen(request, timeout=300) as r:
            doc = json.load(r)
        if doc["caging_set"]["analytic"]["status"] != "caged" or abs(doc["object"]["area_mm2"] - 1600) > 80:
            print(f"serve smoke test: unexpected image result {doc['object']}", file=sys.stderr)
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
