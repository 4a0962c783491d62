"""app.client against httpx.MockTransport: the requests it builds, the answers it reads, the errors it
raises, for the sync and the async client alike (every test runs on both)."""

from __future__ import annotations

import asyncio
import inspect
import json
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import pytest

from app.client import (
    AsyncCagenetClient,
    CagenetAPIError,
    CagenetClient,
    CagenetClientError,
    CagenetConnectionError,
    JobFailedError,
    JobTimeoutError,
)

BASE = "http://cagenet.test"
PNG = b"\x89PNG\r\n\x1a\n" + b"\x00" * 24
SQUARE = [[0.0, 0.0], [40.0, 0.0], [40.0, 40.0], [0.0, 40.0]]
Handler = Callable[[httpx.Request], httpx.Response]


def problem(status: int, slug: str, title: str, detail: str, **extra: Any) -> httpx.Response:
    body = {
        "type": f"urn:cagenet:problem:{slug}",
        "title": title,
        "status": status,
        "detail": detail,
        **extra,
    }
    return httpx.Response(status, json=body, headers={"content-type": "application/problem+json"})


def call(
    kind: str, handler: Handler, name: str, /, *args: Any, token: str | None = None, **kwargs: Any
) -> Any:
    """``client.<name>(*args, **kwargs)`` on a client of ``kind`` (sync or async) talking to ``handler``."""
    if kind == "sync":
        with CagenetClient(BASE, token=token, transport=httpx.MockTransport(handler)) as client:
            return getattr(client, name)(*args, **kwargs)

    async def main() -> Any:
        async with AsyncCagenetClient(BASE, token=token, transport=httpx.MockTransport(handler)) as client:
            result = getattr(client, name)(*args, **kwargs)
            assert inspect.isawaitable(result)
            return await result

    return asyncio.run(main())


class Recorder:
    """A handler that answers ``response`` and keeps the requests it saw."""

    def __init__(self, response: httpx.Response | Callable[[httpx.Request], httpx.Response]) -> None:
        self.response = response
        self.requests: list[httpx.Request] = []

    def __call__(self, request: httpx.Request) -> httpx.Response:
        request.read()
        self.requests.append(request)
        return self.response(request) if callable(self.response) else self.response

    @property
    def last(self) -> httpx.Request:
        return self.requests[-1]


def multipart(request: httpx.Request) -> dict[str, tuple[str | None, str | None, bytes]]:
    """name -> (file name, content type, content) of a multipart/form-data body."""
    import email.parser
    import email.policy

    head = f"Content-Type: {request.headers['content-type']}\r\n\r\n".encode()
    message = email.parser.BytesParser(policy=email.policy.HTTP).parsebytes(head + request.content)
    parts: dict[str, tuple[str | None, str | None, bytes]] = {}
    for part in message.iter_parts():
        name = part.get_param("name", header="content-disposition")
        payload = part.get_payload(decode=True)
        assert isinstance(name, str) and isinstance(payload, bytes)
        file_name = part.get_filename()
        parts[name] = (file_name, part.get_content_type() if file_name else None, payload)
    return parts


KINDS = pytest.mark.parametrize("kind", ["sync", "async"])


@KINDS
def test_cage_polygon_sends_json_and_returns_the_document(kind: str) -> None:
    rec = Recorder(httpx.Response(200, json={"id": "a" * 32, "caging_set": {}}))
    doc = call(kind, rec, "cage_polygon", SQUARE, method="analytic", pin_radius_mm=1.5)
    assert doc == {"id": "a" * 32, "caging_set": {}}
    assert rec.last.method == "POST"
    assert rec.last.url == f"{BASE}/v1/cages"
    assert rec.last.headers["content-type"] == "application/json"
    assert json.loads(rec.last.content) == {"polygon_mm": SQUARE, "method": "analytic", "pin_radius_mm": 1.5}
    assert rec.last.headers["user-agent"].startswith("cagenet-client/")
    assert "authorization" not in rec.last.headers


@KINDS
def test_cage_image_sends_multipart_with_only_the_given_fields(kind: str, tmp_path: Path) -> None:
    path = tmp_path / "mug.png"
    path.write_bytes(PNG)
    mask = b"BM" + b"\x00" * 10
    rec = Recorder(httpx.Response(200, json={"id": "b" * 32}))
    call(
        kind,
        rec,
        "cage_image",
        path,
        mm_per_px=0.25,
        method="both",
        roi=(1, 2, 30, 40),
        grabcut=True,
        mask=mask,
    )
    assert rec.last.headers["content-type"].startswith("multipart/form-data; boundary=")
    parts = multipart(rec.last)
    assert parts["image"] == ("mug.png", "image/png", PNG)
    assert parts["mask"] == ("mask.bmp", "image/bmp", mask)
    fields = {k: v[2].decode() for k, v in parts.items() if v[0] is None}
    assert fields == {"mm_per_px": "0.25", "method": "both", "roi": "1,2,30,40", "grabcut": "true"}


@KINDS
def test_cage_image_from_bytes_and_file_objects(kind: str, tmp_path: Path) -> None:
    rec = Recorder(httpx.Response(200, json={"id": "c" * 32}))
    call(kind, rec, "cage_image", PNG)
    parts = multipart(rec.last)
    assert parts == {"image": ("image.png", "image/png", PNG)}  # no scale: the server's default
    (tmp_path / "photo.jpg").write_bytes(b"\xff\xd8\xff" + b"\x00" * 8)
    with (tmp_path / "photo.jpg").open("rb") as f:
        call(kind, rec, "cage_image", f, mm_per_px=1, filename="cam0.jpg")
    parts = multipart(rec.last)
    assert parts["image"][:2] == ("cam0.jpg", "image/jpeg")
    assert parts["mm_per_px"][2] == b"1"


@KINDS
def test_a_token_is_sent_as_bearer(kind: str) -> None:
    rec = Recorder(httpx.Response(201, json={"version": "v0002"}))
    doc = call(kind, rec, "train", "extended", make_default=True, latent_k=3, gamma=2.0, token="s3cret")
    assert doc == {"version": "v0002"}
    assert rec.last.headers["authorization"] == "Bearer s3cret"
    assert json.loads(rec.last.content) == {
        "knowledge_base": "extended",
        "include_objects": True,
        "make_default": True,
        "hyperparameters": {"latent_k": 3, "gamma": 2.0},
    }
    assert rec.last.extensions["timeout"]["read"] == 600.0  # training runs in the request


@KINDS
@pytest.mark.parametrize(
    ("method", "args", "verb", "path"),
    [
        ("get_cage", ("d" * 32,), "GET", "/v1/cages/" + "d" * 32),
        ("models", (), "GET", "/v1/models"),
        ("model", ("v0001",), "GET", "/v1/models/v0001"),
        ("promote", ("v0002",), "POST", "/v1/models/v0002/default"),
        ("objects", (), "GET", "/v1/objects"),
        ("object", ("brick",), "GET", "/v1/objects/brick"),
        ("job", ("e" * 32,), "GET", "/v1/jobs/" + "e" * 32),
        ("health", (), "GET", "/healthz"),
        ("ready", (), "GET", "/readyz"),
        ("info", (), "GET", "/v1/info"),
        ("model", ("../default",), "GET", "/v1/models/..%2Fdefault"),  # one path segment, always
    ],
)
def test_json_getters_hit_their_paths(
    kind: str, method: str, args: tuple[str, ...], verb: str, path: str
) -> None:
    rec = Recorder(httpx.Response(200, json={"ok": True}))
    assert call(kind, rec, method, *args) == {"ok": True}
    assert rec.last.method == verb
    assert rec.last.url.raw_path.decode() == path


@KINDS
def test_metrics_are_text(kind: str) -> None:
    text = "# HELP cagenet_http_requests_total ...\ncagenet_http_requests_total 1.0\n"
    rec = Recorder(httpx.Response(200, text=text, headers={"content-type": "text/plain; version=0.0.4"}))
    assert call(kind, rec, "metrics") == text
    assert rec.last.url.path == "/metrics"


@KINDS
def test_deletes_return_none(kind: str) -> None:
    rec = Recorder(httpx.Response(204))
    assert call(kind, rec, "delete_model", "v0002", token="t") is None
    assert (rec.last.method, rec.last.url.path) == ("DELETE", "/v1/models/v0002")
    assert call(kind, rec, "delete_object", "brick") is None
    assert (rec.last.method, rec.last.url.path) == ("DELETE", "/v1/objects/brick")


@KINDS
def test_plot_png_returns_bytes_and_checks_them(kind: str) -> None:
    rec = Recorder(httpx.Response(200, content=PNG, headers={"content-type": "image/png"}))
    assert call(kind, rec, "plot_png", "f" * 32) == PNG
    assert rec.last.url.path == f"/v1/cages/{'f' * 32}/plot.png"
    with pytest.raises(CagenetClientError, match="not a PNG"):
        call(kind, Recorder(httpx.Response(200, text="<html>")), "plot_png", "f" * 32)


@KINDS
def test_objects_from_polygons_and_meshes(kind: str, tmp_path: Path) -> None:
    rec = Recorder(httpx.Response(201, json={"name": "brick", "status": "labelled"}))
    views = [SQUARE, {"polygon_mm": SQUARE, "probability": 0.25}]
    assert call(kind, rec, "add_object_polygons", "brick", views, description="a brick")["name"] == "brick"
    assert json.loads(rec.last.content) == {
        "name": "brick",
        "description": "a brick",
        "views": [{"polygon_mm": SQUARE}, {"polygon_mm": SQUARE, "probability": 0.25}],
    }
    mesh = tmp_path / "cube.stl"
    mesh.write_bytes(b"solid cube\nendsolid cube\n")
    call(kind, rec, "add_object_mesh", "cube", mesh)
    parts = multipart(rec.last)
    assert parts["name"][2] == b"cube"
    assert parts["file"][0] == "cube.stl" and parts["file"][2] == mesh.read_bytes()


@KINDS
def test_a_problem_raises_with_its_members(kind: str) -> None:
    answer = problem(
        422, "several-objects", "Several objects in the image", "3 objects", count=3, bboxes=[[1, 2, 3, 4]]
    )
    answer.headers["retry-after"] = "5"
    with pytest.raises(CagenetAPIError) as caught:
        call(kind, Recorder(answer), "cage_image", PNG, mm_per_px=0.5)
    error = caught.value
    assert (error.status, error.title, error.detail) == (422, "Several objects in the image", "3 objects")
    assert error.type == "urn:cagenet:problem:several-objects" and error.slug == "several-objects"
    assert error.body["bboxes"] == [[1, 2, 3, 4]] and error.body["count"] == 3
    assert error.headers["retry-after"] == "5"
    assert str(error) == "422 Several objects in the image: 3 objects"


@KINDS
def test_an_error_that_is_not_a_problem_still_raises_the_api_error(kind: str) -> None:
    answer = httpx.Response(502, text="<html><body>Bad   gateway\n</body></html>")
    with pytest.raises(CagenetAPIError) as caught:
        call(kind, Recorder(answer), "models")
    error = caught.value
    assert (error.status, error.type, error.title) == (502, "about:blank", "Bad Gateway")
    assert error.detail == "<html><body>Bad gateway </body></html>"
    assert error.body == "<html><body>Bad   gateway\n</body></html>"


@KINDS
def test_a_success_without_json_is_a_client_error(kind: str) -> None:
    with pytest.raises(CagenetClientError, match="expected JSON"):
        call(kind, Recorder(httpx.Response(200, text="hello")), "info")
    with pytest.raises(CagenetClientError, match="expected a JSON object"):
        call(kind, Recorder(httpx.Response(200, json=[1, 2])), "info")


@KINDS
def test_not_ready_is_an_answer(kind: str) -> None:
    body = {"ready": False, "model_version": None, "detail": "NoDefaultModelError: ..."}
    assert call(kind, Recorder(httpx.Response(503, json=body)), "ready") == body
    with pytest.raises(CagenetAPIError):  # 503 elsewhere is an error
        call(kind, Recorder(problem(503, "no-model", "No model", "none")), "cage_polygon", SQUARE)


@KINDS
def test_connection_refused_raises_the_connection_error(kind: str) -> None:
    def refuse(request: httpx.Request) -> httpx.Response:
        raise httpx.ConnectError("[Errno 111] Connection refused", request=request)

    with pytest.raises(
        CagenetConnectionError, match=r"cannot connect to http://cagenet\.test: .*refused"
    ) as caught:
        call(kind, refuse, "health")
    assert isinstance(caught.value.__cause__, httpx.ConnectError)

    def slow(request: httpx.Request) -> httpx.Response:
        raise httpx.ReadTimeout("timed out", request=request)

    with pytest.raises(CagenetConnectionError, match="did not answer in time"):
        call(kind, slow, "health")


def _jobs(*statuses: str, error: str | None = None) -> Recorder:
    answers = iter(statuses)

    def answer(request: httpx.Request) -> httpx.Response:
        status = next(answers)
        doc = {"id": "j" * 32, "kind": "label-object", "subject": "brick", "status": status}
        return httpx.Response(200, json=doc | {"error": error if status == "failed" else None})

    return Recorder(answer)


@KINDS
def test_wait_for_job(kind: str) -> None:
    rec = _jobs("queued", "running", "succeeded")
    assert call(kind, rec, "wait_for_job", "j" * 32, 5.0, poll_s=0.0)["status"] == "succeeded"
    assert len(rec.requests) == 3
    with pytest.raises(JobFailedError, match="no cage anywhere") as failed:
        call(
            kind,
            _jobs("running", "failed", error="no cage anywhere"),
            "wait_for_job",
            "j" * 32,
            5.0,
            poll_s=0.0,
        )
    assert failed.value.job["status"] == "failed"
    with pytest.raises(JobTimeoutError, match="still running after 0 s") as late:
        call(kind, _jobs(*["running"] * 3), "wait_for_job", "j" * 32, 0.0)
    assert isinstance(late.value, TimeoutError)


@KINDS
def test_wait_until_ready_retries_refused_connections(kind: str) -> None:
    answers = iter(["refuse", "not ready", "ready"])

    def handler(request: httpx.Request) -> httpx.Response:
        step = next(answers)
        if step == "refuse":
            raise httpx.ConnectError("refused", request=request)
        return httpx.Response(
            200 if step == "ready" else 503, json={"ready": step == "ready", "detail": step}
        )

    assert call(kind, handler, "wait_until_ready", 5.0, poll_s=0.0)["ready"] is True

    def refuse(request: httpx.Request) -> httpx.Response:
        raise httpx.ConnectError("refused", request=request)

    with pytest.raises(CagenetClientError, match="not ready within 0 s: cannot connect"):
        call(kind, refuse, "wait_until_ready", 0.0)


@KINDS
def test_bad_arguments_are_refused_before_sending(kind: str, tmp_path: Path) -> None:
    rec = Recorder(httpx.Response(200, json={}))
    with pytest.raises(TypeError, match="unexpected option"):
        call(kind, rec, "cage_polygon", SQUARE, mm_per_px=2.0)
    with pytest.raises(ValueError, match=r"\[x_mm, y_mm\] pairs"):
        call(kind, rec, "cage_polygon", [[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 1.0, 1.0]])
    with pytest.raises(ValueError, match="roi"):
        call(kind, rec, "cage_image", PNG, roi=(1, 2, 3))
    with pytest.raises(CagenetClientError, match="cannot read the image"):
        call(kind, rec, "cage_image", tmp_path / "missing.png")
    with pytest.raises(ValueError, match="non-empty"):
        call(kind, rec, "get_cage", "")
    assert rec.requests == []


def test_both_clients_offer_the_same_methods() -> None:
    def public(cls: type) -> dict[str, inspect.Signature]:
        return {
            name: inspect.signature(fn)
            for name, fn in inspect.getmembers(cls, inspect.isfunction)
            if not name.startswith("_") and name not in ("close", "aclose")
        }

    sync, asynchronous = public(CagenetClient), public(AsyncCagenetClient)
    assert sync.keys() == asynchronous.keys()
    assert all(inspect.iscoroutinefunction(getattr(AsyncCagenetClient, name)) for name in asynchronous)
    for name, signature in sync.items():
        assert list(signature.parameters) == list(asynchronous[name].parameters), name
    expected = {
        "cage_image", "cage_polygon", "get_cage", "plot_png", "models", "model", "train", "promote",
        "delete_model", "objects", "add_object_polygons", "add_object_mesh", "object", "delete_object",
        "job", "wait_for_job", "health", "ready", "info", "metrics", "wait_until_ready",
    }  # fmt: skip
    assert set(sync) == expected


def test_the_client_loads_neither_the_web_stack_nor_the_core() -> None:
    code = (
        "import sys, app.client\n"
        "heavy = ('fastapi', 'starlette', 'pydantic', 'uvicorn', 'numpy', 'scipy', 'cv2', 'numba')\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in heavy or m.startswith('app.')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "['app.client']"
