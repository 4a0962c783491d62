"""Load (issue 9): a 2-worker `cagenet serve` over loopback under many requests, and under slow clients.

2,000 requests at concurrency 16, in a fixed mix (shuffled with a fixed seed): about a third caging
sets (POST /v1/cages from a PNG and from polygon JSON, methods learned, both and analytic), the rest
reads (health, readiness, models, objects, service info, metrics, stored results and their plots),
and one training run (POST /v1/models) sent half-way through, computed by one worker while the rest
goes on. It proves:

- zero errors: every answer has its expected status and document, and no connection fails;
- latency is reported: p50 / p99 per kind of request, printed as a table (``pytest -s`` shows it);
- memory is bounded: the workers' resident memory after the run is within ``RSS_GROWTH_BOUND_MB``
  of what it was after a warm-up of at least ``WARM_UP`` requests of the same mix, a training
  included, that lasts until each worker has computed ``WARM_UP_PER_WORKER`` caging sets; each
  reading taken when the workers have been idle ``IDLE_S`` (their freed heap given back). The
  warm-up is long because a worker climbs for a while: by ~200 MB over its first few hundred
  requests, by a few tens more until it has served about five hundred, then stays level within a
  few tens of MB. (The plots' matplotlib figures, cyclic garbage, once waited for the collector's
  own schedule: +154 MB in one CI run; the plot route now collects them.)

The load comes from this process (app.client's async client), which shares the machine's cores with
the server; latencies are therefore reported, not asserted.

Slow clients (slowloris), over raw sockets against a server whose body timeout is ``BODY_TIMEOUT_S``:
six uploads whose headers are complete and whose body comes a few bytes a second each get 408
problem+json about ``BODY_TIMEOUT_S`` after their headers, and their connection closed; while they
and four more (more than the workers) hold their connections, ordinary requests are answered at once.
Those four never finish their headers (or send nothing): uvicorn, with httptools as with h11, has no
timeout before a request's headers are complete, so they stay connected for as long as they like.
They cost the server a socket each and block nobody, which is what is checked here; cutting them off
is left to a proxy in front (docker/nginx.conf: ``client_header_timeout``).
"""

from __future__ import annotations

import asyncio
import json
import random
import time
from collections.abc import Awaitable, Callable
from contextlib import suppress
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from app.client import AsyncCagenetClient, Document, Method
from tests.live import ROOT, LiveServer, clients_on_two_workers, live_server, requests_served, worker_pids
from tests.measure import percentile, process_rss

REQUESTS = 2_000
CONCURRENCY = 16
WARM_UP = 1_000  # requests of the mix, in rounds of half of it (more while a worker lags)
WARM_UP_ROUNDS = 6
WARM_UP_PER_WORKER = 200  # caging sets each worker has computed before the memory is read
RSS_GROWTH_BOUND_MB = 100.0
# memory is measured once the workers have been idle this long: an idle worker gives its freed heap
# back within CAGENET_HEAP_TRIM_INTERVAL_S (1 s) of its last trim (app/api/heap.py)
IDLE_S = 1.5
SHIPPED = "v0001"
MUG = json.loads((ROOT / "app" / "examples" / "mug_top.json").read_text())["points"]
MM_PER_PX = 0.5

# Out of every 40 requests: 14 caging sets (35 %) and 26 reads, one of them a plot (by far the dearest).
MIX: dict[str, int] = {
    "cage polygon analytic": 4,
    "cage polygon learned": 4,
    "cage polygon both": 2,
    "cage image learned": 2,
    "cage image both": 2,
    "GET /healthz": 4,
    "GET /readyz": 4,
    "GET /v1/models": 4,
    "GET /v1/models/{version}": 2,
    "GET /v1/objects": 2,
    "GET /v1/info": 2,
    "GET /metrics": 2,
    "GET /v1/cages/{id}": 5,
    "GET /v1/cages/{id}/plot.png": 1,
}
PLOT = "GET /v1/cages/{id}/plot.png"
TRAIN = "POST /v1/models"


def plan(count: int, seed: int) -> list[str]:
    """``count`` request kinds in the proportions of MIX, shuffled."""
    unit = [kind for kind, weight in MIX.items() for _ in range(weight)]
    kinds = (unit * (count // len(unit) + 1))[:count]
    random.Random(seed).shuffle(kinds)
    return kinds


@dataclass
class Run:
    """What the load saw: latencies per kind, errors, and the ids of results that can be read back."""

    png: bytes
    latencies_s: dict[str, list[float]] = field(default_factory=dict)
    errors: list[str] = field(default_factory=list)
    drawable_ids: list[str] = field(default_factory=list)  # analytic or both: they have a plot
    trained: Document | None = None


def _expect(condition: bool, what: str) -> None:
    if not condition:
        raise AssertionError(what)


def _checked_cage(doc: Document, method: Method, run: Run) -> None:
    wanted = {"learned": {"learned"}, "analytic": {"analytic"}, "both": {"analytic", "learned"}}[method]
    _expect(set(doc["caging_set"]) == wanted, f"caging_set {sorted(doc['caging_set'])} for {method}")
    _expect(doc["method"] == method, f"method {doc['method']} for {method}")
    if method != "learned":
        run.drawable_ids.append(doc["id"])


def _recent_id(run: Run, rng: random.Random) -> str:
    # the latest ones: the service keeps the recent results, not all of them
    return rng.choice(run.drawable_ids[-32:])


async def one_request(kind: str, client: AsyncCagenetClient, run: Run, rng: random.Random) -> None:
    """Send one request of ``kind`` and check its answer (the client raises on any error status)."""
    if kind.startswith("cage "):
        _, source, method_name = kind.split()
        method: Method = {"learned": "learned", "both": "both", "analytic": "analytic"}[method_name]  # type: ignore[assignment]
        if source == "image":
            doc = await client.cage_image(run.png, mm_per_px=MM_PER_PX, method=method)
        else:
            doc = await client.cage_polygon(MUG, method=method)
        _checked_cage(doc, method, run)
    elif kind == "GET /healthz":
        _expect(await client.health() == {"status": "ok"}, "health")
    elif kind == "GET /readyz":
        ready = await client.ready()
        _expect(ready["ready"] is True, f"not ready: {ready}")
    elif kind == "GET /v1/models":
        _expect((await client.models())["default"] == SHIPPED, "the default changed")
    elif kind == "GET /v1/models/{version}":
        _expect((await client.model(SHIPPED))["version"] == SHIPPED, "another version")
    elif kind == "GET /v1/objects":
        _expect((await client.objects())["objects"] == [], "objects appeared")
    elif kind == "GET /v1/info":
        _expect((await client.info())["api_version"] == "1", "api version")
    elif kind == "GET /metrics":
        _expect("cagenet_http_requests_total" in await client.metrics(), "no request counter")
    elif kind == "GET /v1/cages/{id}":
        wanted = _recent_id(run, rng)
        _expect((await client.get_cage(wanted))["id"] == wanted, "another result")
    elif kind == PLOT:
        await client.plot_png(_recent_id(run, rng))  # the client checks it is a PNG
    elif kind == TRAIN:
        # a small latent space: the point is serving while a training runs, not the model it makes
        trained = await client.train("paper", make_default=False, latent_k=2, timeout=300.0)
        _expect(trained["valid"] is True and trained["version"] != SHIPPED, f"trained {trained}")
        run.trained = trained
    else:
        raise ValueError(kind)


async def load(url: str, kinds: list[str], run: Run, seed: int) -> float:
    """Send ``kinds`` from CONCURRENCY requests in flight; the wall time in seconds."""
    rng = random.Random(seed)
    queue = iter(kinds)
    async with AsyncCagenetClient(url, timeout=120.0) as client:

        async def sender() -> None:
            for kind in queue:  # one shared iterator: each kind is taken by exactly one sender
                started = time.perf_counter()
                try:
                    await one_request(kind, client, run, rng)
                except Exception as error:  # every failure is counted, whatever it is
                    run.errors.append(f"{kind}: {type(error).__name__}: {error}")
                    continue
                run.latencies_s.setdefault(kind, []).append(time.perf_counter() - started)

        started = time.perf_counter()
        await asyncio.gather(*(sender() for _ in range(CONCURRENCY)))
        return time.perf_counter() - started


def caging_sets_served(server: LiveServer) -> list[float]:
    """POST /v1/cages answered by each worker, fewest first (read through a connection on each)."""
    with clients_on_two_workers(server) as pair:
        return sorted(requests_served(c.metrics(), "/v1/cages", "POST") for c in pair)


def warm_up_both_workers(server: LiveServer, run: Run) -> list[float]:
    """Rounds of the mix, a training in the first, until each worker has computed WARM_UP_PER_WORKER
    caging sets (at most WARM_UP_ROUNDS rounds); each worker's count. A round's connections can all
    land on one worker, which then carries the round while the other stays below what the mix needs:
    one CI run had a worker at 268 MB after the warm-up, which reached 422 MB in the measured run."""
    served = [0.0, 0.0]
    for round_ in range(WARM_UP_ROUNDS):
        kinds = plan(WARM_UP // 2, seed=1 + round_)
        if round_ == 0:
            kinds.insert(len(kinds) // 2, TRAIN)
        asyncio.run(load(server.url, kinds, run, seed=1 + round_))
        served = caging_sets_served(server)
        if round_ >= 1 and served[0] >= WARM_UP_PER_WORKER:
            break
    return served


def workers_rss_mb(server: LiveServer) -> list[float]:
    """Each worker's resident memory, in MB."""
    sizes = process_rss(server.process.pid)
    pids = worker_pids(server)
    assert len(pids) == 2, f"expected 2 workers under {server.process.pid}, found {pids}"
    return [sizes.get(pid, 0) / 2**20 for pid in pids]


@pytest.mark.slow
def test_load_mixed_with_a_training_run(tmp_path: Path) -> None:
    from app.knowledge import render_view

    run = Run(render_view(MUG, mm_per_px=MM_PER_PX, angle_rad=0.7, seed=3).png)
    kinds = plan(REQUESTS - 1, seed=9)
    kinds.insert(len(kinds) // 2, TRAIN)  # half-way: reads and predictions before, during and after
    with live_server(tmp_path, workers=2) as server:
        # results to read back first; then every kind, a training too, until the workers' memory has
        # reached what this mix needs (JIT code, caches, the model, the peaks of concurrent requests)
        asyncio.run(load(server.url, ["cage polygon analytic", "cage polygon both"], run, seed=0))
        served = warm_up_both_workers(server, run)
        assert run.errors == [], f"warm-up: {run.errors[:5]}\n{server.log_tail()}"
        time.sleep(IDLE_S)
        each_before = workers_rss_mb(server)
        workers_before = worker_pids(server)
        run.latencies_s.clear()

        wall_s = asyncio.run(load(server.url, kinds, run, seed=2))
        time.sleep(IDLE_S)
        each_after = workers_rss_mb(server)
        workers = worker_pids(server)
        log = server.log_tail()

    answered = sum(len(v) for v in run.latencies_s.values())
    rss_before, rss_after = sum(each_before), sum(each_after)
    each = ", ".join(f"{a:.0f} -> {b:.0f}" for a, b in zip(each_before, each_after, strict=True))
    print(
        f"\nwarm-up: {served[0]:.0f} and {served[1]:.0f} caging sets computed by the two workers"
        f"\n{answered:,} answers, {len(run.errors)} errors in {wall_s:.1f} s at concurrency "
        f"{CONCURRENCY} ({answered / wall_s:.0f} req/s); workers' RSS {rss_before:.0f} MB after the "
        f"warm-up, {rss_after:.0f} MB after the run ({rss_after - rss_before:+.0f} MB; each: {each})\n"
    )
    print("| kind | count | p50 ms | p99 ms | max ms |\n|---|---|---|---|---|")
    for kind in [*MIX, TRAIN]:
        values = run.latencies_s.get(kind, [])
        p50, p99 = 1e3 * percentile(values, 50), 1e3 * percentile(values, 99)
        print(f"| {kind} | {len(values)} | {p50:.0f} | {p99:.0f} | {1e3 * max(values, default=0):.0f} |")

    assert run.errors == [], f"{len(run.errors)} errors, the first: {run.errors[:5]}\n{log}"
    assert answered == REQUESTS
    assert run.trained is not None and run.trained["version"] != "v0002", "not the run's training"
    predictions = sum(len(v) for k, v in run.latencies_s.items() if k.startswith("cage "))
    assert predictions >= REQUESTS // 4
    assert workers == workers_before, "a worker died during the run (and was replaced)"
    assert rss_after - rss_before <= RSS_GROWTH_BOUND_MB, (
        f"the workers grew by {rss_after - rss_before:.0f} MB over {REQUESTS:,} requests"
    )


# ---------------------------------------------------------------------------------------------------
# slow clients

BODY_TIMEOUT_S = 3.0
DRIP_S = 0.25  # one piece of the request every DRIP_S: a few bytes a second
WATCHED_S = BODY_TIMEOUT_S + 3.0  # how long a slow client keeps at it unless the server ends it


@dataclass
class SlowClient:
    """A connection that sends ``head`` at once, then ``drip`` every DRIP_S for WATCHED_S at most.
    ``body`` when the head holds complete headers, so that only the body is slow."""

    name: str
    head: bytes
    drip: bytes
    body: bool
    reply: bytes = b""
    answered_after_s: float | None = None  # the first byte of an answer
    closed_after_s: float | None = None  # the server ended the connection
    ended_by: str = ""  # "EOF" (an orderly end) or "reset"

    @property
    def status(self) -> int | None:
        first = self.reply.split(b"\r\n", 1)[0].split()
        return int(first[1]) if len(first) >= 2 and first[1].isdigit() else None


def _upload(name: str, path: str, content_type: str, length: int | None, opening: bytes) -> SlowClient:
    size = b"Transfer-Encoding: chunked" if length is None else b"Content-Length: %d" % length
    head = b"POST %s HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: %s\r\n%s\r\n\r\n" % (
        path.encode(),
        content_type.encode(),
        size,
    )
    drip = b"1\r\n \r\n" if length is None else b" "  # one space, as a chunk when chunked
    return SlowClient(name, head + opening, drip, body=True)


def slow_clients() -> list[SlowClient]:
    """Six slow uploads (the route reading the body, FastAPI reading it for a declared parameter,
    multipart, JSON, chunked) and four that never finish their headers: ten, for two workers."""
    part = (
        b'--cut\r\nContent-Disposition: form-data; name="image"; filename="part.png"\r\n'
        b"Content-Type: image/png\r\n\r\n\x89PNG\r\n\x1a\n"
    )
    multipart = "multipart/form-data; boundary=cut"
    return [
        _upload("image (multipart) 1", "/v1/cages", multipart, 50_000, part),
        _upload("image (multipart) 2", "/v1/cages", multipart, 50_000, part),
        _upload("polygon (JSON)", "/v1/cages", "application/json", 5_000, b"{"),
        _upload("polygon (JSON, chunked)", "/v1/cages", "application/json", None, b""),
        _upload("training (JSON) 1", "/v1/models", "application/json", 5_000, b"{"),
        _upload("training (JSON) 2", "/v1/models", "application/json", 5_000, b"{"),
        SlowClient("headers 1", b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: ", b"a", body=False),
        SlowClient("headers 2", b"POST /v1/cages HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: ", b"a", body=False),
        SlowClient("request line", b"GET /v1/mod", b"e", body=False),
        SlowClient("silent", b"", b"", body=False),
    ]


async def dribble(client: SlowClient, port: int) -> None:
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    started = time.monotonic()

    async def read_until_closed() -> None:
        try:
            while chunk := await reader.read(65536):
                if client.answered_after_s is None:
                    client.answered_after_s = time.monotonic() - started
                client.reply += chunk
            client.ended_by = "EOF"
        except ConnectionResetError:  # what the staged close (app/api/teardown.py) prevents
            client.ended_by = "reset"
        client.closed_after_s = time.monotonic() - started

    reading = asyncio.create_task(read_until_closed())
    try:
        writer.write(client.head)
        while not reading.done() and time.monotonic() - started < WATCHED_S:
            with suppress(ConnectionError):  # cut off: the reader tells how
                writer.write(client.drip)
                await writer.drain()
            await asyncio.wait({reading}, timeout=DRIP_S)
    finally:
        reading.cancel()
        with suppress(asyncio.CancelledError, ConnectionError):
            await reading
        writer.close()


@dataclass(frozen=True)
class Answer:
    what: str
    latency_s: float
    done_after_s: float  # since the slow clients started


async def normal_requests(url: str, png: bytes, started: float) -> list[Answer]:
    answers = []
    async with AsyncCagenetClient(url, timeout=60.0) as client:
        calls: list[tuple[str, Callable[[], Awaitable[object]]]] = [
            ("GET /healthz", client.health),
            ("POST /v1/cages polygon analytic", lambda: client.cage_polygon(MUG, method="analytic")),
            (
                "POST /v1/cages image learned",
                lambda: client.cage_image(png, mm_per_px=MM_PER_PX, method="learned"),
            ),
            ("GET /v1/models", client.models),
            ("GET /readyz", client.ready),
        ]
        await asyncio.sleep(0.5)  # the slow clients are all connected and sending
        for what, call in calls:
            sent = time.monotonic()
            await call()  # raises on any error status
            answers.append(Answer(what, time.monotonic() - sent, time.monotonic() - started))
    return answers


async def upload_in_pieces(port: int, seconds: float, pieces: int = 6) -> int:
    """A slow but honest client: a polygon's JSON in ``pieces`` spread over ``seconds``; the status."""
    body = json.dumps({"polygon_mm": MUG, "method": "analytic"}).encode()
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    writer.write(
        b"POST /v1/cages HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
        b"Content-Length: %d\r\nConnection: close\r\n\r\n" % len(body)
    )
    step = -(-len(body) // pieces)
    for start in range(0, len(body), step):
        await asyncio.sleep(seconds / pieces)
        writer.write(body[start : start + step])
        await writer.drain()
    status_line = await reader.readline()
    writer.close()
    return int(status_line.split()[1])


async def slowloris(url: str, png: bytes) -> tuple[list[SlowClient], list[Answer], int]:
    clients = slow_clients()
    port = int(url.rsplit(":", 1)[1])
    normal = asyncio.create_task(normal_requests(url, png, time.monotonic()))
    patient = asyncio.create_task(upload_in_pieces(port, BODY_TIMEOUT_S / 2))
    await asyncio.gather(*(dribble(c, port) for c in clients))
    return clients, await normal, await patient


def _seconds(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


def test_slow_clients_are_cut_off_and_block_nobody(tmp_path: Path) -> None:
    from app.knowledge import render_view

    png = render_view(MUG, mm_per_px=MM_PER_PX, angle_rad=0.7, seed=3).png
    env = {"CAGENET_BODY_TIMEOUT_S": str(BODY_TIMEOUT_S)}
    with live_server(tmp_path, workers=2, env=env) as server:
        for _ in range(6):  # warm both workers (each new connection goes to either): no first-call costs
            with server.client() as client:
                client.cage_polygon(MUG, method="analytic")
                client.cage_image(png, mm_per_px=MM_PER_PX, method="learned")
        clients, answers, patient_status = asyncio.run(slowloris(server.url, png))
        log = server.log_tail()

    print(f"\nbody timeout {BODY_TIMEOUT_S:g} s, 2 workers, each slow client watched {WATCHED_S:g} s")
    print("| slow client | status | answered after s | closed after s | ended by |\n|---|---|---|---|---|")
    for c in clients:
        answered, closed = _seconds(c.answered_after_s), _seconds(c.closed_after_s)
        print(f"| {c.name} | {c.status or '-'} | {answered} | {closed} | {c.ended_by or '-'} |")
    print(f"\na JSON body in 6 pieces over {BODY_TIMEOUT_S / 2:g} s: {patient_status}")
    print("\n| meanwhile | latency ms | done after s |\n|---|---|---|")
    for a in answers:
        print(f"| {a.what} | {1e3 * a.latency_s:.0f} | {a.done_after_s:.2f} |")

    uploads = [c for c in clients if c.body]
    for c in uploads:
        assert c.status == 408, f"{c.name}: {c.reply[:300]!r}\n{log}"
        assert c.answered_after_s is not None and c.closed_after_s is not None, c.name
        # the clock starts once the headers are in, a moment after the client started
        assert 0.9 * BODY_TIMEOUT_S <= c.answered_after_s <= BODY_TIMEOUT_S + 5.0, c.name
        assert c.closed_after_s - c.answered_after_s < 2.0, f"{c.name}: the connection stayed open"
        assert c.ended_by == "EOF", f"{c.name}: the connection was reset after the 408"
        problem = json.loads(c.reply.split(b"\r\n\r\n", 1)[1])
        assert problem["type"] == "urn:cagenet:problem:request-timeout" and problem["status"] == 408
    first_cut = min(c.answered_after_s for c in uploads if c.answered_after_s is not None)
    assert len(answers) == 5
    for a in answers:
        # answered while every slow client still held its connection, and quickly
        assert a.done_after_s < first_cut, f"{a.what} answered only after the slow uploads were cut off"
        assert a.latency_s < BODY_TIMEOUT_S / 2, f"{a.what} took {a.latency_s:.2f} s"
    # a body that takes its time but arrives within the timeout is served
    assert patient_status == 200
