"""One result as a self-contained HTML page: the scene on a throwaway viser server, serialised.

The page is viser's client with the recorded scene embedded (``get_scene_serializer().as_html()``):
it needs no second port and no network. The squeeze animation is recorded into it with the
serializer's ``insert_sleep``, so the page plays it back (with a timeline to scrub).
"""

from __future__ import annotations

import contextlib
import io
import math
import threading
from collections.abc import Iterator
from typing import Any

from app.pipeline import CageOutcome, recompute_exact
from app.viewer.model import DEFAULT_OBJECT_HEIGHT_MM, ViewModel, view_model

__all__ = ["outcome_from_document", "render_html", "render_model_html"]

# One throwaway server at a time: each holds an event loop thread and a socket, and building a scene
# is quick, so requests queue here instead of piling up servers.
_RENDER_LOCK = threading.Lock()


@contextlib.contextmanager
def quiet_stdout() -> Iterator[None]:
    """viser prints a banner when a server starts and a line when it stops, whatever ``verbose`` says:
    keep them out of the service's output."""
    with contextlib.redirect_stdout(io.StringIO()):
        yield


def outcome_from_document(document: dict[str, Any]) -> CageOutcome:
    """The outcome behind a stored result document, for a process that did not compute it (or no longer
    holds its landscape).

    An analytic (or both) result is recomputed exactly (``app.pipeline.recompute_exact``: the
    document's polygon, grid, tolerance and request), which gives the same caging set, pins and
    landscape; the document itself (with any learned part) is kept. A learned-only document stays a
    document.
    """
    if "analytic" not in document.get("caging_set", {}) or "grid" not in document:
        return CageOutcome(document)
    source = document
    if "request" not in document:
        # an older document: the clearance shows in its pins (start = contact + 2 clearance)
        clearance = 2.0
        for pc in document.get("pin_configurations") or []:
            start, contact = pc["start_opening_mm"]["x_pair"], pc["contact_opening_mm"]["x_pair"]
            if start is not None and contact is not None:
                clearance = round(max(0.0, (start - contact) / 2), 6)
                break
        source = dict(document, request={"clearance_mm": clearance})
    recomputed = recompute_exact(source)
    return CageOutcome(document, recomputed.result, recomputed.pins, None, document.get("model_version"))


def render_model_html(model: ViewModel, *, animate: bool = True, dark_mode: bool = False) -> str:
    """The page of a prepared view model."""
    import viser

    from app.viewer.scene import build_scene

    with _RENDER_LOCK:
        with quiet_stdout():
            server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        try:
            scene = build_scene(server, model)
            serializer = server.get_scene_serializer()
            if animate:
                scene.record_squeeze(serializer)
            return serializer.as_html(dark_mode=dark_mode)
        finally:
            with quiet_stdout():
                server.stop()


def render_html(
    outcome: CageOutcome,
    *,
    object_height_mm: float = DEFAULT_OBJECT_HEIGHT_MM,
    animate: bool = True,
) -> str:
    """The self-contained 3-D page of one result."""
    if not (math.isfinite(object_height_mm) and object_height_mm > 0):
        raise ValueError(f"object_height_mm must be > 0, got {object_height_mm!r}")
    model = view_model(
        outcome.document,
        outcome.result,
        outcome.pins if outcome.result is not None else None,
        outcome.found,
        object_height_mm=object_height_mm,
        animate=animate,
    )
    return render_model_html(model, animate=animate)
