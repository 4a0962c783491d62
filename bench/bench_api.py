"""Load on the HTTP service over loopback (issue 6, "Numbers"), printed as markdown tables.

1. ``POST /v1/cages`` with one 640 x 480 PNG (a photo-like rendering of the built-in novel mug, padded
   with its own background), ``method`` learned, then both, at concurrency 1 and 8, against a server
   with 1 and with 2 workers: latency p50 / p90 / p99 (client side, request sent to answer read), the
   service's own ``timings_ms.total`` p50, throughput, errors. A cell stops at ``--requests`` answers or
   ``--cell-seconds``, whichever comes first.
2. Resident memory of the server (the uvicorn process and its worker processes, from psutil when
   installed, else ``/proc/<pid>/status`` VmRSS) after 100 requests and after ``--rss-requests`` (3
   learned to 1 both, concurrency 8, bounded by ``--rss-seconds``) on the ``--rss-workers`` server,
   and after the cells on the others. With 2 workers the first 100 go half through each worker
   (``spread_over_two_workers``): the baseline is then of two workers that have served. Each
   reading is taken after 1.5 s without requests, as the memory of an idle worker.

Bars (issue 6): learned p50 <= 50 ms, both p50 <= 150 ms, >= 20 req/s for both with 2 workers at
concurrency 8, RSS after 2,000 requests within 50 MB of the RSS after 100.

Each server is ``python -m app.cli serve`` on a free loopback port over a temporary copy of
``model_store/``, in its own process group, killed at the end. The load comes from
``app.client.AsyncCagenetClient`` (keep-alive connections, one per request in flight) in this process,
which shares the machine with the server: on a 2-core machine the client's CPU is the server's too.

Run from the repository root: ``python bench/bench_api.py [--requests N] [--cell-seconds S]
[--rss-requests N] [--rss-seconds S] [--workers 1 2] [--rss-workers W] [--quick]``. The default run
takes about 5 minutes. Wall-clock on whatever else the machine is doing; the script asserts nothing.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import tables  # noqa: E402  (bench/tables.py: run as a script, bench/ is on sys.path)

from app.client import AsyncCagenetClient, CagenetClientError, Method  # noqa: E402
from tests.live import LiveServer, clients_on_two_workers, live_server, worker_pids  # noqa: E402
from tests.measure import percentile, process_rss  # noqa: E402

WIDTH, HEIGHT = 640, 480
MM_PER_PX = 0.35
BAR_LEARNED_P50_MS = 50.0
BAR_BOTH_P50_MS = 150.0
BAR_BOTH_2W_C8_RPS = 20.0
BAR_RSS_GROWTH_MB = 50.0
RSS_FIRST = 100
IDLE_S = 1.5  # CAGENET_HEAP_TRIM_INTERVAL_S (1 s) and some


# ---------------------------------------------------------------------------------------------------
# the image and the server


def bench_image() -> bytes:
    """The 640 x 480 PNG: the novel mug's most probable view, drawn at MM_PER_PX, padded by reflection
    (the background's gradient and noise continue; no frame appears that could pass for an object)."""
    import cv2

    from app.knowledge import build_knowledge_base, render_view

    view = build_knowledge_base("novel", objects=["mug"], workers=1, progress=False).objects[0].views[0]
    rgb = render_view(view.polygon_mm, mm_per_px=MM_PER_PX, angle_rad=0.6, seed=1).rgb
    h, w = rgb.shape[:2]
    if h > HEIGHT or w > WIDTH:
        raise SystemExit(f"the rendering is {w} x {h} px: lower MM_PER_PX")
    top, left = (HEIGHT - h) // 2, (WIDTH - w) // 2
    bgr = cv2.copyMakeBorder(
        rgb[:, :, ::-1], top, HEIGHT - h - top, left, WIDTH - w - left, cv2.BORDER_REFLECT_101
    )
    ok, buffer = cv2.imencode(".png", bgr)
    assert ok
    return bytes(buffer.tobytes())


@dataclass
class Server:
    workers: int
    url: str
    process: subprocess.Popen[bytes]
    log: Path
    live: LiveServer
    requests: int = 0  # POST /v1/cages sent so far


@contextmanager
def serve(folder: Path, workers: int, settings: dict[str, str]) -> Iterator[Server]:
    """The suites' live server (tests/live.py), in its own folder per worker count."""
    with live_server(folder / f"{workers}w", workers=workers, env=settings) as live:
        yield Server(workers, live.url, live.process, live.log, live)


# ---------------------------------------------------------------------------------------------------
# memory


@dataclass(frozen=True)
class Memory:
    workers: int
    when: str
    requests: int
    total_mb: float
    workers_mb: tuple[float, ...]  # each worker process (the serving process itself with 1 worker)
    processes: int


def measure_memory(server: Server, when: str) -> Memory:
    # as an idle worker is: it gives its freed heap back within 1 s of falling idle (app/api/heap.py)
    time.sleep(IDLE_S)
    sizes = process_rss(server.process.pid)
    # with workers, the supervisor and multiprocessing's resource tracker hold no model
    pids = worker_pids(server.live) if server.workers > 1 else [server.process.pid]
    workers = [sizes.get(pid, 0) for pid in pids]
    return Memory(
        server.workers,
        when,
        server.requests,
        sum(sizes.values()) / 2**20,
        tuple(w / 2**20 for w in workers),
        len(sizes),
    )


# ---------------------------------------------------------------------------------------------------
# load


@dataclass
class Cell:
    workers: int
    method: str
    concurrency: int
    latencies_s: list[float] = field(default_factory=list)
    server_ms: list[float] = field(default_factory=list)
    stages_ms: dict[str, list[float]] = field(default_factory=dict)
    errors: list[str] = field(default_factory=list)
    wall_s: float = math.nan

    def percentile_ms(self, q: float) -> float:
        """Nearest-rank percentile of the latencies."""
        return 1e3 * percentile(self.latencies_s, q)

    @property
    def throughput(self) -> float:
        return len(self.latencies_s) / self.wall_s if self.wall_s > 0 else math.nan


async def load(
    server: Server,
    png: bytes,
    methods: list[Method],
    concurrency: int,
    count: int,
    seconds: float,
    cell: Cell | None = None,
) -> Cell:
    """``count`` POSTs (methods in turn) from ``concurrency`` requests in flight, for at most ``seconds``."""
    cell = cell if cell is not None else Cell(server.workers, "+".join(methods), concurrency)
    issued = 0
    async with AsyncCagenetClient(server.url, timeout=120.0) as client:
        started = time.perf_counter()
        deadline = started + seconds

        async def one_at_a_time() -> None:
            nonlocal issued
            while issued < count and time.perf_counter() < deadline:
                method = methods[issued % len(methods)]
                issued += 1
                server.requests += 1
                sent = time.perf_counter()
                try:
                    doc = await client.cage_image(png, mm_per_px=MM_PER_PX, method=method)
                except CagenetClientError as error:
                    cell.errors.append(str(error))
                    continue
                cell.latencies_s.append(time.perf_counter() - sent)
                timings = doc["timings_ms"]
                cell.server_ms.append(float(timings["total"]))
                for stage, ms in timings.items():
                    cell.stages_ms.setdefault(stage, []).append(float(ms))

        await asyncio.gather(*(one_at_a_time() for _ in range(concurrency)))
        cell.wall_s = time.perf_counter() - started
    return cell


def run(
    server: Server, png: bytes, methods: list[Method], concurrency: int, count: int, seconds: float
) -> Cell:
    return asyncio.run(load(server, png, methods, concurrency, count, seconds))


def spread_over_two_workers(server: Server, png: bytes, methods: list[Method], count: int) -> None:
    """``count`` POSTs, half through each worker, two in flight on each (two pairs of connections held
    by different workers), so that the memory measured after them is of two warm workers that have
    run two computations at once, as their two compute slots do under the later load.

    New connections alone do not ensure it: the kernel often hands all 8 of a cell to one worker, and
    the other, which never served, sits at ~200 MB against ~300 and shows as growth once it does. One
    request at a time on each was not enough either: both workers then rose by 25-40 MB at the first
    cell at concurrency 8 and stayed there for the rest of the 2,000 requests (the high-water mark of
    two computations at once, not growth), which put the 2,000 at +57 to +69 MB over the 100 in three
    runs of 2026-12-25, with the same plateau from the cells to the end."""
    with (
        clients_on_two_workers(server.live) as first,
        clients_on_two_workers(server.live) as second,
        ThreadPoolExecutor(4) as pool,
    ):
        clients = [*first, *second]

        def send(which: int) -> None:
            for i in range(which, count, len(clients)):
                clients[which].cage_image(png, mm_per_px=MM_PER_PX, method=methods[i % len(methods)])

        list(pool.map(send, range(len(clients))))
    server.requests += count


# ---------------------------------------------------------------------------------------------------
# report


def machine_line() -> str:
    import httpx
    import uvicorn

    return tables.machine_line(
        f"uvicorn {uvicorn.__version__}", f"httpx {httpx.__version__}", "OPENBLAS_NUM_THREADS=1 in the server"
    )


def _ms(v: float) -> str:
    return "-" if math.isnan(v) else f"{v:.0f}" if v >= 100 else f"{v:.1f}"


def _yes(ok: bool) -> str:
    return "yes" if ok else "no"


def report(cells: list[Cell], memory: list[Memory], rss_target: int) -> None:
    print("## POST /v1/cages, 640 x 480 PNG: latency (ms, client side) and throughput\n")
    rows = []
    for c in cells:
        server_p50 = statistics.median(c.server_ms) if c.server_ms else math.nan
        rows.append(
            [
                str(c.workers),
                c.method,
                str(c.concurrency),
                str(len(c.latencies_s)),
                str(len(c.errors)),
                _ms(c.percentile_ms(50)),
                _ms(c.percentile_ms(90)),
                _ms(c.percentile_ms(99)),
                _ms(server_p50),
                f"{c.throughput:.1f}",
            ]
        )
    tables.print_table(
        ["workers", "method", "concurrency", "answers", "errors", "p50", "p90", "p99", "server p50", "req/s"],
        rows,
    )
    firsts = [c for c in cells if c.concurrency == 1 and c.workers == cells[0].workers]
    if firsts:
        print(f"Median stage timings at concurrency 1, {firsts[0].workers} worker(s) (ms, `timings_ms`):\n")
        for c in firsts:
            parts = [
                f"{stage} {statistics.median(v):.1f}"
                for stage, v in c.stages_ms.items()
                if stage != "total" and statistics.median(v) >= 0.5
            ]
            print(f"- {c.method}: " + ", ".join(parts))
        print()
    for c in cells:
        if c.errors:
            print(
                f"_{c.workers} worker(s), {c.method}, concurrency {c.concurrency}: "
                f"first error: {c.errors[0]}_\n"
            )

    print("## Server memory (RSS, MB; all processes: uvicorn and its workers)\n")
    rows = []
    for m in memory:
        base = next((x for x in memory if x.workers == m.workers and x.when == "100 requests"), None)
        rows.append(
            [
                str(m.workers),
                m.when,
                f"{m.requests:,}",
                str(m.processes),
                f"{m.total_mb:.0f}",
                " / ".join(f"{w:.0f}" for w in m.workers_mb),
                "" if base is None or m is base else f"{m.total_mb - base.total_mb:+.1f}",
            ]
        )
    tables.print_table(
        ["workers", "after", "requests", "processes", "RSS total", "each worker", "vs after 100"], rows
    )

    print("## Bars\n")

    def cell(workers: int, method: str, concurrency: int) -> Cell | None:
        return next(
            (c for c in cells if (c.workers, c.method, c.concurrency) == (workers, method, concurrency)), None
        )

    lines = []
    for method, bar in (("learned", BAR_LEARNED_P50_MS), ("both", BAR_BOTH_P50_MS)):
        for workers in sorted({c.workers for c in cells}):
            c1 = cell(workers, method, 1)
            if c1 is not None and c1.latencies_s:
                p50 = c1.percentile_ms(50)
                lines.append(
                    f"- {method} p50 <= {bar:g} ms ({workers} worker(s), concurrency 1): "
                    f"{p50:.1f} ms: {_yes(p50 <= bar)}"
                )
    c8 = cell(2, "both", 8)
    if c8 is not None:
        lines.append(
            f"- >= {BAR_BOTH_2W_C8_RPS:g} req/s for both, 2 workers, concurrency 8: "
            f"{c8.throughput:.1f} req/s: {_yes(c8.throughput >= BAR_BOTH_2W_C8_RPS)}"
        )
    for m in memory:
        base = next((x for x in memory if x.workers == m.workers and x.when == "100 requests"), None)
        if m.when != "the RSS run" or base is None:
            continue
        growth = m.total_mb - base.total_mb
        reached = "" if m.requests >= rss_target else f" (time bound: {rss_target:,} not reached)"
        lines.append(
            f"- RSS after {m.requests:,} requests within {BAR_RSS_GROWTH_MB:g} MB of after {base.requests:,} "
            f"({m.workers} worker(s)){reached}: {growth:+.1f} MB: {_yes(growth <= BAR_RSS_GROWTH_MB)}"
        )
    print("\n".join(lines) + "\n")


# ---------------------------------------------------------------------------------------------------


def bench_server(
    folder: Path, workers: int, png: bytes, args: argparse.Namespace, cells: list[Cell], memory: list[Memory]
) -> None:
    started = time.perf_counter()
    settings = {} if args.recent_results is None else {"CAGENET_RECENT_RESULTS": str(args.recent_results)}
    with serve(folder, workers, settings) as server:
        print(f"_{workers}-worker server ready in {time.perf_counter() - started:.1f} s at {server.url}_\n")
        warm = run(server, png, ["learned", "both"], 1, 4, 120.0)  # JIT caches, the model
        if warm.errors:
            tail = "\n".join(server.log.read_text(errors="replace").splitlines()[-40:])
            raise SystemExit(f"warm-up failed: {warm.errors[0]}; the server's log ends:\n{tail}")
        memory.append(measure_memory(server, "warm-up"))
        mixed: list[Method] = ["learned", "learned", "learned", "both"]
        if workers == 2:
            spread_over_two_workers(server, png, mixed, RSS_FIRST - server.requests)
        else:
            run(server, png, mixed, 8, RSS_FIRST - server.requests, 300.0)
        memory.append(measure_memory(server, "100 requests"))
        methods: list[Method] = ["learned", "both"]
        cells.extend(
            run(server, png, [method], concurrency, args.requests, args.cell_seconds)
            for method in methods
            for concurrency in (1, 8)
        )
        memory.append(measure_memory(server, "the cells"))
        if workers == args.rss_workers and args.rss_requests > server.requests:
            run(server, png, mixed, 8, args.rss_requests - server.requests, args.rss_seconds)
            memory.append(measure_memory(server, "the RSS run"))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--requests", type=int, default=None, help="answers per cell (default 60, quick 20)")
    parser.add_argument("--cell-seconds", type=float, default=25.0, help="time bound per cell (default 25)")
    parser.add_argument(
        "--rss-requests",
        type=int,
        default=None,
        help="requests before the last RSS (default 2000, quick 300)",
    )
    parser.add_argument(
        "--rss-seconds", type=float, default=180.0, help="time bound of that run (default 180)"
    )
    parser.add_argument(
        "--workers", type=int, nargs="+", default=[1, 2], help="servers to bench (default 1 2)"
    )
    parser.add_argument("--rss-workers", type=int, default=2, help="the server that runs --rss-requests")
    parser.add_argument(
        "--recent-results",
        type=int,
        default=None,
        help="CAGENET_RECENT_RESULTS for the servers (default: the service's default)",
    )
    parser.add_argument("--quick", action="store_true", help="fewer requests")
    args = parser.parse_args(argv)
    args.requests = args.requests if args.requests is not None else (20 if args.quick else 60)
    args.rss_requests = args.rss_requests if args.rss_requests is not None else (300 if args.quick else 2000)
    if args.requests < 1 or min(args.workers) < 1 or args.rss_requests < RSS_FIRST:
        raise SystemExit(f"--requests and --workers must be >= 1, --rss-requests >= {RSS_FIRST}")

    print("# HTTP service bench\n")
    print(machine_line() + "\n")
    png = bench_image()
    print(
        f"image: {WIDTH} x {HEIGHT} PNG, {len(png) / 1e3:.0f} kB, the novel mug at {MM_PER_PX} mm/px; "
        f"{args.requests} answers or {args.cell_seconds:g} s per cell; RSS after {RSS_FIRST} and after "
        f"{args.rss_requests:,} requests (at most {args.rss_seconds:g} s) on the "
        f"{args.rss_workers}-worker server"
        + ("" if args.recent_results is None else f"; CAGENET_RECENT_RESULTS={args.recent_results}")
        + "\n"
    )
    cells: list[Cell] = []
    memory: list[Memory] = []
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="cagenet-bench-api-") as tmp:
        for workers in args.workers:
            bench_server(Path(tmp), workers, png, args, cells, memory)
    report(cells, memory, args.rss_requests)
    print(f"_total {time.perf_counter() - started:.0f} s_")


if __name__ == "__main__":
    main()
