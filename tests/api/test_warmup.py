"""The worker warm-up: /readyz waits for it, a failed one is logged and waits no longer."""

from __future__ import annotations

import logging
import threading
import time

import pytest
from fastapi.testclient import TestClient

from app.api import warmup
from app.api.state import ServiceState
from app.api.warmup import WarmUp
from tests.api.conftest import MakeClient


def wait_ready(client: TestClient, seconds: float = 120.0) -> dict[str, object]:
    deadline = time.monotonic() + seconds
    while True:
        r = client.get("/readyz")
        if r.status_code == 200 or time.monotonic() > deadline:
            return r.json()  # type: ignore[no-any-return]
        time.sleep(0.05)


def test_readyz_waits_for_the_warm_up(make_client: MakeClient, monkeypatch: pytest.MonkeyPatch) -> None:
    release = threading.Event()
    monkeypatch.setattr("app.api.app.warm_up_kernels", lambda *_: release.wait(30))
    client = make_client(warm_up=True)
    r = client.get("/readyz")
    assert r.status_code == 503
    assert r.json() == {
        "ready": False,
        "model_version": "v0001",
        "detail": "warming up: a first caging loads the compiled kernels",
    }
    # requests are served meanwhile
    assert client.get("/healthz").status_code == 200
    release.set()
    assert wait_ready(client, 30)["ready"] is True


def test_the_real_warm_up_cages_its_image(make_client: MakeClient) -> None:
    client = make_client(warm_up=True)
    assert wait_ready(client)["ready"] is True
    state: ServiceState = client.app.state.cagenet  # type: ignore[attr-defined]
    assert state.warm_up is not None and not state.warm_up.pending
    assert state.warm_up.error is None
    assert state.warm_up.seconds is not None and state.warm_up.seconds > 0


def test_the_warm_up_image_is_caged() -> None:
    from app.pipeline import CageRequest, run_cage

    outcome = run_cage(CageRequest(method="analytic", image=warmup.warm_up_image(), mm_per_px=0.5))
    assert outcome.document["caging_set"]["analytic"]["status"] == "caged"
    assert outcome.document["object"]["area_mm2"] == pytest.approx(1600, rel=0.05)


def test_a_failed_warm_up_is_logged_and_ends_the_wait(
    make_client: MakeClient, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    def broken(*_: object) -> None:
        raise RuntimeError("no kernels today")

    monkeypatch.setattr("app.api.app.warm_up_kernels", broken)
    with caplog.at_level(logging.WARNING, logger="cagenet.api"):
        client = make_client(warm_up=True)
        assert wait_ready(client, 30)["ready"] is True
    state: ServiceState = client.app.state.cagenet  # type: ignore[attr-defined]
    assert state.warm_up is not None and state.warm_up.error == "RuntimeError: no kernels today"
    assert "warm-up failed (RuntimeError: no kernels today)" in caplog.text


def test_warm_up_runs_its_work_once_in_a_thread() -> None:
    calls: list[str] = []
    started = threading.Event()

    def work() -> None:
        calls.append(threading.current_thread().name)
        started.set()

    w = WarmUp(work)
    assert w.wait(0) is False  # not started: still pending
    w.start()
    assert w.wait(10) and started.is_set()
    assert not w.pending
    assert calls == ["cagenet-warm-up"] and w.error is None
