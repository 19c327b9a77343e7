"""april_client against a real ``april serve`` on a scratch database (a token set, two runs at once).

One module-wide sweep of smoke-budget runs (``april_client.SMOKE``: seconds each) on two seeds; then
the frames are checked against the raw HTTP answers column by column, the claim against april.stats
on the same figures, errors for their messages, and ``april runs export`` for a parquet round trip.
"""

from __future__ import annotations

import io
import json
import math
import os
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pandas as pd
import pytest

import april_client as ac
from april import stats
from april.metrics import FINAL_LEN
from april_client.frames import PAGE_COLUMNS, exportable, flatten
from server.settings import Settings
from tests.support.server import ServerProcess, free_port

TOKEN = "client-test-token-0123"
APRIL = str(Path(sys.executable).with_name("april"))
GROUP, OTHER = "client-smoke", "client-smoke-lr"


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    folder = tmp_path_factory.mktemp("client")
    settings = Settings(database_url=f"sqlite:///{folder / 'experiments.db'}", artifacts_dir=folder / "artifacts",
                        port=free_port(), viewer=False, web_dist=folder / "no-web", token=TOKEN, poll_s=0.1)  # fmt: skip
    srv = ServerProcess(
        settings, folder / "server.log", env={"APRIL_CONCURRENCY": "2"}, argv=[APRIL, "serve"]
    )
    with srv:
        yield srv


@pytest.fixture(scope="module")
def client(server: ServerProcess) -> Iterator[ac.Client]:
    with ac.Client(server.url, TOKEN) as c:
        yield c


@pytest.fixture(scope="module")
def swept(client: ac.Client) -> dict[str, Any]:
    """Two settings (the default a2c.lr and 3e-3) on seeds 0 and 1, smoke budget, ground-truth input:
    four runs in two groups, launched and waited for through the client."""
    bar = io.StringIO()
    base = {"name": "smoke", "input": "gt"}
    ids = client.sweep({"seed": [0, 1]}, base=base, overrides=ac.SMOKE, group=GROUP)
    other = client.sweep({"seed": [0, 1]}, base=base, overrides={**ac.SMOKE, "a2c.lr": 3e-3}, group=OTHER)
    frame = client.wait(ids + other, timeout=540, file=bar)
    return {"ids": ids, "other": other, "frame": frame, "bar": bar.getvalue()}


def raw(server: ServerProcess, path: str, **params: Any) -> Any:
    assert server.client is not None
    r = server.client.get(path, params=params)
    assert r.status_code == 200, r.text
    return r.json() if "json" in r.headers["content-type"] else r.text


def same(a: Any, b: Any) -> bool:
    """Equal, NaN/None/NA counting as one null."""
    if a is None or (isinstance(a, float) and math.isnan(a)) or a is pd.NA or a is pd.NaT:
        return b is None or (isinstance(b, float) and math.isnan(b)) or b is pd.NA or b is pd.NaT
    if isinstance(a, float) or isinstance(b, float):
        return b is not None and not (isinstance(b, float) and math.isnan(b)) and float(a) == float(b)
    return a == b


def test_wait_follows_the_event_stream(swept: dict[str, Any]) -> None:
    frame = swept["frame"]
    assert list(frame["id"]) == swept["ids"] + swept["other"] and set(frame["status"]) == {"succeeded"}, (
        frame.T
    )
    bar = swept["bar"]
    # the bar was redrawn as the runs reported their phases (progress events), not only at the end
    assert "fit_gp" in bar or "explore" in bar or "evaluate" in bar, bar[-2000:]
    fractions = {float(f) for f in re.findall(r"(\d\.\d\d)/4 runs", bar)}
    assert any(0 < f < 4 and f != int(f) for f in fractions) and 4.0 in fractions, sorted(fractions)


def test_runs_frame_agrees_with_the_api(
    server: ServerProcess, client: ac.Client, swept: dict[str, Any]
) -> None:
    frame = client.runs(group=GROUP)
    answer = raw(server, "/api/runs", group=GROUP)["data"]
    assert list(frame.columns[: len(PAGE_COLUMNS)]) == PAGE_COLUMNS
    assert (
        list(frame["id"]) == [r["id"] for r in answer] == sorted(swept["ids"], reverse=True)
    )  # newest first
    assert (
        frame["id"].dtype == "int64" and frame["seed"].dtype == "int64" and str(frame["n"].dtype) == "Int64"
    )
    assert str(frame["started_at"].dtype) == "datetime64[us, UTC]" and frame[FINAL_LEN].dtype == "float64"
    assert frame["budget.iterations"].dtype == "int64" and frame["a2c.lr"].dtype == "float64"
    checked = 0
    for (_, row), run in zip(frame.iterrows(), answer, strict=True):
        for key in ("id", "name", "group", "env", "input", "n", "m", "omega", "seed", "status", "progress", "phase",
                    "message", "attempts", "executor", "worker", "cancel_requested"):  # fmt: skip
            assert same(run[key], row[key]), (key, run[key], row[key])
        for key in ("created_at", "started_at", "finished_at"):
            assert row[key] == pd.Timestamp(run[key]).tz_convert("UTC"), key
        for key, value in run["final"].items():
            assert same(value, row[key]), key
        for key, value in flatten(run["config"]).items():
            if key not in ("name", "group", "seed", "input"):  # the run's own columns, checked above
                assert same(value, row[key]), key
                checked += 1
        assert row["duration_s"] == pytest.approx(
            (pd.Timestamp(run["finished_at"]) - pd.Timestamp(run["started_at"])).total_seconds()
        )
    assert checked > 100  # the whole config, flattened
    # the filters are the server's: a config field by dotted path, the status, the limit
    assert list(client.runs(where={"seed": 1, "a2c.lr": 1e-3})["id"]) == [
        r["id"] for r in answer if r["seed"] == 1
    ]
    assert client.runs(status="failed").empty and len(client.runs(limit=1)) == 1


def test_metrics_and_episodes_agree_with_the_api(
    server: ServerProcess, client: ac.Client, swept: dict[str, Any]
) -> None:
    run_id = swept["ids"][0]
    frame = client.metrics(run_id)
    series = raw(server, f"/api/runs/{run_id}/metrics")["series"]
    assert list(frame.columns) == ["step", "key", "value", "time"]
    assert frame["step"].dtype == "int64" and frame["value"].dtype == "float64"
    assert str(frame["time"].dtype) == "datetime64[us, UTC]"
    assert len(frame) == sum(len(s["steps"]) for s in series.values()) > 0
    for key, s in series.items():
        part = frame[frame["key"] == key]
        assert list(part["step"]) == s["steps"]
        assert all(same(a, b) for a, b in zip(s["values"], part["value"], strict=True))
        assert [t.timestamp() for t in part["time"]] == pytest.approx(s["wall_time"], abs=1e-6)
    only = client.metrics(run_id, keys=[FINAL_LEN])
    assert set(only["key"]) == {FINAL_LEN}
    episodes = client.episodes(run_id)
    answer = raw(server, f"/api/runs/{run_id}/episodes", limit=1000)
    assert list(episodes["id"]) == [e["id"] for e in answer] and list(episodes["length"]) == [
        e["length"] for e in answer
    ]
    assert list(episodes["phase"]) == [e["phase"] for e in answer] and episodes["success"].dtype == "bool"


def test_compare_frame_is_the_servers_table(
    server: ServerProcess, client: ac.Client, swept: dict[str, Any]
) -> None:
    frame = client.compare(GROUP)
    table = raw(server, "/api/compare", group=GROUP)
    assert len(frame) == len(table["rows"]) == 1
    for (_, row), want in zip(frame.iterrows(), table["rows"], strict=True):
        for key in ("group", "env", "input", "n", "m", "omega", "runs", "run_names", "seeds", "paper_table",
                    "paper_avg_len"):  # fmt: skip
            assert same(want[key], row[key]) or list(want[key] or []) == list(row[key] or []), key
        for metric, stat in want["metrics"].items():
            for field, value in stat.items():
                assert same(value, row[f"{metric}_{field}"]), (metric, field)
    # the same figures as the server's CSV of the table, column for column
    csv = pd.read_csv(io.StringIO(raw(server, "/api/compare", group=GROUP, format="csv")))
    shared = [c for c in csv.columns if c in frame.columns]
    assert len(shared) > 20
    for col in shared:  # (the CSV spells a list as its items space-separated)
        ours = [" ".join(map(str, v)) if isinstance(v, list) else v for v in frame[col]]
        assert all(same(a, b) for a, b in zip(csv[col], ours, strict=True)), col
    assert frame[f"{FINAL_LEN}_ci_low"].notna().all()  # two seeds: an interval


def test_claim_is_april_stats_on_the_same_runs(
    server: ServerProcess, client: ac.Client, swept: dict[str, Any]
) -> None:
    a, b = swept["ids"], swept["other"]
    c = client.claim(a, b, label_a="lr 1e-3", label_b="lr 3e-3")
    assert c == type(c).model_validate(raw(server, "/api/compare/claim", a=",".join(map(str, a)),
                                           b=",".join(map(str, b)), label_a="lr 1e-3", label_b="lr 3e-3"))  # fmt: skip
    # the same judgement recomputed here from the API's figures: finals in seed order, test episodes
    # paired per reset (april.stats, the code april reproduce judges the paper's claims with)
    runs = {r["id"]: r for r in raw(server, "/api/runs", limit=100)["data"]}

    def side(ids: list[int]) -> tuple[list[float], list[list[float]]]:
        ids = sorted(ids, key=lambda i: runs[i]["seed"])
        eps = [
            sorted(raw(server, f"/api/runs/{i}/episodes", phase="eval"), key=lambda e: e["index"])
            for i in ids
        ]
        return [runs[i]["final"][FINAL_LEN] for i in ids], [[float(e["length"]) for e in ep] for ep in eps]

    (va, ea), (vb, eb) = side(a), side(b)
    want = stats.compare_claim("lr 1e-3 < lr 3e-3", va, vb, ea, eb)
    assert (c.claim, c.diff, c.ci_low, c.ci_high, c.p_improve, c.verdict, c.seeds) == (
        want.claim, want.diff, want.ci_low, want.ci_high, want.p_improve, want.verdict, want.seeds)  # fmt: skip
    assert (
        c.verdict in stats.VERDICTS
        and c.seeds == 2
        and c.episodes == len(ea[0]) == ac.SMOKE["budget.eval_episodes"]
    )
    assert c.a.values == va and c.b.seeds == [0, 1]
    one = client.claim([a[0]], [b[0]])
    assert one.seeds == 1 and one.ci_low is None and one.verdict == stats.TOO_FEW
    with pytest.raises(ac.InvalidRequest, match=r"b: A's seeds \[0\] and B's \[1\] differ"):
        client.claim([a[0]], [b[1]])
    with pytest.raises(ac.InvalidRequest, match=r"a: two runs share a seed"):
        client.claim([a[0], b[0]], b)
    with pytest.raises(ac.InvalidRequest, match="metric: run .* reported no final 'nope'"):
        client.claim(a, b, metric="nope")
    with pytest.raises(ac.NotFound, match="run 999999 not found"):
        client.claim([999999], b)


def test_a_bad_override_names_the_field(
    server: ServerProcess, client: ac.Client, swept: dict[str, Any]
) -> None:
    before = raw(server, "/api/runs")["count"]
    with pytest.raises(ac.InvalidRequest) as e:
        client.launch(overrides={"perception.n": 4, "perception.m": 8}, preset="quick")
    assert "perception.m" in str(e.value) and "perception.m" in e.value.fields, str(e.value)
    with pytest.raises(ac.InvalidRequest, match="a2c.lr"):
        client.launch(overrides=["a2c.lr=-1"])
    with pytest.raises(ac.InvalidRequest, match="perception.omega"):
        client.sweep({"perception.omega": [0.5, -2]}, overrides=ac.SMOKE)
    with pytest.raises(ac.InvalidRequest, match="preset"):
        client.launch(preset="no-such-recipe")
    with pytest.raises(
        ac.InvalidRequest, match="preset: 'no-such-recipe' is unknown; use one of default, v1, quick"
    ):
        client.sweep({"seed": [0]}, preset="no-such-recipe")
    assert raw(server, "/api/runs")["count"] == before  # nothing stored


def test_a_wrong_or_missing_token_is_a_clear_401(server: ServerProcess) -> None:
    with ac.Client(server.url, "not-the-token-at-all") as bad, pytest.raises(ac.AuthError) as e:
        bad.runs()
    assert e.value.status == 401 and "API token wrong" in str(e.value) and "refused" in str(e.value)
    with pytest.MonkeyPatch.context() as mp:
        mp.delenv("APRIL_TOKEN", raising=False)
        with (
            ac.Client(server.url) as none,
            pytest.raises(ac.AuthError, match="API token missing.*APRIL_TOKEN"),
        ):
            none.wait([1], timeout=5)  # the event stream too
    with (
        ac.Client(f"http://127.0.0.1:{free_port()}", TOKEN) as gone,
        pytest.raises(ac.ClientError, match="cannot reach"),
    ):
        gone.runs()


def test_cancel(client: ac.Client, swept: dict[str, Any]) -> None:
    run_id = client.launch({"name": "to cancel", "group": "cancel"}, overrides=ac.SMOKE)
    result = client.cancel([run_id])
    assert result.cancelled == [run_id]
    frame = client.wait([run_id], timeout=60, progress=False)
    assert list(frame["status"]) == ["cancelled"]
    assert client.cancel(run_id).skipped == [run_id]


def cli(server: ServerProcess, *args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "APRIL_URL": server.url, "APRIL_TOKEN": TOKEN}
    return subprocess.run([APRIL, "runs", *args], env=env, capture_output=True, text=True, timeout=120)


def test_cli_export_parquet_round_trips(server: ServerProcess, client: ac.Client, swept: dict[str, Any],
                                        tmp_path: Path) -> None:  # fmt: skip
    out = tmp_path / "runs.parquet"
    p = cli(server, "export", str(out), "--format", "parquet", "--group", GROUP)
    assert p.returncode == 0, p.stderr
    back = pd.read_parquet(out)
    want = exportable(client.runs(group=GROUP))
    assert list(back.columns) == list(want.columns)
    assert back.dtypes.to_dict() == want.dtypes.to_dict()
    pd.testing.assert_frame_equal(back, want)
    assert json.loads(back["env.camera.lookat"].iloc[0]) == pytest.approx([1.30, 0.75, 0.55])
    # csv to stdout, ls and show over the same client
    p = cli(server, "export", "-", "--group", GROUP)
    assert p.returncode == 0 and pd.read_csv(io.StringIO(p.stdout))["id"].tolist() == want["id"].tolist()
    p = cli(server, "ls", "--group", GROUP)
    assert p.returncode == 0 and all(str(i) in p.stdout for i in swept["ids"]) and "final/avg_len" in p.stdout
    p = cli(server, "show", str(swept["ids"][0]))
    assert p.returncode == 0 and any(
        line.split()[:2] == ["perception.omega", "1.0"] for line in p.stdout.splitlines()
    )
    p = cli(server, "ls", "--where", "perception.n=notjson", "--status", "nope")
    assert p.returncode == 2 and "status" in p.stderr, p.stderr


def test_the_core_imports_without_pandas() -> None:
    code = "import sys, april.cli, april.config, april.pipeline; sys.exit(int('pandas' in sys.modules))"
    assert subprocess.run([sys.executable, "-c", code], timeout=120).returncode == 0


def test_health_without_server_token_needed(server: ServerProcess) -> None:
    assert httpx.get(f"{server.url}/api/health", timeout=10).status_code == 200
