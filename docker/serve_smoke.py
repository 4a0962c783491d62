"""Smoke test of `cagenet serve`: start it on a free loopback port, wait until ready, compute one
caging set from a polygon and one from an image over HTTP, stop it. Run by the image at build time
and by tests/test_packaging.py. At build time it also fills the image's numba cache: the image
request compiles the vision kernels, which a container's first photo would otherwise pay for
(about 8 s)."""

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


def _square_png() -> bytes:
    """A dark 80 px square (40 mm at 0.5 mm/px) on a light, slightly noisy background, 320 x 240."""
    import cv2
    import numpy as np

    image = np.random.default_rng(0).normal(200, 2, (240, 320, 3)).clip(0, 255).astype(np.uint8)
    cv2.rectangle(image, (120, 80), (199, 159), (40, 50, 60), thickness=-1)
    ok, png = cv2.imencode(".png", image)
    assert ok
    return bytes(png.tobytes())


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
        boundary = "cagenet-smoke"
        fields = {"method": b"both", "mm_per_px": b"0.5"}
        body = _form(boundary, fields, ("image", "square.png", _square_png()))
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
