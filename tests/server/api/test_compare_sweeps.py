"""Sweeps and presets expand into runs; the compare table aggregates over seeds beside the paper."""

from __future__ import annotations

import csv
import io
import json
import statistics

from april.config import RunConfig
from april.metrics import FINAL_LEN, FINAL_SUCCESS
from april.splits import TEST_SEED, VALIDATION_EPISODES, VALIDATION_SEED, split_of
from server.models import RunStatus
from server.store import crud
from server.store.db import make_engine, write_session
from tests.support.server import Live


def test_grid_sweep_makes_the_cartesian_product_in_one_group(live: Live) -> None:
    # ω = 0 is a latent-input variant: it learns from simulator episodes, which the base must allow
    # (else the sweep is refused at submit, issue 36: test_bad_sweep_point_is_422_and_stores_nothing)
    base = {"input": "perceived", "perception": {"n": 6, "m": 6},
            "budget": {"sim_per_iter": 8, "max_sim_episodes": 400}}  # fmt: skip
    body = {
        "group": "omega-sweep",
        "base": base,
        "grid": {"perception.omega": [0.0, 0.5, 1.0], "seed": [0, 1, 2]},
    }
    r = live.client.post("/api/sweeps", json=body)
    assert r.status_code == 201, r.text
    assert r.json()["count"] == 9 and r.json()["group"] == "omega-sweep"
    runs = live.client.get("/api/runs", params={"group": "omega-sweep", "limit": 100}).json()["data"]
    assert sorted((x["omega"], x["seed"]) for x in runs) == [
        (w, s) for w in (0.0, 0.5, 1.0) for s in range(3)
    ]
    assert all(x["status"] == "queued" for x in runs)


def test_grid_sweeps_evaluate_on_validation_unless_asked_for_test(live: Live) -> None:
    """Issue 34: a grid compares settings, so its runs read the validation resets by default (the
    launch form sends the test split's eval_seed: it is moved); split=test keeps the base's; a preset
    (a paper table) stays on test, and split=validation on one is refused naming the field."""
    base = {"budget": {"eval_seed": TEST_SEED, "eval_episodes": 150}}
    r = live.client.post("/api/sweeps", json={"group": "val", "base": base, "grid": {"seed": [0, 1]}})
    assert r.status_code == 201, r.text
    for run in r.json()["runs"]:
        b = run["config"]["budget"]
        assert (b["eval_seed"], b["eval_episodes"]) == (VALIDATION_SEED, VALIDATION_EPISODES)
        assert split_of(b["eval_seed"], b["eval_episodes"]) == "validation"
    r = live.client.post(
        "/api/sweeps", json={"group": "t", "base": base, "grid": {"seed": [0]}, "split": "test"}
    )
    assert r.status_code == 201 and r.json()["runs"][0]["config"]["budget"]["eval_seed"] == TEST_SEED
    r = live.client.post("/api/sweeps", json={"preset": "table2", "seeds": [0], "split": "validation"})
    assert r.status_code == 422 and "split" in r.text, r.text
    r = live.client.post("/api/sweeps", json={"preset": "table2", "seeds": [0]})
    assert all(run["config"]["budget"]["eval_seed"] == TEST_SEED for run in r.json()["runs"])


def test_bad_sweep_point_is_422_and_stores_nothing(live: Live) -> None:
    sim = {"sim_per_iter": 8, "max_sim_episodes": 400}  # m < n learns from the simulator (issue 36)
    body = {
        "base": {"input": "perceived", "budget": sim},
        "grid": {"perception.m": [2, 7], "perception.n": [6]},
    }
    r = live.client.post("/api/sweeps", json=body)
    assert r.status_code == 422 and "perception.m" in r.json()["detail"][0]["msg"], r.text
    assert live.client.post("/api/sweeps", json={"grid": {}}).status_code == 422
    assert live.client.post("/api/sweeps", json={"preset": "table9"}).status_code == 422
    assert live.client.post("/api/sweeps", json={"grid": {"seed": list(range(1001))}}).status_code == 422
    assert live.client.get("/api/runs").json()["count"] == 0


def test_presets_cover_both_tables_and_launch_as_a_sweep(live: Live) -> None:
    presets = [p for p in live.client.get("/api/presets").json() if p["kind"] == "table_row"]
    assert [p["table"] for p in presets] == [2] * 4 + [3] * 5
    row = next(p for p in presets if p["table"] == 3 and p["config"]["perception"]["n"] == 8)
    assert row["paper_avg_len"] == 20.83 and row["config"]["env"]["name"] == "reach_obstacle"
    r = live.client.post("/api/sweeps", json={"preset": "table2", "seeds": [0, 1, 2]})
    assert r.status_code == 201 and r.json()["count"] == 12 and r.json()["group"]
    assert live.client.get("/api/runs", params={"input": "gt", "env": "reach"}).json()["count"] == 3


def _finished(live: Live, cfg: RunConfig, final: dict[str, float]) -> int:
    engine = make_engine(live.settings.database_url)
    with write_session(engine) as s:
        run = crud.create_run(s, cfg=cfg)
        crud.set_status(s, run_id=run.id or 0, status=RunStatus.succeeded, final=final)
        return int(run.id or 0)


def test_compare_groups_by_setting_aggregates_seeds_and_shows_paper_numbers(live: Live) -> None:
    lens = {0: 3.0, 1: 4.0, 2: 8.0}
    gt_ids = [
        _finished(live, RunConfig(group="g", seed=s), {FINAL_LEN: v, FINAL_SUCCESS: 1.0})
        for s, v in lens.items()
    ]
    perceived = RunConfig.model_validate(
        {"group": "g", "input": "perceived", "perception": {"n": 6, "m": 6, "omega": 0.5}}
    )
    p_id = _finished(live, perceived, {FINAL_LEN: 20.0, FINAL_SUCCESS: 0.5})
    odd = RunConfig.model_validate(
        {"group": "g", "input": "perceived", "perception": {"n": 5, "m": 2, "omega": 2.0},
         "budget": {"sim_per_iter": 8, "max_sim_episodes": 400}}
    )  # fmt: skip
    _finished(live, odd, {FINAL_LEN: 40.0, FINAL_SUCCESS: 0.1})
    live.client.post("/api/runs", json={"group": "g"})  # queued: not in the table
    table = live.client.get("/api/compare", params={"group": "g"}).json()
    assert table["metrics"][:2] == [FINAL_LEN, FINAL_SUCCESS]
    gt, p, o = table["rows"]
    assert (gt["env"], gt["input"], gt["n"], gt["paper_avg_len"], gt["paper_table"]) == (
        "reach",
        "gt",
        None,
        3.10,
        2,
    )
    assert gt["runs"] == gt_ids and gt["seeds"] == [0, 1, 2]
    stat = gt["metrics"][FINAL_LEN]
    assert stat["count"] == 3 and abs(stat["mean"] - 5.0) < 1e-9
    assert abs(stat["std"] - statistics.stdev(lens.values())) < 1e-9
    assert (p["n"], p["m"], p["omega"], p["paper_avg_len"], p["runs"]) == (6, 6, 0.5, 17.06, [p_id])
    assert p["metrics"][FINAL_LEN] == {
        "mean": 20.0,
        "std": None,
        "count": 1,
        "ci_low": None,
        "ci_high": None,
        "ci_episodes": None,
    }  # one seed: no spread, no interval
    assert o["paper_avg_len"] is None and o["paper_table"] is None
    subset = live.client.get("/api/compare", params={"ids": f"{gt_ids[0]},{p_id}"}).json()
    assert [r["runs"] for r in subset["rows"]] == [[gt_ids[0]], [p_id]]
    r = live.client.get("/api/compare", params={"group": "g", "format": "csv"})
    assert r.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(r.text)))
    assert len(rows) == 3 and float(rows[0][f"{FINAL_LEN}_mean"]) == 5.0 and rows[0]["paper_avg_len"] == "3.1"
    first = table["rows"][0]
    assert rows[0]["run_ids"] == " ".join(map(str, first["runs"])) and rows[0]["run_count"] == str(
        len(first["runs"])
    )
    assert json.loads(json.dumps(table))  # plain JSON


def test_compare_several_groups_keeps_rows_per_group_in_json_and_csv(live: Live) -> None:
    a = [
        _finished(live, RunConfig(group="a", seed=s), {FINAL_LEN: 3.0 + s, FINAL_SUCCESS: 1.0})
        for s in (0, 1)
    ]
    b = [
        _finished(live, RunConfig(group="b", seed=s), {FINAL_LEN: 10.0 + s, FINAL_SUCCESS: 0.5})
        for s in (0, 1)
    ]
    pb = _finished(
        live,
        RunConfig.model_validate({"group": "b", "input": "perceived", "perception": {"n": 6, "m": 6}}),
        {FINAL_LEN: 15.0, FINAL_SUCCESS: 0.2},
    )
    c = _finished(live, RunConfig(group="c"), {FINAL_LEN: 1.0, FINAL_SUCCESS: 1.0})  # not asked for
    for params in ([("group", "b"), ("group", "a")], {"group": "b,a"}):
        table = live.client.get("/api/compare", params=params).json()
        # the same (env, input, n, m, ω) in two groups: two rows, each tagged, in the order asked
        got = [(r["group"], r["input"], r["runs"]) for r in table["rows"]]
        assert got == [("b", "gt", b), ("b", "perceived", [pb]), ("a", "gt", a)], got
        means = [r["metrics"][FINAL_LEN]["mean"] for r in table["rows"]]
        assert means == [10.5, 15.0, 3.5]
    one = live.client.get("/api/compare", params={"group": "a"}).json()["rows"]
    assert [(r["group"], r["runs"]) for r in one] == [("a", a)]
    everything = live.client.get("/api/compare").json()["rows"]
    assert [(r["group"], r["runs"]) for r in everything] == [(None, sorted([*a, *b, c])), (None, [pb])]
    r = live.client.get("/api/compare", params=[("group", "a"), ("group", "b"), ("format", "csv")])
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(r.text)))
    assert next(csv.reader(io.StringIO(r.text)))[0] == "group"
    assert [(x["group"], x["input"], float(x[f"{FINAL_LEN}_mean"])) for x in rows] == [
        ("a", "gt", 3.5), ("b", "gt", 10.5), ("b", "perceived", 15.0)
    ]  # fmt: skip
    assert live.client.get("/api/compare", params={"ids": "x"}).status_code == 422


def test_a_group_named_with_a_comma_is_one_group(live: Live) -> None:
    x = _finished(live, RunConfig(group="x,y", seed=0), {FINAL_LEN: 4.0})
    _finished(live, RunConfig(group="x", seed=0), {FINAL_LEN: 9.0})
    rows = live.client.get("/api/compare", params={"group": "x,y"}).json()["rows"]
    assert [(r["group"], r["runs"]) for r in rows] == [("x,y", [x])]


def test_groups_lists_names_with_counts_by_status(live: Live) -> None:
    _finished(live, RunConfig(group="sweepA", seed=0), {FINAL_LEN: 4.0})
    _finished(live, RunConfig(group="sweepA", seed=1), {FINAL_LEN: 5.0})
    assert live.client.post("/api/runs", json={"group": "sweepA", "seed": 2}).status_code == 201
    assert (
        live.client.post("/api/sweeps", json={"group": "sweepB", "grid": {"seed": [0, 1, 2]}}).status_code
        == 201
    )
    assert live.client.post("/api/runs", json={"name": "ungrouped"}).status_code == 201
    got = live.client.get("/api/groups").json()
    assert got == [
        {"group": "sweepA", "count": 3, "by_status": {"queued": 1, "succeeded": 2}},
        {"group": "sweepB", "count": 3, "by_status": {"queued": 3}},
    ]
