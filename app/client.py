"""A typed client for the cagenet HTTP service (SPEC §7), sync and async, on httpx alone.

It is meant for robot controllers and scripts: it imports httpx and the standard library only (no
fastapi, no numpy, nothing of the core), and returns the service's JSON documents as plain dicts.
Every error response (RFC 9457 ``application/problem+json``) raises :class:`CagenetAPIError`; a
server that cannot be reached raises :class:`CagenetConnectionError`.

Example, synchronous::

    from app.client import CagenetAPIError, CagenetClient

    with CagenetClient("http://127.0.0.1:8000", token="s3cret") as cagenet:
        try:
            result = cagenet.cage_image("mug.png", mm_per_px=0.5, method="both")
        except CagenetAPIError as error:  # e.g. 422 several-objects: error.body["bboxes"]
            print(error.status, error.title, error.detail)
        else:
            print(result["caging_set"]["analytic"]["status"], result["pin_configurations"][0]["config"])
            png = cagenet.plot_png(result["id"])

and asynchronous, with the same methods awaited::

    async with AsyncCagenetClient("http://127.0.0.1:8000") as cagenet:
        result = await cagenet.cage_polygon([[0, 0], [40, 0], [40, 20], [0, 20]], method="analytic")

Both clients share one description of every call (:class:`_Call`: method, path, body, how to read
the answer); they differ only in how they send it.
"""

from __future__ import annotations

import asyncio
import json
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Generic, Literal, Self, TypedDict, TypeVar, Unpack
from urllib.parse import quote

import httpx

from app import __version__

__all__ = [
    "AsyncCagenetClient",
    "CageOptions",
    "CagenetAPIError",
    "CagenetClient",
    "CagenetClientError",
    "CagenetConnectionError",
    "Document",
    "Hyperparameters",
    "ImageCageOptions",
    "JobFailedError",
    "JobTimeoutError",
    "Method",
]

Document = dict[str, Any]
Method = Literal["learned", "analytic", "both"]
ImageSource = bytes | bytearray | memoryview | str | os.PathLike[str] | IO[bytes]
Points = Sequence[Sequence[float]]

DEFAULT_TIMEOUT_S = 30.0
TRAIN_TIMEOUT_S = 600.0  # POST /v1/models trains in the request: seconds with cached labels, more without
JOB_POLL_S = 0.2
_T = TypeVar("_T")

_IMAGE_TYPES = (
    (b"\x89PNG", "image/png", "png"),
    (b"\xff\xd8\xff", "image/jpeg", "jpg"),
    (b"BM", "image/bmp", "bmp"),
    (b"II*\x00", "image/tiff", "tif"),
    (b"MM\x00*", "image/tiff", "tif"),
    (b"GIF8", "image/gif", "gif"),
)


# ---------------------------------------------------------------------------------------------------
# errors


class CagenetClientError(Exception):
    """Every error this module raises."""


class CagenetConnectionError(CagenetClientError):
    """The service could not be reached, or the connection broke (the httpx error is the cause)."""


class CagenetAPIError(CagenetClientError):
    """The service answered with an error: RFC 9457 problem details.

    ``status`` the HTTP status, ``type`` the problem URN (``urn:cagenet:problem:several-objects``...;
    ``about:blank`` when the answer was not problem+json, e.g. from a proxy), ``title``, ``detail``,
    ``body`` the whole decoded problem document (with extra members such as ``bboxes`` or ``errors``;
    the text when it was not JSON) and ``headers`` (``Retry-After`` on a 503 that passes by itself,
    ``WWW-Authenticate`` on 401).
    """

    def __init__(
        self,
        status: int,
        type: str,
        title: str,
        detail: str,
        body: Any = None,
        headers: Mapping[str, str] | None = None,
    ) -> None:
        super().__init__(f"{status} {title}: {detail}")
        self.status, self.type, self.title, self.detail = status, type, title, detail
        self.body = body
        self.headers: dict[str, str] = dict(headers or {})

    @property
    def slug(self) -> str:
        """The last part of the problem type: ``several-objects``, ``unknown-model-version``..."""
        return self.type.rsplit(":", 1)[-1]

    @classmethod
    def from_response(cls, response: httpx.Response) -> CagenetAPIError:
        headers = dict(response.headers)
        body: Any
        try:
            body = response.json()
        except ValueError:
            body = None
        if isinstance(body, dict) and isinstance(body.get("title"), str):
            status = body.get("status")
            return cls(
                status if isinstance(status, int) else response.status_code,
                str(body.get("type", "about:blank")),
                body["title"],
                str(body.get("detail", "")),
                body,
                headers,
            )
        text = response.text
        detail = " ".join(text.split())[:200] or "(empty body)"
        return cls(response.status_code, "about:blank", response.reason_phrase, detail, text, headers)


class JobFailedError(CagenetClientError):
    """A job ended with status ``failed``; ``job`` is its document (``job["error"]`` says why)."""

    def __init__(self, job: Document) -> None:
        super().__init__(
            f"job {job.get('id')} ({job.get('kind')} {job.get('subject')}) failed: {job.get('error')}"
        )
        self.job = job


class JobTimeoutError(CagenetClientError, TimeoutError):
    """A job was still queued or running when ``wait_for_job`` gave up; ``job`` is its last document."""

    def __init__(self, job: Document, timeout_s: float) -> None:
        super().__init__(f"job {job.get('id')} still {job.get('status')} after {timeout_s:g} s")
        self.job = job


# ---------------------------------------------------------------------------------------------------
# options


class CageOptions(TypedDict, total=False):
    """Options of POST /v1/cages shared by images and polygons; a missing key takes the server default.

    ``method`` analytic | learned | both (server default both), ``pin_radius_mm`` (>= 0, default 0),
    ``model_version`` (default: the default version), ``clearance_mm`` gap between pins and object at
    the start opening (default 2), ``stroke_mm`` the gripper's largest pin-centre separation (150).
    """

    method: Method
    pin_radius_mm: float
    model_version: str
    clearance_mm: float
    stroke_mm: float


class ImageCageOptions(CageOptions, total=False):
    """CageOptions plus the image ones: ``mask`` a binary mask of the same size (skips segmentation),
    ``roi`` (x, y, w, h) px, ``polarity`` auto | dark | light, ``grabcut``, ``filename`` sent with it."""

    mask: ImageSource
    roi: tuple[int, int, int, int]
    polarity: Literal["auto", "dark", "light"]
    grabcut: bool
    filename: str


class Hyperparameters(TypedDict, total=False):
    """POST /v1/models hyperparameters (SPEC §6); a missing key takes the trainer's default."""

    latent_k: int
    mu: float
    lam: float
    bandwidth_factor: float
    design: Literal["constant", "linear", "quadratic"]
    extrapolate: bool
    d_thd: float
    gamma: float
    shortlist: int


_CAGE_KEYS = frozenset(CageOptions.__annotations__)
_IMAGE_KEYS = frozenset(ImageCageOptions.__annotations__)


# ---------------------------------------------------------------------------------------------------
# the calls, described once


@dataclass(frozen=True)
class _Call(Generic[_T]):
    """One HTTP exchange: what to send, and how to read a successful answer."""

    method: str
    path: str
    read: Callable[[httpx.Response], _T]
    json: Any = None
    data: Mapping[str, str] | None = None
    files: Mapping[str, tuple[str, bytes, str]] | None = None
    timeout: float | None = None
    accept: frozenset[int] = field(default_factory=frozenset)  # non-2xx answers that are not errors


def _segment(value: str) -> str:
    if not isinstance(value, str) or not value:
        raise ValueError(f"expected a non-empty string, got {value!r}")
    return quote(value, safe="")


def _read_json(response: httpx.Response) -> Document:
    try:
        doc = response.json()
    except ValueError:
        raise CagenetClientError(
            f"{response.request.method} {response.request.url.path}: expected JSON, got "
            f"{response.headers.get('content-type', 'no content type')}"
        ) from None
    if not isinstance(doc, dict):
        raise CagenetClientError(
            f"{response.request.url.path}: expected a JSON object, got {type(doc).__name__}"
        )
    return doc


def _read_png(response: httpx.Response) -> bytes:
    if not response.content.startswith(b"\x89PNG"):
        raise CagenetClientError(f"{response.request.url.path}: the answer is not a PNG")
    return response.content


def _read_nothing(response: httpx.Response) -> None:
    return None


def _read_text(response: httpx.Response) -> str:
    return response.text


def _read_bytes(source: ImageSource, what: str) -> tuple[bytes, str | None]:
    """(content, file name or None) of bytes, a path or a binary file object."""
    if isinstance(source, bytes | bytearray | memoryview):
        return bytes(source), None
    if isinstance(source, str | os.PathLike):
        path = Path(source)
        try:
            return path.read_bytes(), path.name
        except OSError as error:
            raise CagenetClientError(f"cannot read the {what} {path}: {error.strerror or error}") from None
    if hasattr(source, "read"):
        content = source.read()
        if not isinstance(content, bytes):
            raise TypeError(f"the {what} file must be opened in binary mode")
        name = getattr(source, "name", None)
        return content, Path(name).name if isinstance(name, str) else None
    raise TypeError(f"the {what} must be bytes, a path or a binary file, got {type(source).__name__}")


def _file_part(content: bytes, name: str | None, default_stem: str) -> tuple[str, bytes, str]:
    for magic, media_type, suffix in _IMAGE_TYPES:
        if content.startswith(magic):
            return name or f"{default_stem}.{suffix}", content, media_type
    return name or default_stem, content, "application/octet-stream"


def _form_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value) if isinstance(value, float) else str(value)


def _points(points: Points, what: str) -> list[list[float]]:
    try:
        ring = [[float(p[0]), float(p[1])] for p in points]
    except (TypeError, ValueError, IndexError):
        raise ValueError(f"{what} must be a sequence of [x_mm, y_mm] pairs") from None
    if any(len(p) != 2 for p in points):
        raise ValueError(f"{what} must be a sequence of [x_mm, y_mm] pairs")
    return ring


def _unknown(options: Mapping[str, Any], allowed: frozenset[str], where: str) -> None:
    extra = sorted(set(options) - allowed)
    if extra:
        raise TypeError(f"{where}() got unexpected option(s) {', '.join(extra)}")


class _Calls:
    """Builds every call of the API; the two clients send them."""

    @staticmethod
    def _cage_image(
        image: ImageSource, mm_per_px: float | None, options: ImageCageOptions
    ) -> _Call[Document]:
        _unknown(options, _IMAGE_KEYS, "cage_image")
        content, name = _read_bytes(image, "image")
        files = {"image": _file_part(content, options.get("filename") or name, "image")}
        if "mask" in options:
            mask, mask_name = _read_bytes(options["mask"], "mask")
            files["mask"] = _file_part(mask, mask_name, "mask")
        data: dict[str, str] = {}
        if mm_per_px is not None:
            data["mm_per_px"] = _form_value(mm_per_px)
        if "roi" in options:
            roi = tuple(int(v) for v in options["roi"])
            if len(roi) != 4:
                raise ValueError(f"roi must be (x, y, w, h) px, got {options['roi']!r}")
            data["roi"] = ",".join(str(v) for v in roi)
        for key, value in options.items():
            if key not in ("mask", "filename", "roi"):
                data[key] = _form_value(value)
        return _Call("POST", "/v1/cages", _read_json, data=data, files=files)

    @staticmethod
    def _cage_polygon(points: Points, options: CageOptions) -> _Call[Document]:
        _unknown(options, _CAGE_KEYS, "cage_polygon")
        body: dict[str, Any] = {"polygon_mm": _points(points, "points"), **options}
        return _Call("POST", "/v1/cages", _read_json, json=body)

    @staticmethod
    def _get_cage(result_id: str) -> _Call[Document]:
        return _Call("GET", f"/v1/cages/{_segment(result_id)}", _read_json)

    @staticmethod
    def _plot_png(result_id: str) -> _Call[bytes]:
        return _Call("GET", f"/v1/cages/{_segment(result_id)}/plot.png", _read_png)

    @staticmethod
    def _models() -> _Call[Document]:
        return _Call("GET", "/v1/models", _read_json)

    @staticmethod
    def _model(version: str) -> _Call[Document]:
        return _Call("GET", f"/v1/models/{_segment(version)}", _read_json)

    @staticmethod
    def _train(
        knowledge_base: str,
        include_objects: bool,
        make_default: bool,
        hyperparameters: Hyperparameters,
        timeout: float | None,
    ) -> _Call[Document]:
        _unknown(hyperparameters, frozenset(Hyperparameters.__annotations__), "train")
        body = {
            "knowledge_base": knowledge_base,
            "include_objects": include_objects,
            "make_default": make_default,
            "hyperparameters": dict(hyperparameters),
        }
        return _Call("POST", "/v1/models", _read_json, json=body, timeout=timeout)

    @staticmethod
    def _promote(version: str) -> _Call[Document]:
        return _Call("POST", f"/v1/models/{_segment(version)}/default", _read_json)

    @staticmethod
    def _delete_model(version: str) -> _Call[None]:
        return _Call("DELETE", f"/v1/models/{_segment(version)}", _read_nothing)

    @staticmethod
    def _objects() -> _Call[Document]:
        return _Call("GET", "/v1/objects", _read_json)

    @staticmethod
    def _add_object_polygons(
        name: str, views: Sequence[Points | Mapping[str, Any]], description: str
    ) -> _Call[Document]:
        docs: list[dict[str, Any]] = []
        for i, view in enumerate(views):
            if isinstance(view, Mapping):
                doc: dict[str, Any] = {"polygon_mm": _points(view["polygon_mm"], f"views[{i}].polygon_mm")}
                if view.get("probability") is not None:
                    doc["probability"] = float(view["probability"])
            else:
                doc = {"polygon_mm": _points(view, f"views[{i}]")}
            docs.append(doc)
        body = {"name": name, "description": description, "views": docs}
        return _Call("POST", "/v1/objects", _read_json, json=body)

    @staticmethod
    def _add_object_mesh(name: str, mesh: ImageSource, filename: str | None) -> _Call[Document]:
        content, path_name = _read_bytes(mesh, "mesh")
        part = (filename or path_name or "mesh", content, "application/octet-stream")
        return _Call("POST", "/v1/objects", _read_json, data={"name": name}, files={"file": part})

    @staticmethod
    def _object(name: str) -> _Call[Document]:
        return _Call("GET", f"/v1/objects/{_segment(name)}", _read_json)

    @staticmethod
    def _delete_object(name: str) -> _Call[None]:
        return _Call("DELETE", f"/v1/objects/{_segment(name)}", _read_nothing)

    @staticmethod
    def _job(job_id: str) -> _Call[Document]:
        return _Call("GET", f"/v1/jobs/{_segment(job_id)}", _read_json)

    @staticmethod
    def _health() -> _Call[Document]:
        return _Call("GET", "/healthz", _read_json)

    @staticmethod
    def _ready() -> _Call[Document]:
        # 503 with a Readiness body is an answer (not ready), not an error
        return _Call("GET", "/readyz", _read_json, accept=frozenset({503}))

    @staticmethod
    def _info() -> _Call[Document]:
        return _Call("GET", "/v1/info", _read_json)

    @staticmethod
    def _metrics() -> _Call[str]:
        return _Call("GET", "/metrics", _read_text)


class _Deadline:
    """The polling rule of ``wait_for_job`` and ``wait_until_ready``, shared by both clients."""

    def __init__(self, timeout_s: float, poll_s: float) -> None:
        self.timeout_s, self.poll_s = timeout_s, poll_s
        self.end = time.monotonic() + timeout_s

    def job_done(self, job: Document) -> bool:
        """True when the job succeeded; raises when it failed or time is up."""
        if job.get("status") == "failed":
            raise JobFailedError(job)
        if job.get("status") == "succeeded":
            return True
        if time.monotonic() >= self.end:
            raise JobTimeoutError(job, self.timeout_s)
        return False

    def ready(self, answer: Document | CagenetConnectionError) -> bool:
        """True when ready; raises the last reason once time is up."""
        if isinstance(answer, dict) and answer.get("ready") is True:
            return True
        if time.monotonic() >= self.end:
            why = answer if isinstance(answer, CagenetConnectionError) else answer.get("detail")
            raise CagenetClientError(f"the service was not ready within {self.timeout_s:g} s: {why}")
        return False

    def pause(self) -> float:
        return min(self.poll_s, max(0.0, self.end - time.monotonic()))


def _headers(token: str | None) -> dict[str, str]:
    headers = {"User-Agent": f"cagenet-client/{__version__}", "Accept": "application/json"}
    if token:
        headers["Authorization"] = f"Bearer {token}"
    return headers


def _request_kwargs(call: _Call[Any]) -> dict[str, Any]:
    kwargs: dict[str, Any] = {}
    if call.json is not None:
        kwargs["content"] = json.dumps(call.json, allow_nan=False).encode()
        kwargs["headers"] = {"Content-Type": "application/json"}
    if call.data is not None:
        kwargs["data"] = dict(call.data)
    if call.files is not None:
        kwargs["files"] = dict(call.files)
    if call.timeout is not None:
        kwargs["timeout"] = call.timeout
    return kwargs


def _finish(call: _Call[_T], response: httpx.Response) -> _T:
    if response.is_success or response.status_code in call.accept:
        return call.read(response)
    raise CagenetAPIError.from_response(response)


def _connection_error(error: httpx.TransportError, base_url: str) -> CagenetConnectionError:
    if isinstance(error, httpx.ConnectError):
        message = f"cannot connect to {base_url}: {error or 'connection refused'}"
    elif isinstance(error, httpx.TimeoutException):
        message = f"{base_url} did not answer in time ({type(error).__name__})"
    else:
        message = f"connection to {base_url} failed: {type(error).__name__}: {error}"
    return CagenetConnectionError(message)


# ---------------------------------------------------------------------------------------------------
# the clients


class CagenetClient(_Calls):
    """Synchronous client.

    Parameters
    ----------
    base_url : str
        The service, e.g. ``http://127.0.0.1:8000``.
    token : str or None
        Sent as ``Authorization: Bearer <token>`` (writes need it when the service has one).
    timeout : float
        Seconds for each request (connect, read, write; None: no limit); ``train`` has its own,
        longer default.
    transport : httpx.BaseTransport or None
        For tests (``httpx.MockTransport``) or a custom connection pool.

    Example::

        with CagenetClient("http://127.0.0.1:8000") as cagenet:
            assert cagenet.ready()["ready"]
            doc = cagenet.cage_polygon([[0, 0], [40, 0], [40, 20], [0, 20]], method="analytic")
            x_mm = doc["pin_configurations"][0]["config"]["x_mm"]
    """

    def __init__(
        self,
        base_url: str,
        *,
        token: str | None = None,
        timeout: float | None = DEFAULT_TIMEOUT_S,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        self.base_url = base_url.rstrip("/")
        self._http = httpx.Client(
            base_url=self.base_url, headers=_headers(token), timeout=timeout, transport=transport
        )

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, value: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def close(self) -> None:
        """Close the connection pool (the context manager does it)."""
        self._http.close()

    def _send(self, call: _Call[_T]) -> _T:
        try:
            response = self._http.request(call.method, call.path, **_request_kwargs(call))
        except httpx.TransportError as error:
            raise _connection_error(error, self.base_url) from error
        return _finish(call, response)

    # -- cages

    def cage_image(
        self, image: ImageSource, *, mm_per_px: float | None = None, **options: Unpack[ImageCageOptions]
    ) -> Document:
        """The caging set and pin configurations of the object in a photo (or a binary mask).

        ``image`` bytes, a path or a binary file; ``mm_per_px`` the scale (server default 1); options
        as in :class:`ImageCageOptions`. Returns the result document of SPEC §7 (``id``,
        ``caging_set``, ``pin_configurations``, ...). A 422 ``several-objects`` problem carries the
        candidates' ``bboxes`` in ``error.body``: retry with ``roi=`` one of them.

        >>> doc = cagenet.cage_image("mug.png", mm_per_px=0.5, method="learned")  # doctest: +SKIP
        >>> doc["caging_set"]["learned"]["stable_config"]  # doctest: +SKIP
        {'x_mm': 0.0, 'y_mm': 31.2, 'theta_rad': 0.0}
        """
        return self._send(self._cage_image(image, mm_per_px, options))

    def cage_polygon(self, points: Points, **options: Unpack[CageOptions]) -> Document:
        """The caging set of a silhouette polygon ``points`` (N, 2), mm, any orientation.

        >>> cagenet.cage_polygon([[0, 0], [40, 0], [40, 20], [0, 20]], method="analytic")  # doctest: +SKIP
        """
        return self._send(self._cage_polygon(points, options))

    def get_cage(self, result_id: str) -> Document:
        """A recent result document by its ``id`` (any worker answers; 404 once it has aged out)."""
        return self._send(self._get_cage(result_id))

    def plot_png(self, result_id: str) -> bytes:
        """The picture of a result's exact caging set (PNG bytes; 409 for a ``learned``-only result)."""
        return self._send(self._plot_png(result_id))

    # -- models

    def models(self) -> Document:
        """``{"default": version, "versions": [...]}``."""
        return self._send(self._models())

    def model(self, version: str) -> Document:
        """One version with its full metadata."""
        return self._send(self._model(version))

    def train(
        self,
        knowledge_base: str = "paper",
        *,
        include_objects: bool = True,
        make_default: bool = False,
        timeout: float | None = TRAIN_TIMEOUT_S,
        **hyperparameters: Unpack[Hyperparameters],
    ) -> Document:
        """Train a new version on a built-in knowledge base (plus uploaded objects); returns its document.

        ``knowledge_base`` paper | extended; ``include_objects`` adds the uploaded objects;
        ``make_default`` promotes the new version; ``timeout`` seconds for this request (training runs
        in it; None: the client's timeout); hyperparameters as in :class:`Hyperparameters`.

        >>> v = cagenet.train("paper", make_default=True, latent_k=2)["version"]  # doctest: +SKIP
        """
        return self._send(
            self._train(knowledge_base, include_objects, make_default, hyperparameters, timeout)
        )

    def promote(self, version: str) -> Document:
        """Make ``version`` the default (every worker serves it from its next request)."""
        return self._send(self._promote(version))

    def delete_model(self, version: str) -> None:
        """Delete a version (409 for the default)."""
        self._send(self._delete_model(version))

    # -- objects and jobs

    def objects(self) -> Document:
        """``{"objects": [...]}``: the uploaded knowledge-base objects."""
        return self._send(self._objects())

    def add_object_polygons(
        self, name: str, views: Sequence[Points | Mapping[str, Any]], *, description: str = ""
    ) -> Document:
        """Add an object by the silhouettes of its resting poses, each a polygon (mm) or a mapping
        ``{"polygon_mm": [...], "probability": p}``. ``status`` is ``labelled``, or ``labelling`` with a
        ``job`` to pass to :meth:`wait_for_job`.

        >>> brick = [[0, 0], [40, 0], [40, 20], [0, 20]]
        >>> obj = cagenet.add_object_polygons("brick", [brick])  # doctest: +SKIP
        """
        return self._send(self._add_object_polygons(name, views, description))

    def add_object_mesh(self, name: str, mesh: ImageSource, *, filename: str | None = None) -> Document:
        """Add an object as an STL, OBJ or PLY mesh in mm (bytes, a path or a binary file); the type is
        taken from ``filename`` (or the path's suffix), else sniffed by the service."""
        return self._send(self._add_object_mesh(name, mesh, filename))

    def object(self, name: str) -> Document:
        """An uploaded object with its labelled views."""
        return self._send(self._object(name))

    def delete_object(self, name: str) -> None:
        self._send(self._delete_object(name))

    def job(self, job_id: str) -> Document:
        """A job's document (jobs live in the worker that started them)."""
        return self._send(self._job(job_id))

    def wait_for_job(self, job_id: str, timeout: float = 120.0, *, poll_s: float = JOB_POLL_S) -> Document:
        """Poll a job until it succeeds (its document), fails (:class:`JobFailedError`) or ``timeout``
        seconds pass (:class:`JobTimeoutError`)."""
        deadline = _Deadline(timeout, poll_s)
        while not deadline.job_done(job := self.job(job_id)):
            time.sleep(deadline.pause())
        return job

    # -- system

    def health(self) -> Document:
        return self._send(self._health())

    def ready(self) -> Document:
        """``{"ready": bool, "model_version": ..., "detail": ...}``; not ready is an answer, not an error."""
        return self._send(self._ready())

    def info(self) -> Document:
        """Service version, default model, limits, whether writes need a token."""
        return self._send(self._info())

    def metrics(self) -> str:
        """The Prometheus text exposition of the worker that answered (each worker counts its own)."""
        return self._send(self._metrics())

    def wait_until_ready(self, timeout: float = 60.0, *, poll_s: float = JOB_POLL_S) -> Document:
        """Poll /readyz until the service is up and ready (a robot cell booting with its server);
        refused connections are retried. Raises :class:`CagenetClientError` after ``timeout`` s."""
        deadline = _Deadline(timeout, poll_s)
        while True:
            try:
                answer: Document | CagenetConnectionError = self.ready()
            except CagenetConnectionError as error:
                answer = error
            if deadline.ready(answer):
                assert isinstance(answer, dict)
                return answer
            time.sleep(deadline.pause())


class AsyncCagenetClient(_Calls):
    """Asynchronous client: the methods of :class:`CagenetClient`, awaited.

    Example::

        async with AsyncCagenetClient("http://127.0.0.1:8000") as cagenet:
            docs = await asyncio.gather(*(cagenet.cage_image(p, mm_per_px=0.5) for p in paths))
    """

    def __init__(
        self,
        base_url: str,
        *,
        token: str | None = None,
        timeout: float | None = DEFAULT_TIMEOUT_S,
        transport: httpx.AsyncBaseTransport | None = None,
    ) -> None:
        self.base_url = base_url.rstrip("/")
        self._http = httpx.AsyncClient(
            base_url=self.base_url, headers=_headers(token), timeout=timeout, transport=transport
        )

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(
        self, kind: type[BaseException] | None, value: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        await self._http.aclose()

    async def _send(self, call: _Call[_T]) -> _T:
        try:
            response = await self._http.request(call.method, call.path, **_request_kwargs(call))
        except httpx.TransportError as error:
            raise _connection_error(error, self.base_url) from error
        return _finish(call, response)

    async def cage_image(
        self, image: ImageSource, *, mm_per_px: float | None = None, **options: Unpack[ImageCageOptions]
    ) -> Document:
        """See :meth:`CagenetClient.cage_image`."""
        return await self._send(self._cage_image(image, mm_per_px, options))

    async def cage_polygon(self, points: Points, **options: Unpack[CageOptions]) -> Document:
        """See :meth:`CagenetClient.cage_polygon`."""
        return await self._send(self._cage_polygon(points, options))

    async def get_cage(self, result_id: str) -> Document:
        return await self._send(self._get_cage(result_id))

    async def plot_png(self, result_id: str) -> bytes:
        return await self._send(self._plot_png(result_id))

    async def models(self) -> Document:
        return await self._send(self._models())

    async def model(self, version: str) -> Document:
        return await self._send(self._model(version))

    async def train(
        self,
        knowledge_base: str = "paper",
        *,
        include_objects: bool = True,
        make_default: bool = False,
        timeout: float | None = TRAIN_TIMEOUT_S,
        **hyperparameters: Unpack[Hyperparameters],
    ) -> Document:
        """See :meth:`CagenetClient.train`."""
        return await self._send(
            self._train(knowledge_base, include_objects, make_default, hyperparameters, timeout)
        )

    async def promote(self, version: str) -> Document:
        return await self._send(self._promote(version))

    async def delete_model(self, version: str) -> None:
        await self._send(self._delete_model(version))

    async def objects(self) -> Document:
        return await self._send(self._objects())

    async def add_object_polygons(
        self, name: str, views: Sequence[Points | Mapping[str, Any]], *, description: str = ""
    ) -> Document:
        """See :meth:`CagenetClient.add_object_polygons`."""
        return await self._send(self._add_object_polygons(name, views, description))

    async def add_object_mesh(self, name: str, mesh: ImageSource, *, filename: str | None = None) -> Document:
        return await self._send(self._add_object_mesh(name, mesh, filename))

    async def object(self, name: str) -> Document:
        return await self._send(self._object(name))

    async def delete_object(self, name: str) -> None:
        await self._send(self._delete_object(name))

    async def job(self, job_id: str) -> Document:
        return await self._send(self._job(job_id))

    async def wait_for_job(
        self, job_id: str, timeout: float = 120.0, *, poll_s: float = JOB_POLL_S
    ) -> Document:
        """See :meth:`CagenetClient.wait_for_job`."""
        deadline = _Deadline(timeout, poll_s)
        while not deadline.job_done(job := await self.job(job_id)):
            await asyncio.sleep(deadline.pause())
        return job

    async def health(self) -> Document:
        return await self._send(self._health())

    async def ready(self) -> Document:
        return await self._send(self._ready())

    async def info(self) -> Document:
        return await self._send(self._info())

    async def metrics(self) -> str:
        return await self._send(self._metrics())

    async def wait_until_ready(self, timeout: float = 60.0, *, poll_s: float = JOB_POLL_S) -> Document:
        """See :meth:`CagenetClient.wait_until_ready`."""
        deadline = _Deadline(timeout, poll_s)
        while True:
            try:
                answer: Document | CagenetConnectionError = await self.ready()
            except CagenetConnectionError as error:
                answer = error
            if deadline.ready(answer):
                assert isinstance(answer, dict)
                return answer
            await asyncio.sleep(deadline.pause())
