"""The store is generic: it loads neither the numeric core (the model class lives there) nor a web layer."""

from __future__ import annotations

import subprocess
import sys


def test_store_imports_no_core_and_no_web_library() -> None:
    code = (
        "import sys, app.store\n"
        "bad = sorted(m for m in sys.modules if m.startswith('app.core') or m.split('.')[0] in "
        "{'fastapi', 'starlette', 'pydantic', 'viser', 'matplotlib', 'scipy', 'cv2', 'numba'})\n"
        "print(','.join(bad))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
