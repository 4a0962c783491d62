"""The HTTP service (SPEC §7): FastAPI routes over app.pipeline, the model store and the trainer."""

import os

# Requests run in a thread pool and the core's parallel numba kernels run inside them. numba's
# fallback "workqueue" layer is not thread-safe (concurrent launches abort the process), so the
# service asks for a thread-safe layer (OpenMP or TBB) before numba loads, and fails loudly at the
# first kernel if neither is installed rather than crashing under load.
os.environ.setdefault("NUMBA_THREADING_LAYER", "threadsafe")

from app.api.app import create_app
from app.api.settings import Settings

__all__ = ["Settings", "create_app"]
