"""Recent results: the last few full outcomes in this process's memory (with the objects a plot or a
3-D view needs: the g landscape alone is ~10 MB), and the documents of many more in a folder the
workers share, so any worker answers GET /v1/cages/{id}. Documents are not also kept in memory
beyond the full outcomes: as Python objects one takes about half a megabyte, and reading one back
from the folder costs about a millisecond."""

from __future__ import annotations

import json
import re
import threading
from collections import OrderedDict
from pathlib import Path
from typing import Any

from app.pipeline import CageOutcome
from app.store.files import replace_file

__all__ = ["ID_PATTERN", "ResultCache"]

ID_PATTERN = re.compile(r"[0-9a-f]{32}", re.ASCII)


class ResultCache:
    """Bounded LRUs of outcomes (``outcomes``) and documents (``capacity``); bounded folder on disk."""

    def __init__(self, capacity: int, folder: Path | None, outcomes: int = 4) -> None:
        self.capacity = capacity
        self.outcomes = min(outcomes, capacity)
        # without a folder, memory is the only place documents can live
        self._doc_capacity = self.outcomes if folder is not None else capacity
        self.folder = folder
        self._full: OrderedDict[str, CageOutcome] = OrderedDict()
        self._docs: OrderedDict[str, dict[str, Any]] = OrderedDict()
        self._lock = threading.Lock()
        self._puts = 0
        if folder is not None:
            folder.mkdir(parents=True, exist_ok=True)

    def __len__(self) -> int:
        """Results held in this process's memory."""
        return len(self._docs)

    def put(self, result_id: str, outcome: CageOutcome) -> None:
        with self._lock:
            self._full[result_id] = outcome
            self._docs[result_id] = outcome.document
            while len(self._full) > self.outcomes:
                self._full.popitem(last=False)
            while len(self._docs) > self._doc_capacity:
                self._docs.popitem(last=False)
        if self.folder is not None:
            data = json.dumps(outcome.document, allow_nan=False).encode()
            # a cache: lost entries are recomputed or refused as unknown, so no fsync
            replace_file(self.folder / f"{result_id}.json", data, durable=False)
            self._puts += 1
            if self._puts % 16 == 0:
                self._prune()

    def outcome(self, result_id: str) -> CageOutcome | None:
        """The full outcome when this process computed it recently."""
        with self._lock:
            found = self._full.get(result_id)
            if found is not None:
                self._full.move_to_end(result_id)
            return found

    def document(self, result_id: str) -> dict[str, Any] | None:
        if ID_PATTERN.fullmatch(result_id) is None:
            return None
        with self._lock:
            found = self._docs.get(result_id)
            if found is not None:
                self._docs.move_to_end(result_id)
                return found
        if self.folder is None:
            return None
        try:
            doc: dict[str, Any] = json.loads((self.folder / f"{result_id}.json").read_bytes())
        except (FileNotFoundError, ValueError):
            return None
        return doc

    def _prune(self) -> None:
        assert self.folder is not None
        # Oldest beyond twice the capacity (one capacity per worker is typical); a race between two
        # workers pruning at once only removes a file twice, which is harmless.
        files = sorted(self.folder.glob("*.json"), key=lambda p: p.stat().st_mtime if p.exists() else 0.0)
        for stale in files[: max(0, len(files) - 2 * self.capacity)]:
            stale.unlink(missing_ok=True)
