"""The metric catalogue (GET /api/metrics/catalogue) and a sweep's sensitivity view
(GET /api/sweeps/{group}/sensitivity), over a real server and SQLite file."""

from __future__ import annotations

import statistics

import april.metrics as am
from april import stats
from april.config import RunConfig
from april.metrics import FINAL_LEN, FINAL_SUCCESS, FINAL_WALL_S
from server.models import RunStatus
from server.store import crud
from server.store.db import make_engine, write_session
from tests.support.server import Live


def _finished(live: Live, cfg: RunConfig, final: dict[str, float], status: str = RunStatus.succeeded) -> int:
    engine = make_engine(live.settings.database_url)
    with write_session(engine) as s:
        run = crud.create_run(s, cfg=cfg)
        crud.set_status(s, run_id=run.id or 0, status=status, final=final)
        return int(run.id or 0)


SIM = {"sim_per_iter": 8, "max_sim_episodes": 400}  # m < n or ω = 0 learns from the simulator


def _perceived(group: str, n: int, m: int, omega: float, seed: int) -> RunConfig:
    return RunConfig.model_validate({"group": group, "seed": seed, "name": f"p n{n} m{m} w{omega} s{seed}",
                                     "input": "perceived", "perception": {"n": n, "m": m, "omega": omega},
                                     "budget": SIM})  # fmt: skip


def test_the_catalogue_names_every_metric_key_with_label_unit_and_direction(live: Live) -> None:
    r = live.client.get("/api/metrics/catalogue")
    assert r.status_code == 200, r.text
    by = {m["key"]: m for m in r.json()["metrics"]}
    constants = {
        v
        for k, v in vars(am).items()
        if k.isupper() and isinstance(v, str) and "/" in v and k != "PERC_ERR_PREFIX"
    }
    constants |= {am.PERC_ERR_PREFIX + a for a in am.SEMANTIC_NAMES}
    assert constants == set(by), constants ^ set(by)  # every key the core reports, and no other
    assert (by[FINAL_WALL_S]["label"], by[FINAL_WALL_S]["unit"], by[FINAL_WALL_S]["lower_is_better"]) == (
        "wall time",
        "s",
        True,
    )
    err = by["perception/err_m/x"]
    assert (err["label"], err["unit"], err["scale"], err["lower_is_better"]) == (
        "perceived gripper x error",
        "cm",
        100.0,
        True,
    )
    assert by[FINAL_SUCCESS]["lower_is_better"] is False and by[FINAL_SUCCESS]["unit"] == "%"
    assert by["rl/loss_policy"]["lower_is_better"] is None  # neither direction is better
    assert all(m["description"] and m["label"] != m["key"] for m in by.values())
    finals = [m["key"] for m in r.json()["metrics"] if m["final"]]
    assert finals[:2] == [FINAL_LEN, FINAL_SUCCESS] and all(k.startswith("final/") for k in finals)
    # the schema names the keys, so the page's generated types know them
    schema = live.client.get("/api/openapi.json").json()["components"]["schemas"]["MetricInfoPublic"]
    assert FINAL_LEN in schema["properties"]["key"]["enum"]


def test_sensitivity_groups_a_sweep_by_omega_and_by_n_minus_m(live: Live) -> None:
    g = "sens/a"  # a slash in the group name: the path still finds it
    lens = {(4, 0.0): [10.0, 14.0], (4, 0.5): [8.0, 9.0], (6, 0.5): [20.0]}
    ids: dict[tuple[int, float], list[int]] = {}
    for (m, w), values in lens.items():
        for seed, v in enumerate(values):
            ids.setdefault((m, w), []).append(
                _finished(live, _perceived(g, 6, m, w, seed), {FINAL_LEN: v, FINAL_SUCCESS: 1.0})
            )
    _finished(live, RunConfig(group=g), {FINAL_LEN: 3.0, FINAL_SUCCESS: 1.0})  # gt: no n, m, ω
    _finished(live, _perceived(g, 6, 4, 1.0, 0), {}, status=RunStatus.failed)
    live.client.post("/api/runs", json={"group": g})  # queued

    r = live.client.get(f"/api/sweeps/{g}/sensitivity", params={"metric": FINAL_LEN, "x": "omega"})
    assert r.status_code == 200, r.text
    body = r.json()
    assert (body["runs"], body["skipped"], body["pending"], body["failed"]) == (5, 1, 1, 1)
    assert [ln["label"] for ln in body["lines"]] == ["reach perceived n=6 m=4", "reach perceived n=6 m=6"]
    m4, m6 = body["lines"]
    assert [p["x"] for p in m4["points"]] == [0.0, 0.5] and [p["x"] for p in m6["points"]] == [0.5]
    p0 = m4["points"][0]
    want = stats.summarise([10.0, 14.0])
    assert (p0["mean"], p0["count"], p0["run_ids"], p0["seeds"]) == (12.0, 2, ids[(4, 0.0)], [0, 1])
    assert abs(p0["std"] - statistics.stdev([10.0, 14.0])) < 1e-12
    assert (p0["ci_low"], p0["ci_high"]) == (want.ci_low, want.ci_high) and p0["ci_low"] <= 12.0 <= p0[
        "ci_high"
    ]
    assert p0["run_names"] == ["p n6 m4 w0.0 s0", "p n6 m4 w0.0 s1"]
    one = m6["points"][0]
    assert (one["mean"], one["std"], one["ci_low"], one["ci_high"]) == (
        20.0,
        None,
        None,
        None,
    )  # one seed: no spread

    by_free = live.client.get(
        f"/api/sweeps/{g}/sensitivity", params={"metric": FINAL_LEN, "x": "n_minus_m"}
    ).json()
    assert [ln["label"] for ln in by_free["lines"]] == ["reach perceived ω=0", "reach perceived ω=0.5"]
    assert [(p["x"], p["mean"]) for p in by_free["lines"][1]["points"]] == [(0.0, 20.0), (2.0, 8.5)]
    assert by_free["x_label"].startswith("n − m")


def test_sensitivity_bad_input_is_a_clear_4xx(live: Live) -> None:
    _finished(live, _perceived("sens-b", 6, 4, 0.5, 0), {FINAL_LEN: 5.0})
    r = live.client.get("/api/sweeps/no-such-group/sensitivity")
    assert r.status_code == 404 and "no-such-group" in r.json()["detail"], r.text
    r = live.client.get("/api/sweeps/sens-b/sensitivity", params={"metric": "final/nope"})
    assert r.status_code == 422, r.text
    err = r.json()["detail"][0]
    assert err["field"] == "metric" and "final/nope" in err["msg"] and FINAL_LEN in err["msg"]
    r = live.client.get("/api/sweeps/sens-b/sensitivity", params={"x": "seed"})
    assert (
        r.status_code == 422
        and r.json()["detail"][0]["field"] == "x"
        and "omega" in r.json()["detail"][0]["msg"]
    )
    assert live.client.get("/api/sweeps/sens-b/sensitivity", params={"metric": ""}).status_code == 422
    # defaults: final/avg_len against ω
    ok = live.client.get("/api/sweeps/sens-b/sensitivity").json()
    assert ok["metric"] == FINAL_LEN and ok["x"] == "omega" and ok["lines"][0]["points"][0]["mean"] == 5.0


def test_compare_rows_carry_run_names_beside_ids(live: Live) -> None:
    a = _finished(live, _perceived("names", 6, 4, 0.5, 0), {FINAL_LEN: 5.0})
    b = _finished(live, _perceived("names", 6, 4, 0.5, 1), {FINAL_LEN: 7.0})
    row = live.client.get("/api/compare", params={"group": "names"}).json()["rows"][0]
    assert row["runs"] == [a, b] and row["run_names"] == ["p n6 m4 w0.5 s0", "p n6 m4 w0.5 s1"]
