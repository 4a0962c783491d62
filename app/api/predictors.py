"""Loaded model versions, shared by the requests of one worker.

The default pointer is read on every request (one small file), so a version promoted by another
worker or by ``cagenet train`` is served from the next request on, without a restart. If the newly
named default fails its checks, the last default that loaded keeps being served and ``/readyz``
says so: a damaged file never takes a robot cell down, and is never served.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass

from app.errors import CorruptStoreError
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
        self._last_good_default: str | None = None
        self._refused: dict[str, str] = {}

    def get(self, version: str | None) -> tuple[StoredPredictor, float]:
        """The predictor of ``version`` (None: the default) and the ms spent loading it (0 if cached).

        Raises the store's errors: NoDefaultModelError, VersionNotFoundError, CorruptVersionError.
        """
        if version is not None:
            return self._get(version, as_default=False)
        default = self.store.default_version()
        if default is None:
            # let the store raise its own NoDefaultModelError with its message
            self.store.load(None)
        assert default is not None
        try:
            found = self._get(default, as_default=True)
        except CorruptStoreError as error:
            fallback = self._last_good_default
            if fallback is None or fallback == default:
                raise
            self._refused[default] = str(error)
            log.error("default %s refused (%s); still serving %s", default, error, fallback)
            return self._get(fallback, as_default=False)
        self._last_good_default = default
        self._refused.pop(default, None)
        return found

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
            stored, _ = self.get(None)
        except Exception as error:  # readiness reports every failure; it never raises
            return Readiness(False, None, f"{type(error).__name__}: {error}")
        default = self.store.default_version()
        if stored.version != default:
            return Readiness(
                True, stored.version, f"default {default} refused ({self._refused.get(str(default), '?')})"
            )
        return Readiness(True, stored.version, "default model loaded")
