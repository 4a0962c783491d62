"""Loaded model versions, shared by the requests of one worker.

The default pointer is read on every request (one small file), so a version promoted by another
worker or by ``cagenet train`` is served from the next request on, without a restart. If the newly
named default fails its checks, the last default that loaded keeps being served and ``/readyz``
says so: a damaged file never takes a robot cell down, and is never served.

"The last default that loaded" is per worker: each one verifies the default it starts with, so a
worker that has not served a prediction yet still has one to fall back on. A worker that has
stayed idle while a newer default was promoted falls back to the older one it knows.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

from app.errors import CagenetError, CorruptStoreError, CorruptVersionError
from app.store import ModelStore
from app.training.models import StoredPredictor, predictor_from_version

__all__ = ["PredictorCache", "Readiness"]

log = logging.getLogger("cagenet.api")


@dataclass(frozen=True)
class Readiness:
    ready: bool
    version: str | None
    detail: str


class PredictorCache:
    """Verified predictors by version, at most ``capacity`` of them (each holds its views' descriptors)."""

    def __init__(self, store: ModelStore, capacity: int = 4, match_threads: int = 1) -> None:
        self.store = store
        self.capacity = capacity
        self.match_threads = match_threads
        self._loaded: OrderedDict[str, StoredPredictor] = OrderedDict()
        self._lock = threading.Lock()
        self._refused: set[str] = set()  # what was logged as refused
        self._last_good_default = self._verified_default()

    def _verified_default(self) -> str | None:
        """The default version if it passes its checks now (arrays hashed, not yet turned into a
        predictor), else None: what this worker may fall back on before it has served anything."""
        try:
            return self.store.load(None).version
        except CagenetError as error:  # not ready: /readyz and the requests report it
            log.warning("the default model does not load at start: %s", self.describe(error))
            return None

    def get(self, version: str | None) -> tuple[StoredPredictor, float]:
        """The predictor of ``version`` (None: the default) and the ms spent loading it (0 if cached).

        Raises the store's errors: NoDefaultModelError, VersionNotFoundError, CorruptVersionError.
        """
        if version is not None:
            return self._get(version, as_default=False)
        predictor, load_ms, _ = self._get_default()
        return predictor, load_ms

    def _get_default(self) -> tuple[StoredPredictor, float, str | None]:
        """:meth:`get` of the default, and why the last good default is served instead (None: it is not).

        A damaged pointer file is refused like a damaged default version.
        """
        default: str | None = None
        try:
            default = self.store.default_version()
            if default is None:
                # let the store raise its own NoDefaultModelError with its message
                self.store.load(None)
            assert default is not None
            predictor, load_ms = self._get(default, as_default=True)
        except CorruptStoreError as error:
            fallback = self._last_good_default
            if fallback is None or fallback == default:
                raise
            refused = "the default pointer" if default is None else f"default {default}"
            if refused not in self._refused:  # once, not on every request
                log.error("%s refused (%s); still serving %s", refused, error, fallback)
                self._refused.add(refused)
            predictor, load_ms = self._get(fallback, as_default=False)
            return predictor, load_ms, f"{refused} refused ({self.describe(error)})"
        self._last_good_default = predictor.version
        return predictor, load_ms, None

    def _get(self, version: str, *, as_default: bool) -> tuple[StoredPredictor, float]:
        with self._lock:
            cached = self._loaded.get(version)
            if cached is not None:
                self._loaded.move_to_end(version)
                return cached, 0.0
        started = time.perf_counter()
        # Loading outside the lock: two requests may load the same version once each, which is
        # cheaper than making every request wait behind a slow load.
        stored = self.store.load(None if as_default else version)
        if stored.version != version:  # the pointer moved between the two reads
            version = stored.version
        predictor = predictor_from_version(stored)
        predictor.predictor.match_threads = self.match_threads
        with self._lock:
            self._loaded[version] = predictor
            while len(self._loaded) > self.capacity:
                self._loaded.popitem(last=False)
        return predictor, 1e3 * (time.perf_counter() - started)

    def forget(self, version: str) -> None:
        with self._lock:
            self._loaded.pop(version, None)

    def readiness(self) -> Readiness:
        """Ready when the default (or, after a refused default, the last good one) is loaded or loads."""
        try:
            stored, _, refusal = self._get_default()
        except Exception as error:  # readiness reports every failure; it never raises
            return Readiness(False, None, f"{type(error).__name__}: {self.describe(error)}")
        return Readiness(True, stored.version, refusal or "default model loaded")

    def describe(self, error: BaseException) -> str:
        """``error`` for a remote reader: the damaged file by its name in the version, the store as
        ``<store>``, never a server path."""
        if isinstance(error, CorruptVersionError):
            return f"model version {error.version} is refused: {Path(error.path).name}: {error.reason}"
        text = str(error)
        for form in sorted({str(self.store.root.resolve()), str(self.store.root)}, key=len, reverse=True):
            if len(form) > 1:
                text = text.replace(form, "<store>")
        return text
