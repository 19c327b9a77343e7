"""Server-sent events through real HTTP: live metrics within a second, Last-Event-ID replay."""

from __future__ import annotations

import threading
import time

import httpx
import pytest

from april.metrics import RL_LOSS
from server.jobs.sink import DBSink
from server.store.db import make_engine
from tests.support.server import Live, sse_events


def test_new_metric_reaches_sse_client_within_one_second(live: Live) -> None:
    run_id = live.client.post("/api/runs", json={}).json()["id"]
    sink = DBSink(
        make_engine(live.settings.database_url), run_id, live.settings.run_dir(run_id)
    )  # background flush
    latencies: list[float] = []
    with httpx.Client(base_url=live.url, timeout=10) as c, c.stream("GET", f"/api/runs/{run_id}/events") as r:
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/event-stream")
        events = sse_events(r)
        first = next(events)
        assert first.event == "status" and first.data["status"] == "queued" and first.data["snapshot"]
        assert next(events).event == "ready"
        for step in range(3):
            written = time.time()
            sink.metric(RL_LOSS, float(step), step)  # no flush: the sink's own thread must send it
            for ev in events:
                if ev.event == "metrics":
                    assert ev.data["points"][0][:3] == [RL_LOSS, step, float(step)]
                    latencies.append(time.time() - written)
                    break
    sink.close()
    assert max(latencies) < 1.0, latencies


def test_last_event_id_resumes_without_gaps_or_duplicates(live: Live) -> None:
    run_id = live.client.post("/api/runs", json={}).json()["id"]
    sink = DBSink(
        make_engine(live.settings.database_url), run_id, live.settings.run_dir(run_id), background=False
    )
    seen: list[int] = []
    last_id = None
    with httpx.Client(base_url=live.url, timeout=10) as c:
        with c.stream("GET", "/api/events", params={"kinds": "metrics"}) as r:
            events = sse_events(r)
            assert next(events).event == "ready"
            for step in range(5):
                sink.metric(RL_LOSS, 1.0, step)
                sink.flush()
            for ev in events:
                seen.append(ev.data["points"][0][1])
                last_id = ev.id
                if len(seen) == 2:
                    break  # the client drops the connection here
        for step in range(5, 8):  # written while disconnected
            sink.metric(RL_LOSS, 1.0, step)
            sink.flush()
        with c.stream(
            "GET", "/api/events", params={"kinds": "metrics"}, headers={"Last-Event-ID": last_id}
        ) as r:
            for ev in sse_events(r):
                if ev.event == "metrics":
                    seen.append(ev.data["points"][0][1])
                if len(seen) == 8:
                    break
    assert seen == list(range(8))
    sink.close()


def test_status_changes_are_streamed(live: Live) -> None:
    run_id = live.client.post("/api/runs", json={}).json()["id"]
    got: list[str] = []
    with httpx.Client(base_url=live.url, timeout=10) as c, c.stream("GET", f"/api/runs/{run_id}/events") as r:
        events = sse_events(r)
        next(events), next(events)
        threading.Timer(0.2, lambda: live.client.post(f"/api/runs/{run_id}/cancel")).start()
        for ev in events:
            if ev.event == "status":
                got.append(ev.data["status"])
                break
    assert got == ["cancelled"]
    assert live.client.get("/api/events", headers={"Last-Event-ID": "x"}).status_code == 400


@pytest.mark.timeout(60)  # a stream that never ends (keep-alive pings) fails here, not at the suite's 600 s
def test_a_run_deleted_while_a_client_streams_it_ends_its_stream_with_a_deleted_event(live: Live) -> None:
    run_id = live.client.post("/api/runs", json={"name": "deleted-while-streamed"}).json()["id"]
    live.client.post(f"/api/runs/{run_id}/cancel")
    with httpx.Client(base_url=live.url, timeout=httpx.Timeout(10, read=20)) as c:
        # a client asking for metrics only still hears that the run is gone
        with c.stream("GET", f"/api/runs/{run_id}/events", params={"kinds": "metrics"}) as r:
            events = sse_events(r)
            assert next(events).event == "status"
            assert next(events).event == "ready"
            assert live.client.delete(f"/api/runs/{run_id}").status_code == 204
            rest = list(events)  # the stream ends (a read timeout here would raise)
        assert [(ev.event, ev.data) for ev in rest] == [("deleted", {"run_id": run_id})]
        assert c.get(f"/api/runs/{run_id}/events").status_code == 404  # a reconnect is told
