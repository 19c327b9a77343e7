"""Named recipes over the API and the Launch form's time estimate from earlier runs (issue 20), and a
real run's stored progress only moving forward to "done" (issue 22)."""

from __future__ import annotations

import json
import sqlite3
from typing import Any

from april.config import load_config
from april.recipes import RECIPES, recipe
from tests.support.server import TINY, Live


def _db(live: Live) -> sqlite3.Connection:
    return sqlite3.connect(live.settings.database_url.removeprefix("sqlite:///"))


def test_presets_list_the_recipes_and_a_run_takes_one(live: Live) -> None:
    presets = live.client.get("/api/presets").json()
    recipes = {p["id"]: p for p in presets if p["kind"] == "recipe"}
    assert set(recipes) == set(RECIPES)
    quick = recipes["quick"]
    assert quick["table"] is None and quick["paper_avg_len"] is None and "minute" in quick["description"]
    assert quick["config"] == load_config(preset="quick").model_dump(mode="json")
    assert quick["config"]["input"] == "perceived"
    assert quick["config"]["budget"]["iterations"] == recipe("quick")["budget.iterations"]
    assert recipes["v1"]["config"]["perception"]["epochs"] == recipe("v1")["perception.epochs"]
    assert all(p["table"] in (2, 3) for p in presets if p["kind"] == "table_row")

    # the recipe is laid under the fields given
    r = live.client.post("/api/runs", json={"preset": "quick", "seed": 3, "budget": {"iterations": 4}})
    assert r.status_code == 201, r.text
    cfg = r.json()["config"]
    assert cfg["seed"] == 3 and cfg["name"] == "quick" and cfg["input"] == "perceived"
    want = load_config(preset="quick").model_dump(mode="json")
    assert (
        cfg["budget"]["iterations"] == 4 and cfg["budget"]["eval_episodes"] == want["budget"]["eval_episodes"]
    )
    assert cfg["perception"]["epochs"] == want["perception"]["epochs"] and "preset" not in cfg
    assert cfg["explore"] == want["explore"]
    # without a preset nothing changes
    plain = live.client.post("/api/runs", json={"name": "plain"}).json()["config"]
    assert (
        plain["input"] == "gt"
        and plain["budget"]["iterations"]
        == live.client.get("/api/config/defaults").json()["budget"]["iterations"]
    )


def test_an_unknown_preset_is_refused_at_the_field(live: Live) -> None:
    before = live.client.get("/api/runs?limit=1").json()["count"]
    for method, url, kw in (
        ("POST", "/api/runs", {"json": {"preset": "turbo"}}),
        ("POST", "/api/estimate", {"json": {"preset": "turbo"}}),
        ("GET", "/api/estimate?preset=turbo", {}),
        ("POST", "/api/runs", {"json": {"preset": 3}}),
    ):
        r = live.client.request(method, url, **kw)
        assert r.status_code == 422, (url, r.text)
        fields = [d["field"] for d in r.json()["detail"]]
        assert fields == ["preset"], r.text
        assert "quick" in r.json()["detail"][0]["reason"]
    # a recipe and a field that cannot go together: 422 at the field, nothing stored
    r = live.client.post("/api/runs", json={"preset": "quick", "perception": {"m": 8}})
    assert r.status_code == 422 and [d["field"] for d in r.json()["detail"]] == ["perception.m"], r.text
    assert live.client.get("/api/runs?limit=1").json()["count"] == before


def test_no_earlier_run_says_so(live: Live) -> None:
    e = live.client.get("/api/estimate?preset=quick").json()
    assert e == {"seconds": None, "phases": {}, "runs": 0, "run_ids": [], "match": "none",
                 "basis": "no earlier run of this kind"}  # fmt: skip


def _progress(live: Live, run_id: int) -> list[tuple[str, float]]:
    with _db(live) as db:
        rows = db.execute(
            "SELECT data FROM event WHERE run_id = ? AND kind = 'progress' ORDER BY id", (run_id,)
        )
        return [(d["phase"], d["fraction"]) for d in (json.loads(r[0]) for r in rows)]


def test_estimate_from_a_finished_run_and_its_forward_only_progress(live_jobs: Live) -> None:
    live = live_jobs
    body: dict[str, Any] = {**TINY, "name": "first", "seed": 1}
    run = live.client.post("/api/runs", json=body).json()
    done = live.wait_status(run["id"], {"succeeded", "failed"}, timeout=240)
    assert done["status"] == "succeeded", done["error"]
    # the stored progress: forward only, weighted (gt: the loop starts at 10%), ending "done"
    seq = _progress(live, run["id"])
    fractions = [f for _, f in seq]
    assert fractions == sorted(fractions), seq
    assert seq[-1] == ("done", 1.0) and done["phase"] == "done" and done["progress"] == 1.0
    loop = [f for p, f in seq if p in ("imagine", "relabel", "update")]
    assert loop and min(loop) >= 0.1 - 1e-9 and max(loop) <= 0.95 + 1e-9

    # same kind: another name, group, seed, device, threads
    same = {**body, "name": "second", "group": "g", "seed": 7, "device": "cpu", "threads": 2}
    e = live.client.post("/api/estimate", json=same).json()
    assert e["match"] == "same" and e["runs"] == 1 and e["run_ids"] == [run["id"]]
    assert e["basis"] == "1 earlier run of this kind"
    assert abs(e["seconds"] - done["final"]["final/wall_s"]) < 1e-3
    assert set(e["phases"]) == {"explore", "fit_gp", "fit_perception", "rl", "evaluate"}
    assert 0 < sum(e["phases"].values()) <= e["seconds"] * 1.5 + 5
    # another learning rate, the same budget: the fallback, and it says so
    e = live.client.post("/api/estimate", json={**body, "a2c": {"lr": 0.0005}}).json()
    assert e["match"] == "budget" and e["runs"] == 1
    assert e["basis"] == "1 earlier run with the same env, input and budget"
    # another budget, or another input: nothing to go by
    e = live.client.post("/api/estimate", json={**body, "budget": {**TINY["budget"], "iterations": 3}}).json()
    assert e["match"] == "none" and e["seconds"] is None
    assert live.client.post("/api/estimate", json={**body, "input": "perceived"}).json()["runs"] == 0
