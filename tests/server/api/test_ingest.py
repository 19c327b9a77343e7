"""The ingestion API over real HTTP on a real SQLite file: run tokens, batches stored once, files
confined to the run folder, and the HTTP store riding out a dashboard that is away for a while."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from pathlib import Path

import httpx
import pytest

from server.jobs.http_store import HTTPStore
from server.jobs.sink import ReportError, StoreSink
from server.settings import Settings
from server.store import crud, hash_token, make_run_token
from server.store.db import init_db, make_engine, write_session
from tests.support.server import Live, ThreadServer, sse_events, stored_counts

USER_TOKEN = "user-token-0123456789abcdef"


def claim(live: Live, name: str = "r") -> tuple[int, str]:
    """A run made through the API and claimed as the dispatcher would: (id, its attempt's token)."""
    run_id = live.client.post("/api/runs", json={"name": name}).json()["id"]
    engine = make_engine(live.settings.database_url)
    with write_session(engine) as s:
        run = crud.claim_next_run(s, executor="ray")
        assert run is not None and run.id == run_id
        token = make_run_token(run_id, run.attempts)
        crud.set_run_token(s, run=run, token_hash=hash_token(token))
    engine.dispose()
    return run_id, token


def counts(live: Live, run_id: int) -> tuple[int, int, int]:
    return stored_counts(live.settings.database_url, run_id)


def batch(seq: int, n: int = 3, step0: int = 0) -> dict:
    return {"seq": seq, "metrics": [["k", step0 + i, float(i), 1.0] for i in range(n)],
            "progress": [{"phase": "imagine", "fraction": 0.5, "message": "x"}]}  # fmt: skip


def ingest(live: Live, run_id: int, token: str | None, path: str = "/batch", **kw: object) -> httpx.Response:
    headers = {"Authorization": f"Bearer {token}"} if token is not None else {}
    headers.update(kw.pop("headers", {}))  # type: ignore[arg-type]
    return httpx.request(kw.pop("method", "POST"), f"{live.url}/api/ingest/runs/{run_id}{path}",  # type: ignore[arg-type]
                         headers=headers, timeout=30, **kw)  # fmt: skip


@pytest.fixture
def secured(make_settings: Callable[..., Settings]) -> Live:
    """A server with a user token (as on a cluster) and no dispatcher."""
    with ThreadServer(make_settings(dispatcher=False, token=USER_TOKEN, max_upload_bytes=4096)) as lv:
        yield lv


def test_a_batch_sent_twice_is_stored_once_and_streamed_once(secured: Live) -> None:
    run_id, token = claim(secured)
    with httpx.Client(
        base_url=secured.url, timeout=httpx.Timeout(10, read=20), headers=secured.client.headers
    ) as c:
        with c.stream("GET", f"/api/runs/{run_id}/events", params={"kinds": "metrics"}) as r:
            events = (e for e in sse_events(r) if e.event in ("ready", "metrics"))
            assert next(events).event == "ready"
            first = ingest(secured, run_id, token, json=batch(1))
            again = ingest(secured, run_id, token, json=batch(1))
            assert first.status_code == again.status_code == 200, first.text
            assert first.json()["stored"] is True and again.json()["stored"] is False
            assert ingest(secured, run_id, token, json=batch(2, step0=3)).json()["stored"] is True
            seen = [tuple(p[:3]) for _ in range(2) for p in next(events).data["points"]]
    assert seen == [("k", i, float(i % 3)) for i in range(6)]
    assert counts(secured, run_id)[0] == 6
    run = secured.client.get(f"/api/runs/{run_id}").json()
    assert (run["phase"], run["progress"]) == ("imagine", 0.5)
    series = secured.client.get(f"/api/runs/{run_id}/metrics").json()["series"]["k"]
    assert series["steps"] == list(range(6))


def test_wrong_other_and_ended_tokens_are_refused_and_store_nothing(secured: Live) -> None:
    run_id, token = claim(secured, "a")
    other_id, other_token = claim(secured, "b")
    cases = {
        None: 401,  # no token
        "nonsense": 401,
        f"{run_id}.1.not-the-secret": 401,
        USER_TOKEN: 401,  # the user token is not a run token
        other_token: 403,  # a real token, of another run
        f"{run_id}.0.old-attempt": 409,  # an earlier attempt's
    }
    for given, code in cases.items():
        for path, kw in (("/batch", {"json": batch(1)}), ("/start", {"method": "GET"}),
                         ("/files/policy.pt", {"method": "PUT", "content": b"x"})):  # fmt: skip
            r = ingest(secured, run_id, given, path, **kw)
            assert r.status_code == code, (given, path, r.status_code, r.text)
            assert r.json()["detail"], r.text
    assert counts(secured, run_id) == (0, 0, 0)
    assert not (secured.settings.run_dir(run_id) / "policy.pt").exists()
    # the user token does not open the ingestion API, and a run token opens nothing else
    assert secured.client.get(f"/api/ingest/runs/{run_id}/start").status_code == 401
    assert (
        httpx.get(f"{secured.url}/api/runs", headers={"Authorization": f"Bearer {token}"}).status_code == 401
    )
    # an ended (cancelled) run's token is refused with 409
    assert secured.client.post(f"/api/runs/{other_id}/cancel").status_code == 200
    engine = make_engine(secured.settings.database_url)
    with write_session(engine) as s:
        crud.set_status(s, run_id=other_id, status=crud.RunStatus.cancelled)
    engine.dispose()
    r = ingest(secured, other_id, other_token, json=batch(1))
    assert r.status_code == 409 and "cancelled" in r.json()["detail"]
    assert counts(secured, other_id) == (0, 0, 0)
    assert ingest(secured, run_id, token, json=batch(1)).status_code == 200  # the right one still works


def test_files_are_confined_size_limited_and_registered(secured: Live) -> None:
    run_id, token = claim(secured)
    for bad in ("../escape.pt", "..%2Fescape.pt", "%2Fetc%2Fpasswd", "a\\b", "nul%00.pt", "x" * 300):
        r = ingest(secured, run_id, token, f"/files/{bad}", method="PUT", content=b"x")
        assert r.status_code in (400, 403, 404), (bad, r.status_code)
    assert not (secured.settings.artifacts_dir / "escape.pt").exists()
    big = ingest(secured, run_id, token, "/files/big.bin", method="PUT", content=b"x" * 5000)
    assert big.status_code == 413 and "APRIL_MAX_UPLOAD_BYTES" in big.json()["detail"]
    chunked = ingest(secured, run_id, token, "/files/big.bin", method="PUT", content=iter([b"x" * 3000] * 2))
    assert chunked.status_code == 413
    assert not list(secured.settings.run_dir(run_id).glob("big.bin*"))
    ok = ingest(secured, run_id, token, "/files/policy.pt", method="PUT", content=iter([b"ab", b"cd"]))
    assert ok.status_code == 200 and ok.json()["size"] == 4
    # an artifact whose bytes were not uploaded is refused; an uploaded one is recorded and served
    missing = {"seq": 1, "artifacts": [{"name": "gp.pt", "size": 3, "sha256": "0" * 64}]}
    assert ingest(secured, run_id, token, json=missing).status_code == 409
    good = {"seq": 1, "artifacts": [{"name": "policy.pt", "size": 4, "sha256": ok.json()["sha256"]}]}
    assert ingest(secured, run_id, token, json=good).status_code == 200
    assert secured.client.get(f"/api/runs/{run_id}/artifacts/policy.pt").content == b"abcd"
    assert [f["name"] for f in ingest(secured, run_id, token, "/files", method="GET").json()] == ["policy.pt"]
    assert ingest(secured, run_id, token, "/files/policy.pt", method="GET").content == b"abcd"


def test_finish_is_idempotent_and_ends_the_token(secured: Live) -> None:
    run_id, token = claim(secured)
    body = {"status": "succeeded", "final": {"final/avg_len": 3.5, "final/success": None}}
    assert ingest(secured, run_id, token, "/finish", json=body).status_code == 200
    assert ingest(secured, run_id, token, "/finish", json=body).status_code == 200  # a retry
    run = secured.client.get(f"/api/runs/{run_id}").json()
    assert run["status"] == "succeeded" and run["final"] == {"final/avg_len": 3.5, "final/success": None}
    assert ingest(secured, run_id, token, json=batch(1)).status_code == 409
    assert (
        ingest(secured, run_id, token, "/finish", json={"status": "failed", "error": "x"}).status_code == 409
    )


def test_invalid_batches_are_422_not_5xx(secured: Live) -> None:
    run_id, token = claim(secured)
    for body in ({"seq": 0}, {"seq": 1, "metrics": [["k", "x", 1.0, 0.0]]}, {"seq": 2**63},
                 {"seq": 1, "progress": [{"phase": "p", "fraction": 2.0}]}, {"seq": 1, "metrics": "no"}):  # fmt: skip
        r = ingest(secured, run_id, token, json=body)
        assert r.status_code == 422, (body, r.status_code, r.text)
    r = ingest(secured, run_id, token, content=b"{not json", headers={"content-type": "application/json"})
    assert r.status_code in (401, 422)
    assert counts(secured, run_id) == (0, 0, 0)


def test_the_http_sink_rides_out_a_dashboard_restart_and_loses_nothing(
    make_settings: Callable[..., Settings], tmp_path: Path
) -> None:
    """The dashboard goes away for ~2 s while a sink reports: the sink buffers and retries, every
    point arrives once; the token (hashed in the database) still works after the restart."""
    settings = make_settings(dispatcher=False)
    server = ThreadServer(settings)
    live = server.__enter__()
    run_id, token = claim(live)
    store = HTTPStore(live.url, run_id, token, tmp_path / "scratch", give_up_s=30)
    sink = StoreSink(store, tmp_path / "scratch", flush_s=0.05, max_batch=500)
    sent = 0
    stop = threading.Event()

    def report() -> None:
        nonlocal sent
        while not stop.is_set():
            sink.metric("k", float(sent), sent)
            sent += 1
            if sent % 200 == 0:
                time.sleep(0.01)

    t = threading.Thread(target=report)
    t.start()
    try:
        time.sleep(0.5)
        server.__exit__()
        time.sleep(2.0)
        server = ThreadServer(settings)
        live = server.__enter__()
        time.sleep(0.5)
    finally:
        stop.set()
        t.join()
        sink.close()
    try:
        assert store.retries > 0  # it did have to wait for the dashboard
        assert sink.points_written == sent
        assert counts(live, run_id)[0] == sent
        steps = live.client.get(f"/api/runs/{run_id}/metrics").json()["series"]["k"]["steps"]
        assert steps == list(range(sent))
    finally:
        server.__exit__()


def test_the_http_sink_fails_the_run_with_a_clear_error_when_the_dashboard_stays_away(
    make_settings: Callable[..., Settings], tmp_path: Path
) -> None:
    settings = make_settings(dispatcher=False)
    engine = make_engine(settings.database_url)
    init_db(engine)
    engine.dispose()
    store = HTTPStore(f"http://127.0.0.1:{settings.port}", 1, "1.1.x", tmp_path, give_up_s=1.0)
    sink = StoreSink(store, tmp_path, background=False)
    sink.metric("k", 1.0, 1)
    t0 = time.monotonic()
    with pytest.raises(ReportError, match="unreachable for 1 s"):
        sink.flush()
    assert time.monotonic() - t0 < 5
    with pytest.raises(ReportError):  # kept: the core's next report raises it too
        sink.metric("k", 2.0, 2)
    assert json.dumps(str(sink.error))


def test_a_malformed_body_is_refused_for_its_credential_first(secured: Live) -> None:
    """Issue 35: the run token is checked before the body, so a caller without a valid one learns
    nothing from a 422 about what it sent (a bad body, a bad field, a bad query); with the right
    token the same bodies are 422."""
    run_id, token = claim(secured, "a")
    other_id, other_token = claim(secured, "b")
    bodies: list[dict[str, object]] = [
        {"json": {"seq": 0}},
        {"json": {"seq": 1, "metrics": "no"}},
        {"content": b"{not json", "headers": {"content-type": "application/json"}},
    ]
    for given, code in ((None, 401), ("nonsense", 401), (other_token, 403), (f"{run_id}.0.old-attempt", 409)):
        for kw in bodies:
            r = ingest(secured, run_id, given, **kw)  # type: ignore[arg-type]
            assert r.status_code == code, (given, kw, r.status_code, r.text)
    assert ingest(secured, run_id, None, "/finish", json={"status": "nope"}).status_code == 401
    for kw in bodies:
        r = ingest(secured, run_id, token, **kw)  # type: ignore[arg-type]
        assert r.status_code == 422, (kw, r.status_code, r.text)
    assert ingest(secured, run_id, token, "/finish", json={"status": "nope"}).status_code == 422
    assert counts(secured, run_id) == (0, 0, 0) and other_id != run_id
