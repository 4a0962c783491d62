"""The live viewer: a viser server showing the latest result, with recent results to pick from, an image
upload that runs the core, and the squeeze animation (``cagenet viewer``, ``cagenet serve --viewer``).

Results come from three places: what this viewer computed (an upload in its panel runs
``app.pipeline.run_cage``, or posts to a service with ``api_url``), the service's shared results folder
(polled: the documents every worker writes), and ids opened from the service. A document alone is
enough for the object and its section; an analytic one is recomputed from its polygon and grid for the
basin, the landscape and the animation (the same computation, so the same result).
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
import uuid
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import viser

from app.errors import CagenetError, InvalidInputError, StoreError
from app.pipeline import CageOutcome, CageRequest, Method, PredictorSource, run_cage
from app.ports import PortInUseError
from app.ports import check_port_free as _check_port_free
from app.viewer.model import DEFAULT_OBJECT_HEIGHT_MM, view_model
from app.viewer.scene import SQUEEZE_FPS, Scene, build_scene
from app.viewer.static import outcome_from_document, quiet_stdout

__all__ = ["LiveViewer", "PortInUseError", "check_port_free"]

log = logging.getLogger("cagenet.viewer")

ID_LENGTH = 32
# entries that keep their full outcome (the g landscape is ~10 MB); older ones keep their document
FULL_OUTCOMES = 4
# viser's GUI panel covers about this share of a browser window's width, on the right
GUI_PANEL_FRACTION = 0.3
_IMAGE_MAGIC = (b"\x89PNG", b"\xff\xd8\xff", b"BM", b"II*\x00", b"MM\x00*", b"GIF87a", b"GIF89a")


def check_port_free(host: str, port: int) -> None:
    """Raise PortInUseError when the viewer's ``host:port`` cannot be bound."""
    _check_port_free(host, port, what="viewer", hint="pick another with --port (or CAGENET_VIEWER_PORT)")


@dataclass
class Entry:
    key: str
    label: str
    document: dict[str, Any]
    outcome: CageOutcome | None  # None: recomputed from the document when shown
    created: float
    found: Any = None  # the photo's silhouette, kept for the texture when the outcome is dropped


def _label(key: str, doc: dict[str, Any], created: float, name: str | None = None) -> str:
    stamp = time.strftime("%H:%M:%S", time.localtime(created))
    sets = doc.get("caging_set", {})
    cs = sets.get("analytic") or sets.get("learned") or {}
    what = name or "result"
    status = cs.get("status", "?")
    area = cs.get("area")
    detail = f"{status}, {area:.2f} mm rad" if status == "caged" and area is not None else status
    return f"{stamp} {what} ({detail}) {key[:8]}"


def _markdown(rows: tuple[tuple[str, str], ...]) -> str:
    if not rows:
        return "_no result yet: upload an image in **New object**_"
    lines = ["| | |", "|---|---|"]
    lines += [f"| {k} | {v.replace('|', '/')} |" for k, v in rows]
    return "\n".join(lines)


class LiveViewer:
    """A running viewer. ``start()`` binds ``host:port`` (refusing a busy port), ``stop()`` frees it.

    Parameters
    ----------
    results_dir : the service's shared results folder to follow (``Settings.resolved_results_dir``)
    predictors : loads model versions for uploads with method learned or both (None: analytic only)
    api_url : post uploads to this service (and open its results by id) instead of computing here
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 8080,
        *,
        results_dir: Path | None = None,
        predictors: PredictorSource | None = None,
        api_url: str | None = None,
        object_height_mm: float = DEFAULT_OBJECT_HEIGHT_MM,
        grid_shape: tuple[int, int, int] | None = None,
        recent: int = 20,
        poll_seconds: float = 2.0,
    ) -> None:
        if not (math.isfinite(object_height_mm) and object_height_mm > 0):
            raise InvalidInputError(f"object height must be > 0 mm, got {object_height_mm!r}")
        self.host, self.port = host, port
        self.results_dir = results_dir
        self.predictors = predictors
        self.api_url = api_url.rstrip("/") if api_url else None
        self.object_height_mm = object_height_mm
        self.grid_shape = grid_shape
        self.recent = max(1, recent)
        self.poll_seconds = poll_seconds
        self.server: viser.ViserServer | None = None
        self.scene: Scene | None = None
        self.current: str | None = None
        self._entries: OrderedDict[str, Entry] = OrderedDict()
        self._seen_files: dict[str, float] = {}
        self._lock = threading.RLock()
        self._stopping = threading.Event()
        self._poller: threading.Thread | None = None
        self._player: threading.Thread | None = None
        self._playing = threading.Event()
        self._quiet_updates = False
        self._gui: dict[str, Any] = {}

    # --- lifecycle ---------------------------------------------------------------------------------

    @property
    def url(self) -> str:
        assert self.server is not None, "the viewer is not running"
        host = self.server.get_host()
        shown = "127.0.0.1" if host in ("0.0.0.0", "") else host
        return f"http://{shown}:{self.server.get_port()}/"

    def start(self) -> LiveViewer:
        if self.port != 0:
            check_port_free(self.host, self.port)
        with quiet_stdout():
            server = viser.ViserServer(host=self.host, port=self.port, label="cagenet", verbose=False)
        if self.port != 0 and server.get_port() != self.port:  # taken between the check and the bind
            with quiet_stdout():
                server.stop()
            raise PortInUseError(
                f"viewer port {self.port} on {self.host} is in use: pick another with --port"
            )
        self.server = server
        self._build_gui()
        if self.results_dir is not None:
            self.poll_once()
            self._poller = threading.Thread(
                target=self._poll_forever, name="cagenet-viewer-poll", daemon=True
            )
            self._poller.start()
        return self

    def stop(self) -> None:
        """Stop playing and polling, then the server; safe to call twice."""
        self._stopping.set()
        self._playing.clear()
        for thread in (self._poller, self._player):
            if thread is not None and thread is not threading.current_thread():
                thread.join(timeout=5.0)
        server, self.server = self.server, None
        if server is not None:
            with quiet_stdout():
                server.stop()

    def __enter__(self) -> LiveViewer:
        return self.start()

    def __exit__(self, *_: object) -> None:
        self.stop()

    # --- results -----------------------------------------------------------------------------------

    def entries(self) -> list[Entry]:
        with self._lock:
            return list(self._entries.values())

    def add_outcome(self, outcome: CageOutcome, name: str | None = None, *, show: bool = True) -> str:
        """Add a computed result (the newest) and show it."""
        key = str(outcome.document.get("id") or uuid.uuid4().hex)
        entry = Entry(key, "", outcome.document, outcome, time.time(), outcome.found)
        return self._add(entry, name, show=show)

    def add_document(self, document: dict[str, Any], name: str | None = None, *, show: bool = True) -> str:
        key = str(document.get("id") or uuid.uuid4().hex)
        return self._add(Entry(key, "", document, None, time.time()), name, show=show)

    def _add(self, entry: Entry, name: str | None, *, show: bool, created: float | None = None) -> str:
        entry.created = created if created is not None else entry.created
        entry.label = _label(entry.key, entry.document, entry.created, name)
        with self._lock:
            self._entries[entry.key] = entry
            self._entries.move_to_end(entry.key)
            while len(self._entries) > self.recent:
                oldest = next(iter(self._entries))
                if oldest == self.current:
                    self._entries.move_to_end(oldest)
                    oldest = next(iter(self._entries))
                self._entries.pop(oldest)
            for older in list(self._entries.values())[:-FULL_OUTCOMES]:
                if older.key != self.current:
                    older.outcome = None
            self._refresh_dropdown()
        if show:
            self.show(entry.key)
        return entry.key

    def poll_once(self) -> bool:
        """Pick up documents the service wrote since the last look; show the newest when following.
        Returns whether there was anything new."""
        folder = self.results_dir
        if folder is None or not folder.is_dir():
            return False
        found = []
        for path in folder.glob("*.json"):
            try:
                mtime = path.stat().st_mtime
            except FileNotFoundError:
                continue
            if len(path.stem) == ID_LENGTH and self._seen_files.get(path.stem) != mtime:
                found.append((mtime, path))
        found.sort()
        fresh = found[-self.recent :]
        for mtime, path in fresh:
            self._seen_files[path.stem] = mtime
            try:
                doc = json.loads(path.read_bytes())
            except (OSError, ValueError):
                continue
            if not isinstance(doc, dict) or "object" not in doc:
                continue
            doc.setdefault("id", path.stem)
            self._add(Entry(path.stem, "", doc, None, mtime), None, show=False, created=mtime)
        follow = self._gui.get("follow")
        if fresh and (follow is None or follow.value or self.current is None):
            self.show(fresh[-1][1].stem)
        return bool(fresh)

    def _poll_forever(self) -> None:
        while not self._stopping.wait(self.poll_seconds):
            try:
                self.poll_once()
            except Exception:  # the poller must outlive one bad file or a failed recomputation
                log.exception("viewer: reading the results folder failed")

    # --- showing -----------------------------------------------------------------------------------

    def show(self, key: str) -> None:
        """Show result ``key``: replace the scene, the numbers and the animation controls."""
        with self._lock:
            entry = self._entries.get(key)
            if entry is None or self.server is None:
                return
            if entry.outcome is None:
                self._status(f"recomputing the exact set of {key[:8]} …")
                entry.outcome = outcome_from_document(entry.document)
                entry.outcome.found = entry.found
            outcome = entry.outcome
            model = view_model(
                outcome.document,
                outcome.result,
                outcome.pins if outcome.result is not None else None,
                outcome.found,
                object_height_mm=self.object_height_mm,
            )
            self._playing.clear()
            if self.scene is not None:
                self.scene.remove()
            self.scene = build_scene(self.server, model, summary=False, panel_fraction=GUI_PANEL_FRACTION)
            self.current = key
            self._quiet_updates = True
            try:
                self._gui["recent"].value = entry.label
                self._gui["numbers"].content = _markdown(model.numbers)
                starts = [s.start for s in model.squeezes] or ["(no squeeze: learned only)"]
                self._gui["squeeze_from"].options = starts
                self._gui["squeeze_from"].value = starts[0]
                frames = len(model.squeezes[0].frames) if model.squeezes else 1
                self._gui["step"].max = max(1, frames - 1)
                self._gui["step"].value = 0
                self._gui["step"].disabled = not model.squeezes
                self._gui["play"].disabled = not model.squeezes
            finally:
                self._quiet_updates = False
            self._apply_visibility()
            self._frame_clients()
            self._status(f"showing {entry.label}")

    def _frame_clients(self) -> None:
        """Move connected browsers' cameras to the new object, as a fresh page would see it."""
        assert self.server is not None and self.scene is not None
        camera = self.server.initial_camera
        for client in self.server.get_clients().values():
            with client.atomic():
                client.camera.position = camera.position
                client.camera.look_at = camera.look_at

    def _apply_visibility(self) -> None:
        scene = self.scene
        if scene is None or "stable" not in self._gui:
            return
        squeezing = scene._current_squeeze is not None
        for gv in scene.model.grippers:
            wanted = self._gui["starts"].value if gv.is_start else self._gui["stable"].value
            scene.nodes[f"/gripper/{gv.name}"].visible = bool(wanted) and not squeezing
        for name, handle in scene.nodes.items():
            if name.endswith("/paths"):
                handle.visible = bool(self._gui["paths"].value)
        if "/cspace" in scene.nodes:
            scene.nodes["/cspace"].visible = bool(self._gui["cspace"].value)

    # --- squeeze animation ---------------------------------------------------------------------------

    def _squeeze_index(self) -> int | None:
        scene = self.scene
        if scene is None or not scene.model.squeezes:
            return None
        names = [s.start for s in scene.model.squeezes]
        value = self._gui["squeeze_from"].value
        return names.index(value) if value in names else 0

    def set_step(self, step: int) -> None:
        """Show squeeze frame ``step`` of the chosen start (0 with the result at rest: every gripper)."""
        with self._lock:
            index = self._squeeze_index()
            if self.scene is None or index is None:
                return
            if step <= 0:
                self.scene.set_squeeze(None)
            else:
                self.scene.set_squeeze(index, step)
            self._apply_visibility()

    def play(self) -> None:
        """Play the squeeze from the chosen start to its end, in a thread."""
        with self._lock:
            if self._squeeze_index() is None or self._playing.is_set():
                return
            self._playing.set()
            self._player = threading.Thread(target=self._play, name="cagenet-viewer-play", daemon=True)
            self._player.start()

    def _play(self) -> None:
        try:
            last = int(self._gui["step"].max)
            for k in range(1, last + 1):
                if not self._playing.is_set() or self._stopping.is_set():
                    return
                with self._lock:
                    self._gui["step"].value = k  # its callback moves the scene
                time.sleep(1.0 / SQUEEZE_FPS)
        finally:
            self._playing.clear()

    # --- uploads -------------------------------------------------------------------------------------

    def compute(
        self, content: bytes, name: str, *, mm_per_px: float, pin_radius_mm: float, method: Method
    ) -> str:
        """Run the core (or the service) on an uploaded image or polygon JSON; returns the new key."""
        if self.api_url is not None:
            doc = self._post(content, name, mm_per_px=mm_per_px, pin_radius_mm=pin_radius_mm, method=method)
            return self.add_document(doc, name)
        source: dict[str, Any]
        stripped = content.lstrip()
        if stripped.startswith(b"{") or stripped.startswith(b"["):
            try:
                data = json.loads(content)
            except ValueError as error:
                raise InvalidInputError(f"{name} is neither an image nor JSON: {error}") from None
            points = data.get("points", data.get("polygon_mm")) if isinstance(data, dict) else data
            source = {"polygon_mm": points}
        elif content.startswith(_IMAGE_MAGIC):
            source = {"image": content, "mm_per_px": mm_per_px}
        else:
            raise InvalidInputError(f"{name} is not a PNG/JPEG/BMP/TIFF/GIF image or a JSON polygon")
        if method != "analytic" and self.predictors is None:
            method = "analytic"
        request = CageRequest(
            method=method, pin_radius_mm=pin_radius_mm, grid_shape=self.grid_shape, **source
        )
        try:
            outcome = run_cage(request, self.predictors)
        except StoreError as error:
            if method != "both":
                raise
            self._status(f"no model ({error}): computing the exact set only")
            outcome = run_cage(
                CageRequest(
                    method="analytic", pin_radius_mm=pin_radius_mm, grid_shape=self.grid_shape, **source
                )
            )
        return self.add_outcome(outcome, name)

    def _post(self, content: bytes, name: str, **fields: Any) -> dict[str, Any]:
        import httpx

        assert self.api_url is not None
        stripped = content.lstrip()
        with httpx.Client(base_url=self.api_url, timeout=300.0) as client:
            if stripped.startswith(b"{") or stripped.startswith(b"["):
                data = json.loads(content)
                points = data.get("points", data.get("polygon_mm")) if isinstance(data, dict) else data
                body = {
                    "polygon_mm": points,
                    "pin_radius_mm": fields["pin_radius_mm"],
                    "method": fields["method"],
                }
                response = client.post("/v1/cages", json=body)
            else:
                form = {k: str(v) for k, v in fields.items()}
                response = client.post("/v1/cages", data=form, files={"image": (name, content)})
        return self._answer(response)

    def open_id(self, result_id: str) -> str:
        """Show a result by id: from this viewer, the results folder, or the service."""
        result_id = result_id.strip()
        with self._lock:
            if result_id in self._entries:
                self.show(result_id)
                return result_id
        if self.results_dir is not None and len(result_id) == ID_LENGTH and result_id.isalnum():
            path = self.results_dir / f"{result_id}.json"
            if path.is_file():
                doc = json.loads(path.read_bytes())
                doc.setdefault("id", result_id)
                return self.add_document(doc)
        if self.api_url is None:
            raise InvalidInputError(f"no result {result_id[:40]!r} here (and no --api service to ask)")
        import httpx

        with httpx.Client(base_url=self.api_url, timeout=60.0) as client:
            doc = self._answer(client.get(f"/v1/cages/{result_id}"))
        return self.add_document(doc)

    @staticmethod
    def _answer(response: Any) -> dict[str, Any]:
        if response.status_code >= 400:
            try:
                detail = response.json().get("detail", response.text)
            except ValueError:
                detail = response.text
            raise InvalidInputError(f"the service answered {response.status_code}: {detail}")
        doc: dict[str, Any] = response.json()
        return doc

    # --- the panel -----------------------------------------------------------------------------------

    def _status(self, text: str) -> None:
        if "status" in self._gui:
            self._gui["status"].content = text

    def _build_gui(self) -> None:
        assert self.server is not None
        gui = self.server.gui
        g = self._gui
        with gui.add_folder("Result"):
            g["recent"] = gui.add_dropdown("recent", ("(none yet)",))
            g["follow"] = gui.add_checkbox("follow latest", True, hint="show each new result as it arrives")
            if self.api_url is not None or self.results_dir is not None:
                g["open_id"] = gui.add_text("result id", "")
                g["open"] = gui.add_button("open")
            g["numbers"] = gui.add_markdown(_markdown(()))
        with gui.add_folder("Show"):
            g["stable"] = gui.add_checkbox("stable grasp", True)
            g["starts"] = gui.add_checkbox("suggested starts", True)
            g["paths"] = gui.add_checkbox("closing paths", True)
            g["cspace"] = gui.add_checkbox("configuration space", True)
        with gui.add_folder("Squeeze"):
            g["squeeze_from"] = gui.add_dropdown("from", ("(no result)",))
            g["step"] = gui.add_slider("step", min=0, max=1, step=1, initial_value=0, disabled=True)
            g["play"] = gui.add_button("play", disabled=True)
            g["rest"] = gui.add_button("reset")
        with gui.add_folder("New object"):
            g["upload"] = gui.add_upload_button(
                "upload image or polygon", hint='a photo, a binary mask, or {"points": [[x_mm, y_mm], ...]}'
            )
            g["mm_per_px"] = gui.add_number("mm per px", 1.0, min=1e-4, max=1000.0, step=0.01)
            g["pin_radius"] = gui.add_number("pin radius mm", 0.0, min=0.0, max=100.0, step=0.1)
            can_learn = self.predictors is not None or self.api_url is not None
            methods = ("both", "analytic", "learned") if can_learn else ("analytic",)
            g["method"] = gui.add_dropdown("method", methods)
            g["status"] = gui.add_markdown("")

        def guarded(action: Callable[[], None]) -> Callable[[Any], None]:
            def run(_: Any) -> None:
                if self._quiet_updates or self._stopping.is_set():
                    return
                try:
                    action()
                except CagenetError as error:
                    self._status(f"**error:** {error}")
                except Exception as error:  # a callback must not take the panel down
                    log.exception("viewer callback failed")
                    self._status(f"**error:** {type(error).__name__}: {error}")

            return run

        def pick() -> None:
            label = g["recent"].value
            for entry in self.entries():
                if entry.label == label and entry.key != self.current:
                    g["follow"].value = False
                    self.show(entry.key)

        def upload() -> None:
            file = g["upload"].value
            if not file.content:
                return
            self._status(f"computing {file.name} …")
            self.compute(
                file.content,
                file.name or "upload",
                mm_per_px=float(g["mm_per_px"].value),
                pin_radius_mm=float(g["pin_radius"].value),
                method=g["method"].value,
            )

        g["recent"].on_update(guarded(pick))
        g["upload"].on_upload(guarded(upload))
        g["step"].on_update(guarded(lambda: self.set_step(int(g["step"].value))))
        g["play"].on_click(guarded(self.play))
        g["rest"].on_click(guarded(self._reset))
        g["squeeze_from"].on_update(guarded(self._reset))
        for name in ("stable", "starts", "paths", "cspace"):
            g[name].on_update(guarded(self._apply_visibility))

        def open_typed() -> None:
            self.open_id(str(g["open_id"].value))

        if "open" in g:
            g["open"].on_click(guarded(open_typed))

    def _reset(self) -> None:
        self._playing.clear()
        with self._lock:
            self._quiet_updates = True
            try:
                self._gui["step"].value = 0
            finally:
                self._quiet_updates = False
            self.set_step(0)

    def _refresh_dropdown(self) -> None:
        if "recent" not in self._gui:
            return
        labels = [e.label for e in reversed(self._entries.values())] or ["(none yet)"]
        self._quiet_updates = True
        try:
            current = self._entries.get(self.current or "")
            self._gui["recent"].options = labels
            if current is not None:
                self._gui["recent"].value = current.label
        finally:
            self._quiet_updates = False
