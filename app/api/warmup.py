"""A worker warms up before ``/readyz`` says it is ready: one `both` caging of a small rendered image.

numba compiles a kernel on its first call, or loads it from its cache. A worker that said ready at
once left that to its first request: 0.6-0.7 s more than the 0.07 s the same request takes next (the
kernels cached), and 40 s in a fresh install with an empty cache (8 s here after editing a few kernel
modules). A controller that waits for ``/readyz`` before it sends work now waits for this instead,
and its first request takes the usual time. Requests that arrive meanwhile are served as before; they
share the compilation with the warm-up. The support-surface kernels, which a plain-ground image does
not reach, are loaded too (``segment.compile_kernels``).

A warm-up that fails (no default model, say) is logged and ends the wait: readiness then reports the
model's state as it always did.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from app.pipeline import PredictorSource

__all__ = ["WarmUp", "warm_up_image", "warm_up_kernels"]

log = logging.getLogger("cagenet.api")

WARM_UP_MM_PER_PX = 0.5


def warm_up_image() -> bytes:
    """A dark 80 px square (40 mm at ``WARM_UP_MM_PER_PX``) on a light, slightly noisy ground, 320 x 240
    px, as a PNG: caged, so the analytic path runs to its pins."""
    import cv2
    import numpy as np

    image = np.random.default_rng(0).normal(200, 2, (240, 320, 3)).clip(0, 255).astype(np.uint8)
    cv2.rectangle(image, (120, 80), (199, 159), (40, 50, 60), thickness=-1)
    ok, png = cv2.imencode(".png", image)
    if not ok:  # pragma: no cover - OpenCV always encodes a uint8 image
        raise RuntimeError("OpenCV could not encode the warm-up image")
    return bytes(png.tobytes())


def warm_up_kernels(predictors: PredictorSource, grid: tuple[int, int, int] | None) -> None:
    """One `both` caging of ``warm_up_image`` through ``predictors`` (``PredictorCache.get``) on the
    service's ``grid``, and the segmentation kernels it does not reach."""
    from app.core.vision.segment import compile_kernels
    from app.pipeline import CageRequest, run_cage

    compile_kernels()
    request = CageRequest(method="both", image=warm_up_image(), mm_per_px=WARM_UP_MM_PER_PX, grid_shape=grid)
    run_cage(request, predictors)


class WarmUp:
    """Runs ``work`` once in a daemon thread (a shutdown does not wait for it); ``pending`` until it has
    returned or raised."""

    def __init__(self, work: Callable[[], None]) -> None:
        self._work = work
        self._done = threading.Event()
        self.seconds: float | None = None
        self.error: str | None = None

    def start(self) -> None:
        threading.Thread(target=self._run, name="cagenet-warm-up", daemon=True).start()

    @property
    def pending(self) -> bool:
        return not self._done.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        return self._done.wait(timeout)

    def _run(self) -> None:
        started = time.perf_counter()
        try:
            self._work()
        except Exception as error:  # readiness reports the model's own state; this only logs
            self.error = f"{type(error).__name__}: {error}"
            log.warning("warm-up failed (%s); serving without it", self.error)
        finally:
            self.seconds = time.perf_counter() - started
            self._done.set()
