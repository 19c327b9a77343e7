"""`april reproduce`: both tables end to end on a tiny budget, well-formed results files, and the
runs it records in the dashboard's database (table 2 with a store, table 3 without: ``--no-db``, and
as a tagged variant); variant overrides refused before anything runs."""

from __future__ import annotations

import csv
import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import torch
from fastapi.testclient import TestClient
from typer.testing import CliRunner

from april import stats
from april.cli import app, reproduce_store
from april.config import ConfigError
from april.reproduce import CLAIMS, COLUMNS, LATENT, ROWS, check_overrides, claims, main, row_config
from april.splits import TEST_SEED, VALIDATION_EPISODES, VALIDATION_SEED
from server.main import create_app
from server.models import RunStatus
from server.reproduce_store import EXECUTOR, ReproduceStore, group_name
from server.settings import Settings
from server.store import crud
from server.store.db import make_engine, read_session, write_session

TINY = {
    "env.max_steps": 15,
    "explore.episodes": 3,
    "explore.perception_episodes": 1,
    "budget.eval_episodes": 3,
    "budget.eval_every_episodes": 3,  # one monitoring point of 3 episodes, not 20
    "budget.iterations": 2,
}
GROUP = "reproduce-table2-quick"
TAG = "tiny"  # table 3 runs as a variant: results/table3_tiny_quick.*


@dataclass
class Quick:
    """One tiny reproduce of both tables: table 3 with no store (as the variant ``TAG``), then table 2
    into a database that a dashboard (dispatcher on) serves meanwhile."""

    out: dict[int, list[dict[str, Any]]]
    results: Path
    db: Path
    artifacts: Path
    wrote_without_store: list[Path]
    client: TestClient


@pytest.fixture(scope="module")
def quick(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Quick]:
    torch.set_num_threads(1)
    tmp = tmp_path_factory.mktemp("reproduce")
    db, arts = tmp / "db" / "experiments.db", tmp / "artifacts"
    kw: dict[str, Any] = dict(
        seeds=1, quick=True, extra=TINY, results_dir=tmp, command="april reproduce --quick (test)"
    )
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("APRIL_DATABASE_URL", f"sqlite:///{db}")  # what the store and the dashboard default to
        mp.setenv("APRIL_ARTIFACTS_DIR", str(arts))
        t3 = main([3], work_dir=tmp / "work", tag=TAG, **kw)[3]  # store=None: what `--no-db` runs
        wrote = [p for p in (db.parent, arts) if p.exists()]
        settings = Settings(viewer=False, poll_s=0.1, web_dist=tmp / "no-web")
        # a loopback client and Host, as a browser on this machine (the guard refuses others)
        app = create_app(settings)
        with (
            TestClient(app, base_url="http://127.0.0.1", client=("127.0.0.1", 50000)) as client,
            ReproduceStore() as store,
        ):
            t2 = main([2], store=store, **kw)[2]
            yield Quick({2: t2, 3: t3}, tmp, db, arts, wrote, client)


def test_row_configs_follow_the_paper_rows() -> None:
    for row in ROWS:
        cfg = row_config(row, seed=1, quick=False)
        assert cfg.env.name.value == row.env and cfg.seed == 1
        if row.semantic:  # trained on s̄ (GP + HER), tested through the encoder
            assert cfg.input.value == "perceived" and (cfg.perception.n, cfg.perception.m) == (6, 6)
        else:
            assert cfg.input.value == row.input
            assert (cfg.perception.n, cfg.perception.m, cfg.perception.omega) == (row.n, row.m, row.omega)
            assert cfg.budget.sim_per_iter > 0 and cfg.budget.max_sim_episodes > 15


@pytest.mark.timeout(600)
def test_reproduce_quick_writes_both_tables(quick: Quick) -> None:
    out, tmp_path = quick.out, quick.results
    assert set(out) == {2, 3}
    for table, n_rows, stem in ((2, 4, "table2_quick"), (3, 6, f"table3_{TAG}_quick")):
        with (tmp_path / f"{stem}.csv").open() as fh:
            rows = list(csv.DictReader(fh))
        assert len(rows) == n_rows
        assert list(rows[0]) == COLUMNS
        for r in rows:
            assert 1.0 <= float(r["mean_len"]) <= 15.0  # episodes of at most T = 15 actions
            assert 0.0 <= float(r["success"]) <= 1.0
            assert float(r["ratio"]) == pytest.approx(float(r["mean_len"]) / float(r["paper"]), rel=1e-6)
            assert r["env"] in ("reach", "reach_obstacle") and r["input"] in (
                "gt",
                "perceived",
                "gt+perceived",
            )
            assert float(r["sim_episodes"]) >= 3 and float(r["wall_s"]) > 0
        md = (tmp_path / f"{stem}.md").read_text()
        assert "april reproduce --quick (test)" in md and "## Targets" in md and "QUICK" in md
        assert "Overrides on every row: `env.max_steps=15`, `explore.episodes=3`" in md
        assert (f"**Variant `{TAG}`**" in md) == (table == 3)
        data = json.loads((tmp_path / f"{stem}.json").read_text())
        assert set(data["meta"]) >= {"command", "date", "machine"}
        assert data["overrides"] == TINY and data["tag"] == ("" if table == 2 else TAG)
        # the split and seeds it was measured on (april.splits), intervals and claims (april.stats)
        assert data["meta"]["split"] == "test" and data["seeds"] == 1
        assert data["meta"]["test_seeds"] == {"first": TEST_SEED, "count": TINY["budget.eval_episodes"]}
        assert data["meta"]["validation_seeds"] == {"first": VALIDATION_SEED, "count": VALIDATION_EPISODES}
        assert "the **test** resets 10000-10002" in md
        for r in data["rows"]:
            assert {"ci_low", "ci_high", "std_len", "budget"} <= set(r)
            assert r["std_len"] is None and r["ci_low"] is None  # one seed: no spread, no interval
            assert (
                len(r["episode_lengths"]) == 1
                and len(r["episode_lengths"][0]) == TINY["budget.eval_episodes"]
            )
            assert sum(r["episode_lengths"][0]) / TINY["budget.eval_episodes"] == pytest.approx(r["mean_len"])
            assert f"{r['mean_len']:.2f} [1 seed]" in md
        assert [c["claim"] for c in data["claims"]] == [c["claim"] for c in claims(table, data["rows"])]
        assert len(data["claims"]) == len(CLAIMS[table])
        for c in data["claims"]:
            assert set(c) >= {"claim", "diff", "ci_low", "ci_high", "method", "p_improve", "verdict"}
            assert c["method"] == stats.CLAIM_METHOD
            assert c["verdict"] == stats.TOO_FEW and c["ci_low"] is None and c["claim"] in md
    t3 = json.loads((tmp_path / f"table3_{TAG}_quick.json").read_text())
    matched = [r for r in t3["rows"] if r["budget"] == "latent" and r["m"] == r["n"] == 6]
    eight = next(r for r in t3["rows"] if r["n"] == 8)
    assert len(matched) == 1 and matched[0]["sim_episodes"] == eight["sim_episodes"]  # equal budgets
    assert matched[0]["renders"] > 0
    assert "(8,6) ω=1.0 < (6,6) ω=1.0 [latent budget]" in [c["claim"] for c in t3["claims"]]
    assert not (tmp_path / "table3_quick.csv").exists()  # a variant never writes the protocol's files
    by = {(r["input"], r["m"], r["omega"]): r for r in out[2]}
    # gt skips the perception-only episodes; the rows that see images count them
    assert by[("gt", None, None)]["sim_episodes"] == 3 and by[("gt", None, None)]["renders"] == 0
    assert by[("perceived", 6, 1.0)]["sim_episodes"] == by[("perceived", 6, 0.5)]["sim_episodes"] == 4
    latent = by[("perceived", 0, 0.0)]
    assert latent["sim_episodes"] > 4  # the latent row learned from simulator episodes of its own


def _table2_runs(quick: Quick) -> dict[tuple[str, int | None, int | None, float | None], dict[str, Any]]:
    runs = quick.client.get("/api/runs", params={"group": GROUP, "limit": 100}).json()["data"]
    return {(r["input"], r["n"], r["m"], r["omega"]): r for r in runs}


def test_reproduce_runs_land_in_the_db(quick: Quick) -> None:
    """Every (row, seed) is a succeeded run of the group, served by a dashboard on the same file."""
    c, table = quick.client, quick.out[2]
    runs = _table2_runs(quick)
    assert len(runs) == 4 and set(runs) == {(r["input"], r["n"], r["m"], r["omega"]) for r in table}
    for r in table:
        run = runs[(r["input"], r["n"], r["m"], r["omega"])]
        assert run["status"] == "succeeded" and run["executor"] == EXECUTOR and run["group"] == GROUP
        assert run["final"]["final/avg_len"] == pytest.approx(r["mean_len"])  # 1 seed: the table's figure
        assert run["config"]["group"] == GROUP and run["config"]["input"] == r["input"]
        assert run["config"]["budget"]["iterations"] == TINY["budget.iterations"]
    assert c.get("/api/groups").json() == [{"group": GROUP, "count": 4, "by_status": {"succeeded": 4}}]

    # the Compare page: one row per paper row, with the paper's number
    cmp = c.get("/api/compare", params={"group": GROUP}).json()
    paper = {(r.input, r.n, r.m, r.omega): r.paper for r in ROWS if r.table == 2}
    assert {(x["input"], x["n"], x["m"], x["omega"]): x["paper_avg_len"] for x in cmp["rows"]} == paper
    assert all(x["paper_table"] == 2 and x["metrics"]["final/avg_len"]["count"] == 1 for x in cmp["rows"])

    # trained runs stream curves, episodes and artifacts kept in their run folder
    base, latent = runs[("perceived", 6, 6, 1.0)], runs[("perceived", 6, 0, 0.0)]
    for run in (base, latent):
        series = c.get(f"/api/runs/{run['id']}/metrics").json()["series"]
        assert len(series["rl/loss"]["steps"]) == TINY["budget.iterations"] and "final/avg_len" in series
        assert len(c.get(f"/api/runs/{run['id']}/episodes").json()) == TINY["budget.eval_episodes"]
    arts = {a["name"] for a in c.get(f"/api/runs/{base['id']}/artifacts").json()}
    assert {"policy.pt", "perception.pt", "reconstructions.png", "final.json"} <= arts
    assert c.get(f"/api/runs/{base['id']}/artifacts/reconstructions.png").status_code == 200
    assert (quick.artifacts / str(base["id"]) / "policy.pt").is_file()

    # derived rows: the base run's policy, a fit of their own (ω = 0.5), recorded test episodes
    gt, half = runs[("gt", None, None, None)], runs[("perceived", 6, 6, 0.5)]
    for run in (gt, half):
        assert f"run {base['id']}" in run["message"]
        assert c.get(f"/api/runs/{run['id']}/artifacts/policy.pt").status_code == 200
        assert len(c.get(f"/api/runs/{run['id']}/episodes").json()) == TINY["budget.eval_episodes"]
    half_arts = {a["name"] for a in c.get(f"/api/runs/{half['id']}/artifacts").json()}
    assert {"perception.pt", "reconstructions.png", "final.json"} <= half_arts
    assert (quick.artifacts / str(half["id"]) / "perception.pt").is_file()
    assert "perception/loss" in c.get(f"/api/runs/{half['id']}/metrics").json()["series"]

    # SSE sees them: status, metrics and artifact events of the base run
    with read_session(make_engine(f"sqlite:///{quick.db}")) as s:
        kinds = {e.kind for e in crud.events_after(s, after_id=0, run_id=base["id"], limit=100_000)}
    assert {"status", "metrics", "artifact", "episode", "progress"} <= kinds


def test_no_db_writes_nothing(quick: Quick, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    assert quick.wrote_without_store == []  # table 3 ran with no store: no database, no run folders
    assert not any(r["env"] == "reach_obstacle" for r in _table2_runs(quick).values())
    db = tmp_path / "x.db"
    monkeypatch.setenv("APRIL_DATABASE_URL", f"sqlite:///{db}")
    assert reproduce_store(None, no_db=True) is None and not db.exists()
    res = CliRunner().invoke(app, ["reproduce", "--quick", "--no-db", "--db", str(db)])
    assert res.exit_code == 2 and "--no-db" in res.output and not db.exists()


def test_failed_row_keeps_its_metrics_and_is_never_requeued(tmp_path: Path) -> None:
    """A row whose training raises is failed with the error; runs of a live reproduce stay running
    through a server restart (never re-queued, never claimed)."""
    row = next(r for r in ROWS if r.table == 3 and r.input == "gt+perceived")
    with ReproduceStore(tmp_path / "e.db", tmp_path / "arts") as store:
        with pytest.raises(ValueError, match="boom"):
            with store.start(row, row_config(row, 0, quick=True), quick=True) as rec:
                rec.sink.metric("rl/loss", 1.5, 1)
                raise ValueError("boom")
        live = store.start(row, row_config(row, 1, quick=True), quick=True)
        with write_session(store.engine) as s:
            assert crud.interrupt_orphans(s) == []
            assert crud.claim_next_run(s, executor="local") is None
        with read_session(store.engine) as s:
            failed, running = crud.get_run(s, run_id=rec.run_id), crud.get_run(s, run_id=live.run_id)
            assert failed is not None and running is not None
            assert failed.status == RunStatus.failed and "ValueError: boom" in (failed.error or "")
            assert running.status == RunStatus.running and running.executor == EXECUTOR
            assert failed.group == group_name(3, quick=True) == "reproduce-table3-quick"
        with store.start(row, row_config(row, 2, quick=False), quick=False, tag="twoview") as tagged:
            tagged.finish({"final/avg_len": 4.0})
        with read_session(store.engine) as s:
            run = crud.get_run(s, run_id=tagged.run_id)
            assert (
                run is not None
                and run.group == "reproduce-table3-twoview"
                and run.status == RunStatus.succeeded
            )
        series, _ = crud.read_metrics(store.engine, run_id=rec.run_id)
        assert series["rl/loss"]["values"] == [1.5]
        assert rec.run_dir == tmp_path / "arts" / str(rec.run_id) and rec.run_dir.is_dir()
        live.finish({"final/avg_len": 3.0})


def test_variant_overrides_refused_before_anything_runs(tmp_path: Path) -> None:
    """`--set` needs `--tag`; a row's own fields, a section holding one, or a value some row refuses are
    each refused with the field named, before a database or a results file is made."""
    db = tmp_path / "e.db"
    cases = [
        (["--set", "budget.iterations=2"], "name the variant with --tag"),
        (["--set", "perception.n=8", "--tag", "v"], "--set perception.n: a field each row of the table sets"),
        (["--set", 'env={"max_steps": 20}', "--tag", "v"], "--set env: a section holding env.name"),
        (["--set", "seed=4", "--tag", "v"], "--set seed:"),
        (
            ["--set", "env.camera.extra_azimuths=[999]", "--tag", "v", "--table", "3"],
            "env.camera.extra_azimuths.0: Input should be less than or equal to 360",
        ),
        (["--set", "budget.iterations=2", "--tag", "Two Views"], "--tag 'Two Views'"),
    ]
    for args, message in cases:
        res = CliRunner().invoke(app, ["reproduce", "--db", str(db), *args])
        assert res.exit_code == 2 and message in res.output, (args, res.output)
    assert not db.exists() and not list(tmp_path.iterdir())
    with pytest.raises(ConfigError, match="perception.omega"):
        main([2], seeds=1, quick=True, extra={"perception.omega": 0.5}, results_dir=tmp_path)
    assert not list(tmp_path.iterdir())
    check_overrides({"env.camera.extra_azimuths": [330], "budget.iterations": 5}, [2, 3])  # allowed


def test_latent_cap_follows_a_variants_budgets() -> None:
    """The latent rows' simulator cap is exploration + RL episodes under the variant's budgets (the
    default: LATENT's), so more exploration is not refused nor eats the RL episodes."""
    row = next(r for r in ROWS if r.table == 3 and r.n == 8)
    assert row_config(row, 0, False).budget.max_sim_episodes == LATENT["budget.max_sim_episodes"]
    cfg = row_config(row, 0, False, {"explore.episodes": 40, "budget.iterations": 10})
    assert cfg.budget.max_sim_episodes == 40 + cfg.explore.perception_episodes + 10 * cfg.budget.sim_per_iter
    assert row_config(row, 0, False, {"budget.max_sim_episodes": 300}).budget.max_sim_episodes == 300


@pytest.mark.timeout(600)
def test_compare_api_gives_the_intervals_of_the_results_file(tmp_path: Path) -> None:
    """Two seeds of table 2 into a database; a real server's compare API reads the same mean, std and
    interval per row as the results file, both from april.stats over the same test episodes."""
    from tests.support.server import ThreadServer, free_port

    torch.set_num_threads(1)
    db, arts = tmp_path / "e.db", tmp_path / "arts"
    with ReproduceStore(db, arts) as store:
        main([2], seeds=2, quick=True, extra=TINY, results_dir=tmp_path, store=store, command="t")
    data = json.loads((tmp_path / "table2_quick.json").read_text())
    settings = Settings(database_url=f"sqlite:///{db}", artifacts_dir=arts, port=free_port(), viewer=False,
                        dispatcher=False, web_dist=tmp_path / "no-web")  # fmt: skip
    with ThreadServer(settings) as live:
        table = live.client.get("/api/compare", params={"group": GROUP}).json()
        csv_text = live.client.get("/api/compare", params={"group": GROUP, "format": "csv"}).text
    got = {(x["input"], x["n"], x["m"], x["omega"]): x["metrics"]["final/avg_len"] for x in table["rows"]}
    assert len(got) == len(data["rows"]) == 4
    for r in data["rows"]:
        s = got[(r["input"], r["n"], r["m"], r["omega"])]
        assert s["count"] == 2 and s["ci_episodes"] == TINY["budget.eval_episodes"]
        assert s["mean"] == pytest.approx(r["mean_len"]) and s["std"] == pytest.approx(r["std_len"])
        assert (s["ci_low"], s["ci_high"]) == pytest.approx((r["ci_low"], r["ci_high"]))
        direct = stats.summarise([sum(e) / len(e) for e in r["episode_lengths"]], r["episode_lengths"])
        assert (direct.ci_low, direct.ci_high) == pytest.approx((r["ci_low"], r["ci_high"]))
    head = next(csv.reader(csv_text.splitlines()))
    assert "final/avg_len_ci_low" in head and "final/avg_len_ci_high" in head
    # the claims: the compare API judges them by the results file's code (issue 34), same figures
    assert len(table["claims"]) == len(data["claims"]) == len(CLAIMS[2])
    for got_c, want in zip(table["claims"], data["claims"], strict=True):
        assert got_c["claim"] == want["claim"] and got_c["verdict"] == want["verdict"] == stats.TOO_FEW
        assert got_c["method"] == stats.CLAIM_METHOD and got_c["seeds"] == 2
        assert got_c["diff"] == pytest.approx(want["diff"])
        assert (got_c["ci_low"], got_c["ci_high"]) == pytest.approx((want["ci_low"], want["ci_high"]))


@pytest.mark.timeout(600)
def test_parallel_seeds_are_kept_and_resumed(tmp_path: Path) -> None:
    """``--jobs 2 --state DIR``: two seeds in two spawned processes, each kept in DIR; the same command
    again takes both (runs nothing: its work folder stays empty), and other row configs do not."""
    from april.reproduce import seed_state_path
    from april.reproduce.running import _load_seed

    state, extra = tmp_path / "state", {**TINY, "budget.iterations": 1}
    kw: dict[str, Any] = dict(seeds=2, quick=True, extra=extra, state_dir=state, command="test")
    first = main([2], jobs=2, results_dir=tmp_path / "r1", work_dir=tmp_path / "w1", **kw)[2]
    for seed in (0, 1):
        assert seed_state_path(state, 2, seed, True).exists()
    assert all(r["seeds"] == 2 and len(r["per_seed"].split()) == 2 for r in first)
    kept = [json.loads(seed_state_path(state, 2, s, True).read_text()) for s in (0, 1)]
    assert [k["seed"] for k in kept] == [0, 1] and all(len(k["finals"]) == len(first) for k in kept)
    # each seed ran in a work folder of its own (one per process), every row to its final.json
    work = tmp_path / "w1" / "table2"
    assert sorted(p.name for p in work.iterdir()) == ["seed0", "seed1"]
    assert all(len(list((work / s).rglob("final.json"))) >= 2 for s in ("seed0", "seed1"))
    again = main([2], jobs=2, results_dir=tmp_path / "r2", work_dir=tmp_path / "w2", **kw)[2]
    assert not any((tmp_path / "w2").rglob("*.npz")), "a kept seed was run again"
    assert [r["per_seed"] for r in again] == [r["per_seed"] for r in first]
    meta = json.loads((tmp_path / "r2" / "table2_quick.json").read_text())
    md = (tmp_path / "r2" / "table2_quick.md").read_text()
    assert meta["kept_seeds"] == [0, 1] and "kept from an earlier one" in md
    # the time target is not judged on seeds this command did not run
    assert "for the 0 seed(s) run (2 kept from --state)" in md and "≤ 60 min" not in md
    # another budget is another experiment: the kept seeds are not taken for it
    assert _load_seed(state, 2, 0, True, {**extra, "budget.iterations": 2}, "") is None
    assert _load_seed(state, 2, 0, True, extra, "") is not None


def test_a_field_added_at_its_neutral_value_keeps_the_seeds_kept_before_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A kept seed's fingerprint from before ``perception.unconditioned_box`` existed (the row configs
    without it) still matches while the field holds its neutral value; any other value is a new config."""
    import hashlib

    from april import config
    from april.reproduce import running
    from april.reproduce.rows import row_config, table_rows

    def before_the_field(extra: dict[str, Any] | None) -> str:
        dumps = []
        for r in table_rows(3):
            d = row_config(r, 0, False, extra).model_dump(
                mode="json", exclude={"threads", "device", "resources"}
            )
            del d["perception"]["unconditioned_box"]
            dumps.append(d)
        return hashlib.sha256(json.dumps(dumps, sort_keys=True).encode()).hexdigest()

    assert running._fingerprint(3, 0, False, None) == before_the_field(None)
    assert running._fingerprint(3, 0, False, {"perception.unconditioned_box": True}) != before_the_field(None)
    monkeypatch.setattr(config, "NEUTRAL_NEW_FIELDS", {})  # without the rule the new field would count
    assert running._fingerprint(3, 0, False, None) != before_the_field(None)


@pytest.mark.timeout(900)
def test_lanes_run_a_seeds_own_rows_beside_the_base_run_with_the_same_figures(tmp_path: Path) -> None:
    """``run_seed(lanes=2)`` (``--jobs 2`` with one seed): the rows that train a policy of their own
    run in a spawned process beside the base run (and in this one once its rows are done), and every
    row's figures are the ones it gets when the rows run one after another."""
    import os

    from april.metrics import FINAL_LEN, FINAL_WALL_S
    from april.reproduce.rows import table_rows
    from april.reproduce.running import run_seed

    extra = {**TINY, "budget.iterations": 1}
    seen: dict[int, list[Any]] = {1: [], 2: []}
    finals = {
        lanes: run_seed(
            3, 0, True, tmp_path / f"lanes{lanes}", extra=extra, on_row=seen[lanes].append, lanes=lanes
        )  # fmt: skip
        for lanes in (1, 2)
    }
    rows = table_rows(3)
    assert set(finals[1]) == set(finals[2]) == set(rows)
    for row in rows:
        one, two = finals[1][row], finals[2][row]
        assert two[FINAL_LEN] == one[FINAL_LEN], row.label
        assert two["episode_lengths"] == one["episode_lengths"], row.label
        assert two[FINAL_WALL_S] > 0
    assert all(rep.pid == os.getpid() for rep in seen[1])
    others = {rep.row for rep in seen[2] if rep.pid != os.getpid()}
    assert others, "no row ran in another process"
    assert all(not r.shares_base for r in others)  # the base run and the rows that reuse it stay here
    assert {rep.row for rep in seen[2]} == set(rows)
