"""Access (issue 9): the token guards every write, reads stay open, a name cannot reach outside the
store, and an upload over the byte limit is cut off early.

- Every POST/PUT/PATCH/DELETE operation of the application's own OpenAPI document, so a write added
  later is covered without editing this file, refuses a missing, malformed or wrong token (401 with
  ``WWW-Authenticate``, 403) and gets past the check with the right one; every GET answers without a
  token. The one open POST (a caging computation) is named below with its reason. The token is
  compared by ``hmac.compare_digest`` (constant time): the test replaces it and sees the decision
  follow.
- Every name, version or id in a path (found from the same document) and every name in a request
  body is refused with a 4xx problem when it holds ``..``, a slash, NUL, a backslash, is empty, too
  long, a Unicode lookalike or starts with a dot: 422 for a name the caller chooses, 404 for an id the
  service made. Across the whole battery no file of the store changes and none appears outside it.
- The same against a real ``cagenet serve`` (tests/live.py) over raw sockets, where nothing
  normalises ``..`` away: writes need the token; a declared Content-Length over the limit is answered
  413 before any of the body is sent; a chunked upload (JSON, a multipart image, a multipart mesh) is
  answered 413 about the limit in, the server then closes the connection instead of reading on, and
  the worker's peak RSS does not grow by anything near the 200 MB the client meant to send.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import re
import select
import shutil
import socket
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi.testclient import TestClient

from app.api import Settings, create_app
from tests.api.conftest import GRID, RECTANGLE, scene
from tests.live import ROOT, LiveServer, live_server

TOKEN = "access-token-5f2c9e"
WRITE_METHODS = ("post", "put", "patch", "delete")
#: POSTs that need no token, each with its reason; the test fails if one stops existing
OPEN_POSTS = {
    ("post", "/v1/cages"): "a computation: its result goes to the recent-results cache, not to the "
    "store (SPEC §7 makes models and objects the writes) and the web page posts it without a token",
}
#: a value for each path parameter that reaches the operation's own checks; a new parameter fails
#: test_every_path_parameter_has_a_battery until it is given one here and a kind below
SAMPLES = {"version": "v0001", "name": "absent-name", "result_id": "0" * 32, "job_id": "0" * 32}
#: names the caller chooses (a malformed one is 422) and ids the service made (one that cannot be
#: an id cannot exist: 404)
NAME_PARAMETERS = {"version", "name"}
ID_PARAMETERS = {"result_id", "job_id"}

# Bad names as one URL path segment, percent-encoded so that the client sends them as they are (an
# encoded slash reaches the router decoded: a route miss, 404 or 405, is a refusal too).
BAD_SEGMENTS = {
    "dot-dot": "%2E%2E",
    "dot-dot-slash": "..%2F..%2F..%2Fetc%2Fpasswd",
    "slash": "a%2Fb",
    "leading-slash": "%2Fetc%2Fpasswd",
    "nul": "a%00b",
    "trailing-nul": "v0001%00",
    "backslash": "..%5C..%5Cwin.ini",
    "over-long-65": "a" * 65,
    "over-long-300": "b" * 300,
    "over-long-version": "v" + "0" * 300,
    "empty": "",
    "fullwidth-digits": "v%EF%BC%90%EF%BC%90%EF%BC%90%EF%BC%91",  # v０００１
    "fullwidth-dots": "%EF%BC%8E%EF%BC%8E",  # ．． (NFKC: "..")
    "one-dot-leaders": "%E2%80%A4%E2%80%A4",  # ․․
    "cyrillic-a": "pl%D0%B0te",  # plаte
    "zero-width-space": "pla%E2%80%8Bte",
    "right-to-left-override": "%E2%80%AEetalp",
    "leading-dot": ".hidden",
    "dot": "%2E",
    "three-dots": "...",
    "trailing-newline": "v0001%0A",
    "space": "%20v0001",
    "double-encoded-dots": "%252E%252E",
    "tilde": "~root",
    "colon": "C:win",
    "glob": "%2A",
}

# Bad names as strings in a body (JSON or a multipart field).
BAD_NAMES = {
    "dot-dot": "..",
    "dot-dot-slash": "../../../etc/passwd",
    "slash": "a/b",
    "absolute": "/etc/passwd",
    "nul": "a\x00b",
    "backslash": "..\\..\\win.ini",
    "over-long-65": "a" * 65,
    "over-long-300": "b" * 300,
    "empty": "",
    "fullwidth": "\uff50\uff4c\uff41\uff54\uff45",  # plate in fullwidth letters
    "fullwidth-dots": "\uff0e\uff0e",  # NFKC: ".."
    "cyrillic-a": "pl\u0430te",
    "zero-width-space": "pla\u200bte",
    "leading-dot": ".hidden",
    "dot": ".",
    "inner-dot-dot": "a..b",
    "trailing-newline": "plate\n",
    "space": " plate",
    "tilde": "~root",
    "drive": "C:\\win",
}

SQUARE = [[0.0, 0.0], [40.0, 0.0], [40.0, 40.0], [0.0, 40.0]]
PAIRS = [
    {"px": [100.0 + 2 * x, 170.0 - 2 * y], "table_mm": [x, y]}
    for x, y in ((0, 0), (80, 0), (80, 60), (0, 60))
]

LIMIT = 2_000_000
UPLOAD_BYTES = 200_000_000
FRAME_BYTES = 64 * 1024
#: the client's send buffer: small, so that what the kernel holds for it is not counted as "sent"
CLIENT_SNDBUF = 256 * 1024
#: the server's receive buffer grows to a few MB on loopback (net.ipv4.tcp_rmem); this is the slack
#: allowed between what the server read (the limit) and what the client got out before the answer
SOCKET_SLACK = 16_000_000
RSS_GROWTH_LIMIT = 50_000_000


# ---------------------------------------------------------------------------------------------------
# an application with a token, everything it writes under tmp_path/root


@dataclass
class Service:
    client: TestClient
    root: Path


@pytest.fixture
def service(tmp_path: Path) -> Iterator[Service]:
    root = tmp_path / "root"
    shutil.copytree(ROOT / "model_store", root / "model_store")
    settings = Settings(
        store=root / "model_store",
        grid=GRID,
        results_dir=root / "results",
        label_cache=root / "labels",
        api_token=TOKEN,
        sync_label_seconds=60.0,
    )
    with TestClient(create_app(settings), raise_server_exceptions=False) as client:
        yield Service(client, root)


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def operations(document: dict[str, Any]) -> list[tuple[str, str, dict[str, Any]]]:
    """(method, path template, operation) of every operation in an OpenAPI document."""
    return [
        (method, path, operation)
        for path, item in document["paths"].items()
        for method, operation in item.items()
        if method in ("get", "put", "post", "delete", "patch", "head", "options")
    ]


def writes(document: dict[str, Any]) -> list[tuple[str, str]]:
    return [
        (method, path)
        for method, path, _ in operations(document)
        if method in WRITE_METHODS and (method, path) not in OPEN_POSTS
    ]


def path_parameters(path: str) -> list[str]:
    return re.findall(r"\{(\w+)\}", path)


def filled(path: str, **values: str) -> str:
    """``path`` with each ``{parameter}`` replaced by ``values`` or else its sample."""
    return re.sub(r"\{(\w+)\}", lambda m: values.get(m.group(1), SAMPLES.get(m.group(1), "x")), path)


def is_problem(response: httpx.Response) -> bool:
    content_type: str = response.headers.get("content-type", "")
    return content_type.startswith("application/problem+json")


def tree(folder: Path) -> dict[str, str]:
    """Every file and folder under ``folder`` (relative path -> sha256, or "dir")."""
    found: dict[str, str] = {}
    for path in sorted(folder.rglob("*")):
        relative = str(path.relative_to(folder))
        found[relative] = "dir" if path.is_dir() else hashlib.sha256(path.read_bytes()).hexdigest()
    return found


# ---------------------------------------------------------------------------------------------------
# the token


def test_the_writes_are_every_non_get_operation_and_declare_the_token(service: Service) -> None:
    document = service.client.get("/openapi.json").json()
    found = {(method, path) for method, path, _ in operations(document)}
    assert set(OPEN_POSTS) <= found, "an open POST named here no longer exists: remove it"
    guarded = writes(document)
    # the writes of SPEC §7 (train, promote, delete a model; add, delete an object and a calibration)
    # at least, so a document read wrong cannot pass by having none
    assert len(guarded) >= 7, guarded
    operation = {(m, p): op for m, p, op in operations(document)}
    undeclared = [w for w in guarded if operation[w].get("security") != [{"bearer": []}]]
    assert undeclared == [], "writes whose OpenAPI operation does not say it needs the bearer token"
    assert all("security" not in operation[o] for o in OPEN_POSTS)


def test_every_write_refuses_a_missing_or_malformed_token(service: Service) -> None:
    malformed: dict[str, dict[str, str]] = {
        "no header": {},
        "empty header": {"Authorization": ""},
        "Basic": {"Authorization": "Basic YWRtaW46" + TOKEN},
        "Bearer alone": {"Authorization": "Bearer"},
        "Bearer and a space": {"Authorization": "Bearer "},
        "no scheme": {"Authorization": TOKEN},
        "Token scheme": {"Authorization": f"Token {TOKEN}"},
        "scheme glued on": {"Authorization": f"Bearer:{TOKEN}"},
    }
    # a body FastAPI would reject (422) if it parsed it before checking the token
    bodies: dict[str, dict[str, Any]] = {
        "no body": {},
        "undecodable JSON": {"content": b"{not json", "headers": {"Content-Type": "application/json"}},
    }
    failures = []
    checked = 0
    for method, path in writes(service.client.get("/openapi.json").json()):
        for header_name, headers in malformed.items():
            for body_name, body in bodies.items():
                request_headers = {**body.get("headers", {}), **headers}
                r = service.client.request(
                    method, filled(path), headers=request_headers, content=body.get("content")
                )
                checked += 1
                challenge = r.headers.get("www-authenticate", "")
                if not (r.status_code == 401 and is_problem(r) and challenge.startswith("Bearer")):
                    failures.append(f"{method.upper()} {path} [{header_name}, {body_name}]: {r.status_code}")
                elif r.json()["type"] != "urn:cagenet:problem:unauthorized":
                    failures.append(f"{method.upper()} {path} [{header_name}]: {r.json()['type']}")
    assert failures == []
    assert checked >= 7 * len(malformed) * len(bodies)


def test_every_write_refuses_a_wrong_token(service: Service) -> None:
    wrong = {
        "another token": "not-the-token",
        "one character more": TOKEN + "x",
        "one character less": TOKEN[:-1],
        "upper case": TOKEN.upper(),
        "twice": f"{TOKEN} {TOKEN}",
        "prefix": TOKEN[:4],
    }
    failures = []
    for method, path in writes(service.client.get("/openapi.json").json()):
        for name, token in wrong.items():
            r = service.client.request(method, filled(path), headers=bearer(token))
            if not (r.status_code == 403 and is_problem(r) and r.json()["type"].endswith(":forbidden")):
                failures.append(f"{method.upper()} {path} [{name}]: {r.status_code}")
    assert failures == []


def test_every_write_takes_the_right_token(service: Service) -> None:
    """Past the check: the request may still fail (no body, an absent name, v0001 is the default and
    cannot be deleted), but not for its token, and not with a 5xx."""
    failures = []
    for method, path in writes(service.client.get("/openapi.json").json()):
        # the scheme is case-insensitive (RFC 9110 §11.1)
        for authorization in (f"Bearer {TOKEN}", f"bearer {TOKEN}", f"BEARER {TOKEN}"):
            r = service.client.request(method, filled(path), headers={"Authorization": authorization})
            if r.status_code in (401, 403) or r.status_code >= 500:
                failures.append(f"{method.upper()} {path} [{authorization.split()[0]}]: {r.status_code}")
    assert failures == []
    assert service.client.get("/v1/models").json()["default"] == "v0001"


def test_every_read_is_open_without_a_token(service: Service) -> None:
    document = service.client.get("/openapi.json").json()
    reads = [path for method, path, _ in operations(document) if method == "get"]
    assert len(reads) >= 10, reads
    failures = []
    for path in [*reads, "/openapi.json", "/docs"]:
        r = service.client.get(filled(path))
        if r.status_code in (401, 403) or r.status_code >= 500:
            failures.append(f"GET {path}: {r.status_code}")
    assert failures == []


def test_the_token_decision_is_hmac_compare_digest(service: Service, monkeypatch: pytest.MonkeyPatch) -> None:
    """Constant time: the decision is compare_digest's, on the given and the configured token."""
    compare_digest = hmac.compare_digest
    calls: list[tuple[bytes, bytes]] = []

    def recorded(given: bytes, expected: bytes) -> bool:
        calls.append((given, expected))
        return compare_digest(given, expected)

    monkeypatch.setattr("app.api.auth.hmac.compare_digest", recorded)
    promote = "/v1/models/v0001/default"
    assert service.client.post(promote, headers=bearer("wrong")).status_code == 403
    assert calls == [(b"wrong", TOKEN.encode())]
    assert service.client.post(promote, headers=bearer(TOKEN)).status_code == 200
    assert calls[1:] and set(calls[1:]) == {(TOKEN.encode(), TOKEN.encode())}

    monkeypatch.setattr("app.api.auth.hmac.compare_digest", lambda given, expected: False)
    assert service.client.post(promote, headers=bearer(TOKEN)).status_code == 403


# ---------------------------------------------------------------------------------------------------
# names


def test_every_path_parameter_has_a_battery(service: Service) -> None:
    document = service.client.get("/openapi.json").json()
    parameters = {p for _, path, _ in operations(document) for p in path_parameters(path)}
    assert parameters == NAME_PARAMETERS | ID_PARAMETERS, "a new path parameter: give it a sample and a kind"
    assert set(SAMPLES) == parameters


def expected_refusals(parameter: str, segment: str) -> set[int]:
    if segment == "" or "%2F" in segment:
        return {404, 405}  # the path no longer matches this route (or matches one without the method)
    return {422} if parameter in NAME_PARAMETERS else {404}


def test_bad_names_in_paths_are_refused_and_touch_no_file(service: Service, tmp_path: Path) -> None:
    document = service.client.get("/openapi.json").json()
    before, around = tree(tmp_path), sorted(os.listdir(tmp_path.parent))
    failures, checked = [], 0
    for method, path, _ in operations(document):
        for parameter in path_parameters(path):
            for label, segment in BAD_SEGMENTS.items():
                r = service.client.request(
                    method, filled(path, **{parameter: segment}), headers=bearer(TOKEN)
                )
                checked += 1
                wanted = expected_refusals(parameter, segment)
                if r.status_code not in wanted or not is_problem(r):
                    failures.append(
                        f"{method.upper()} {path} {parameter}={label}: {r.status_code} {r.text[:120]}"
                    )
                elif str(service.root) in r.text or "root:" in r.text:
                    failures.append(f"{method.upper()} {path} {parameter}={label}: a server path or file")
    assert failures == []
    # 13 operations with a path parameter, 26 values each, at the time of writing
    assert checked >= 10 * len(BAD_SEGMENTS), checked
    assert tree(tmp_path) == before, "a refused name changed a file"
    assert sorted(os.listdir(tmp_path.parent)) == around, "a refused name made a file outside the store"

    # the same routes with a good name that does not exist answer their own 404
    for path, slug in (
        ("/v1/models/v0999", "unknown-model-version"),
        ("/v1/objects/absent-name", "unknown-object"),
        ("/v1/calibrations/absent-name", "unknown-calibration"),
        ("/v1/cages/" + "0" * 32, "unknown-result"),
        ("/v1/jobs/" + "0" * 32, "unknown-job"),
    ):
        r = service.client.get(path)
        assert (r.status_code, r.json()["type"]) == (404, f"urn:cagenet:problem:{slug}"), path


def body_requests(name: str) -> dict[str, tuple[str, dict[str, Any]]]:
    """Every request body that carries a name the service makes a path of (or looks one up by), with
    ``name`` in it, and the word the refusal's detail must name. The rest of each body is valid, so
    the name is what gets it refused."""
    image = scene((100, 80, 120, 80))
    return {
        "object (JSON)": (
            "name",
            {"url": "/v1/objects", "json": {"name": name, "views": [{"polygon_mm": SQUARE}]}},
        ),
        "object (mesh)": (
            "object name",
            # the name is checked before the mesh is parsed: any bytes do
            {
                "url": "/v1/objects",
                "data": {"name": name},
                "files": {"file": ("part.stl", b"solid part\nendsolid part\n", "model/stl")},
            },
        ),
        "calibration (pairs)": (
            "calibration name",
            {"url": "/v1/calibrations", "json": {"name": name, "pairs": PAIRS}},
        ),
        "calibration (markers)": (
            "calibration name",
            {
                "url": "/v1/calibrations",
                "data": {"name": name, "layout": "{}"},
                "files": {"image": ("markers.png", image, "image/png")},
            },
        ),
        "model version of a cage (JSON)": (
            "version",
            {
                "url": "/v1/cages",
                "json": {"polygon_mm": RECTANGLE, "method": "learned", "model_version": name},
            },
        ),
        "model version of a cage (image)": (
            "version",
            {
                "url": "/v1/cages",
                "data": {"mm_per_px": "0.5", "method": "learned", "model_version": name},
                "files": {"image": ("part.png", image, "image/png")},
            },
        ),
        "calibration of a cage": (
            "calibration name",
            {
                "url": "/v1/cages",
                "json": {"polygon_mm": RECTANGLE, "method": "analytic", "calibration": name},
            },
        ),
        "calibration version of a cage": (
            "version",
            {
                "url": "/v1/cages",
                "json": {"polygon_mm": RECTANGLE, "method": "analytic", "calibration": f"table@{name}"},
            },
        ),
        "knowledge base of a training": (
            "knowledge_base",
            {"url": "/v1/models", "json": {"knowledge_base": name}},
        ),
    }


def test_bad_names_in_bodies_are_refused_and_touch_no_file(service: Service, tmp_path: Path) -> None:
    before, around = tree(tmp_path), sorted(os.listdir(tmp_path.parent))
    failures, checked = [], 0
    for label, name in BAD_NAMES.items():
        for kind, (why, request) in body_requests(name).items():
            if kind == "calibration version of a cage" and name == "":
                continue  # "table@" names no version, which means the latest: a valid reference
            r = service.client.post(**request, headers=bearer(TOKEN))
            checked += 1
            if r.status_code != 422 or not is_problem(r):
                failures.append(f"{kind} {label}: {r.status_code} {r.text[:160]}")
            elif why not in r.json()["detail"]:
                failures.append(f"{kind} {label}: refused for another reason: {r.json()['detail'][:160]}")
            elif str(service.root) in r.text:
                failures.append(f"{kind} {label}: a server path in {r.text[:160]}")
    assert failures == []
    assert checked == len(BAD_NAMES) * len(body_requests("x")) - 1
    assert tree(tmp_path) == before, "a refused name changed a file"
    assert sorted(os.listdir(tmp_path.parent)) == around, "a refused name made a file outside the store"


# ---------------------------------------------------------------------------------------------------
# a real server: raw sockets


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    folder = tmp_path_factory.mktemp("access")
    env = {"CAGENET_MAX_REQUEST_BYTES": str(LIMIT), "CAGENET_LABEL_CACHE": str(folder / "labels")}
    with live_server(folder, token=TOKEN, env=env) as server:
        yield server


def port_of(server: LiveServer) -> int:
    return int(server.url.rsplit(":", 1)[1])


@dataclass
class Answer:
    status: int
    headers: dict[str, str]
    body: bytes

    def problem(self) -> dict[str, Any]:
        assert self.headers.get("content-type", "").startswith("application/problem+json"), self.headers
        doc: dict[str, Any] = json.loads(self.body)
        return doc


def parse_answer(raw: bytes) -> Answer:
    head, _, body = raw.partition(b"\r\n\r\n")
    lines = head.decode("latin-1").split("\r\n")
    headers = {k.strip().lower(): v.strip() for k, _, v in (line.partition(":") for line in lines[1:])}
    return Answer(int(lines[0].split()[1]), headers, body)


def read_answer(sock: socket.socket, raw: bytes = b"", timeout: float = 10.0) -> Answer:
    """The rest of one HTTP response on ``sock`` (``raw`` read already), its body by Content-Length."""
    sock.setblocking(True)
    sock.settimeout(timeout)
    while b"\r\n\r\n" not in raw:
        data = sock.recv(65536)
        assert data, f"the connection closed before an answer: {raw!r}"
        raw += data
    answer = parse_answer(raw)
    while len(answer.body) < int(answer.headers.get("content-length", "0")):
        data = sock.recv(65536)
        assert data, "the connection closed in the answer's body"
        answer.body += data
    return answer


def ask(server: LiveServer, head: str, timeout: float = 10.0) -> tuple[Answer, float, bool]:
    """Send request headers only; the answer, the seconds it took and whether the server then closed
    the connection."""
    with socket.create_connection(("127.0.0.1", port_of(server)), timeout=timeout) as sock:
        started = time.monotonic()
        sock.sendall(head.encode("latin-1"))
        answer = read_answer(sock, timeout=timeout)
        seconds = time.monotonic() - started
        try:
            closed = sock.recv(1) == b""
        except TimeoutError:
            closed = False
        return answer, seconds, closed


def test_a_real_server_guards_every_write(live: LiveServer) -> None:
    with httpx.Client(base_url=live.url, timeout=60) as http:
        document = http.get("/openapi.json").json()
        guarded = writes(document)
        assert len(guarded) >= 7
        for method, path in guarded:
            anonymous = http.request(method, filled(path))
            assert anonymous.status_code == 401 and is_problem(anonymous), (method, path)
            assert anonymous.headers["www-authenticate"].startswith("Bearer"), (method, path)
            assert http.request(method, filled(path), headers=bearer("wrong")).status_code == 403
            assert http.request(method, filled(path), headers=bearer(TOKEN)).status_code not in (401, 403)
        assert http.get("/v1/models").status_code == 200


@pytest.mark.parametrize(
    "target",
    [
        "GET /v1/objects/..",
        "GET /v1/objects/../../../../etc/passwd",
        "GET /v1/calibrations/..",
        "GET /v1/calibrations/%2e%2e",
        "GET /v1/models/..",
        "GET /v1/models/..%2f..%2fdefault",
        "DELETE /v1/objects/..",
        "DELETE /v1/calibrations/..",
        "DELETE /v1/models/..",
        "POST /v1/models/../default",
        "GET /v1/cages/../../../etc/passwd/view",
    ],
)
def test_dot_dot_as_sent_reaches_no_file(live: LiveServer, target: str) -> None:
    """httpx and browsers resolve ``..`` before sending; a raw client does not."""
    before = tree(live.store)
    answer, _, _ = ask(
        live,
        f"{target} HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {TOKEN}\r\n"
        "Content-Length: 0\r\nConnection: close\r\n\r\n",
    )
    assert answer.status in (404, 405, 422), answer
    assert b"root:" not in answer.body
    answer.problem()
    assert tree(live.store) == before


# ---------------------------------------------------------------------------------------------------
# uploads over the limit


def test_a_declared_length_over_the_limit_is_answered_before_the_body(live: LiveServer) -> None:
    """Headers only, Content-Length 1 GB: the 413 comes without a byte of the body, and ends the
    connection; with ``Expect: 100-continue`` the client is never asked for the body."""
    slowest = 0.0
    for path, content_type, token in (
        ("/v1/cages", "application/json", None),
        ("/v1/cages", "multipart/form-data; boundary=b0undary", None),
        ("/v1/objects", "multipart/form-data; boundary=b0undary", TOKEN),
        ("/v1/calibrations", "multipart/form-data; boundary=b0undary", TOKEN),
    ):
        for expect in ("", "Expect: 100-continue\r\n"):
            auth = f"Authorization: Bearer {token}\r\n" if token else ""
            head = (
                f"POST {path} HTTP/1.1\r\nHost: x\r\nContent-Type: {content_type}\r\n{auth}{expect}"
                f"Content-Length: 1000000000\r\n\r\n"
            )
            answer, seconds, closed = ask(live, head, timeout=5.0)
            assert answer.status == 413, (path, answer)  # first, not after a "100 Continue"
            assert answer.problem()["type"] == "urn:cagenet:problem:too-large"
            assert "1,000,000,000 declared" in answer.problem()["detail"]
            assert answer.headers.get("connection") == "close" and closed
            assert seconds < 2.0, seconds
            slowest = max(slowest, seconds)
    print(f"a declared 1 GB body: 413 in {slowest * 1e3:.1f} ms at most, no byte of it sent")


@dataclass
class Streamed:
    answer: Answer
    sent_before_answer: int
    seconds: float
    closed_after: bool


def chunk(data: bytes) -> bytes:
    return f"{len(data):x}\r\n".encode() + data + b"\r\n"


def stream_until_answered(server: LiveServer, head: bytes, preamble: bytes, total: int) -> Streamed:
    """Send ``head`` and then ``total`` bytes of chunked body (``preamble`` first), reading while
    sending; stop at the answer. Then keep sending for a while: ``closed_after`` tells whether the
    server ended the connection instead of reading on."""
    frame = chunk(b"\0" * FRAME_BYTES)
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, CLIENT_SNDBUF)
        sock.settimeout(10)
        sock.connect(("127.0.0.1", port_of(server)))
        sock.sendall(head + chunk(preamble))
        sock.setblocking(False)
        sent, pending, raw = len(preamble), b"", b""
        started = time.monotonic()
        while b"\r\n\r\n" not in raw:
            assert time.monotonic() - started < 60, f"no answer after {sent:,} bytes"
            outgoing = [sock] if sent < total else []
            readable, writable, _ = select.select([sock], outgoing, [], 10.0)
            if readable:
                data = sock.recv(65536)
                assert data, f"closed without an answer after {sent:,} bytes"
                raw += data
            elif writable:
                pending = pending or frame
                try:
                    done = sock.send(pending)
                except (BrokenPipeError, ConnectionResetError):
                    continue  # the server closed after answering: the answer is waiting to be read
                pending, sent = pending[done:], sent + done
        seconds = time.monotonic() - started
        answer = read_answer(sock, raw)
        closed = False
        deadline = time.monotonic() + 5.0
        sock.settimeout(0.5)
        while not closed and time.monotonic() < deadline:
            try:
                closed = sock.recv(65536) == b""
            except TimeoutError:
                try:
                    sock.send(frame)
                except (BrokenPipeError, ConnectionResetError):
                    closed = True
            except ConnectionResetError:
                closed = True
        return Streamed(answer, sent, seconds, closed)


def status_of(pid: int) -> dict[str, int]:
    """VmRSS and VmHWM (peak) of a process, bytes."""
    fields = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "VmHWM"):
            fields[key] = int(value.split()[0]) * 1024
    return fields


def reset_peak(pid: int) -> bool:
    """Reset the process's VmHWM to its current RSS (Linux clear_refs); False where not allowed."""
    try:
        Path(f"/proc/{pid}/clear_refs").write_text("5")
    except OSError:
        return False
    return True


MULTIPART = "multipart/form-data; boundary=b0undary"


def part(name: str, filename: str, content_type: str) -> bytes:
    return (
        f'--b0undary\r\nContent-Disposition: form-data; name="{name}"; filename="{filename}"\r\n'
        f"Content-Type: {content_type}\r\n\r\n"
    ).encode()


NAME_FIELD = b'--b0undary\r\nContent-Disposition: form-data; name="name"\r\n\r\nbig\r\n'


@pytest.mark.parametrize(
    ("path", "content_type", "preamble", "token", "status"),
    [
        ("/v1/cages", "application/json", b'{"polygon_mm": [', None, 413),
        ("/v1/cages", MULTIPART, part("image", "big.png", "image/png"), None, 413),
        ("/v1/objects", MULTIPART, NAME_FIELD + part("file", "big.stl", "model/stl"), TOKEN, 413),
        ("/v1/calibrations", MULTIPART, part("image", "markers.png", "image/png"), TOKEN, 413),
        # no token: 401 before any of the body is read, and the same early end of the connection
        ("/v1/objects", MULTIPART, NAME_FIELD + part("file", "big.stl", "model/stl"), None, 401),
    ],
    ids=["cages-json", "cages-image", "objects-mesh", "calibrations-image", "objects-without-token"],
)
def test_a_chunked_upload_is_cut_off_at_the_limit(
    live: LiveServer, path: str, content_type: str, preamble: bytes, token: str | None, status: int
) -> None:
    pid = live.process.pid  # one worker: uvicorn serves in the process it was started as
    auth = f"Authorization: Bearer {token}\r\n" if token else ""
    head = (
        f"POST {path} HTTP/1.1\r\nHost: x\r\nContent-Type: {content_type}\r\n{auth}"
        "Transfer-Encoding: chunked\r\n\r\n"
    ).encode()
    exact_peak = reset_peak(pid)
    before = status_of(pid)
    streamed = stream_until_answered(live, head, preamble, UPLOAD_BYTES)
    after = status_of(pid)

    assert streamed.answer.status == status, streamed.answer
    problem = streamed.answer.problem()
    if status == 413:
        count = re.search(r"\(([\d,]+) arrived\)", problem["detail"])
        assert count is not None, problem
        arrived = int(count.group(1).replace(",", ""))
        assert LIMIT < arrived < LIMIT + 1_000_000, arrived  # the server read to the limit, not further
    assert streamed.answer.headers.get("connection") == "close"
    assert streamed.sent_before_answer < LIMIT + SOCKET_SLACK, streamed.sent_before_answer
    assert streamed.closed_after, "the server kept reading the upload after its answer"
    growth = after["VmHWM"] - (before["VmRSS"] if exact_peak else before["VmHWM"])
    assert growth < RSS_GROWTH_LIMIT, f"the worker's peak RSS grew by {growth:,} bytes"
    print(
        f"{path} {status}: answered after {streamed.sent_before_answer:,} of {UPLOAD_BYTES:,} bytes "
        f"in {streamed.seconds * 1e3:.0f} ms; peak RSS +{growth / 1e6:.1f} MB"
        + ("" if exact_peak else " (peak not resettable: since start)")
    )
