"""The shape core loads numpy, scipy, numba and nothing from the upper layers.

tests/test_architecture.py checks the modules directly under app/core; this package is one level down.
"""

from __future__ import annotations

import subprocess
import sys

FORBIDDEN = ("fastapi", "starlette", "pydantic", "viser", "matplotlib", "uvicorn", "httpx", "cv2")


def test_shape_core_imports_no_upper_layer() -> None:
    code = (
        "import sys, app.core.shape\n"
        f"bad = sorted(m for m in sys.modules if m.split('.')[0] in {FORBIDDEN!r})\n"
        "print(','.join(bad))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
