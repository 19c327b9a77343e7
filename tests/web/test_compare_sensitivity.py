"""The Compare page's labels, run names and best markers, and the sensitivity view, in headless
Chromium over a real server, database and pipeline: a small real sweep (2 ω × 2 seeds of tiny
perceived runs) launched through the API, then read on the page and checked against the API."""

from __future__ import annotations

import time
from typing import Any

import pytest

from tests.web.conftest import TINY, shot

pytestmark = [pytest.mark.browser, pytest.mark.timeout(420)]

GROUP = "sens-sweep"
BASE: dict[str, Any] = {
    **TINY,
    "name": "sens",
    "input": "perceived",
    "perception": {"n": 6, "m": 6, "epochs": 1},
}


@pytest.fixture(scope="module")
def sweep(live: Any) -> list[dict[str, Any]]:
    """The sweep's four runs, finished (the smallest budgets that still run every phase)."""
    t0 = time.monotonic()
    r = live.client.post("/api/sweeps", json={"group": GROUP, "base": BASE,
                                              "grid": {"perception.omega": [0.5, 1.0], "seed": [0, 1]}})  # fmt: skip
    assert r.status_code == 201, r.text
    ids = [x["id"] for x in r.json()["runs"]]
    assert len(ids) == 4, r.json()
    deadline = time.monotonic() + 300
    runs: list[dict[str, Any]] = []
    while time.monotonic() < deadline:
        runs = live.client.get("/api/runs", params={"group": GROUP, "limit": 10}).json()["data"]
        if all(x["status"] in ("succeeded", "failed", "cancelled") for x in runs):
            break
        time.sleep(0.5)
    assert sorted(x["id"] for x in runs) == sorted(ids)
    assert all(x["status"] == "succeeded" for x in runs), [(x["id"], x["status"], x["error"]) for x in runs]
    print(f"sweep of {len(ids)} runs finished in {time.monotonic() - t0:.1f} s")  # noqa: T201
    return runs


def test_compare_labels_run_names_best_markers_and_integer_steps(
    live: Any, sweep: list[dict[str, Any]], page: Any
) -> None:
    table = live.client.get("/api/compare", params={"group": GROUP}).json()
    page.goto(f"{live.url}/#/compare?group={GROUP}")
    rows = page.locator("table.compare tbody tr[data-row]")
    rows.first.wait_for()
    assert rows.count() == 2 == len(table["rows"])
    # labels with units from the catalogue, and a tooltip saying what each column is
    wall = page.locator('th[data-sort="metric:final/wall_s"]')
    assert wall.inner_text().strip() == "wall time (s)"
    assert "Lower is better" in (wall.get_attribute("title") or "")
    assert page.locator('th[data-sort="metric:final/success"]').inner_text().strip() == "success rate (%)"
    head = page.locator("table.compare thead").inner_text()
    assert "final/" not in head  # no raw keys
    for th in page.locator("table.compare thead th[data-sort]").all():
        assert len(th.get_attribute("title") or "") > 10, th.inner_html()
    # run names beside ids
    text = page.locator("table.compare tbody").inner_text()
    for run in sweep:
        assert f"#{run['id']} {run['name']}" in text, text
    assert "no spread" not in text  # two seeds a row: every cell has a spread (a measured 0 reads ± 0.00)
    # the best row per metric: the lowest mean wall time (the API's numbers), ★ in that cell only
    by_id = {r["runs"][0]: r for r in table["rows"]}
    walls = {rid: r["metrics"]["final/wall_s"]["mean"] for rid, r in by_id.items()}
    fastest = min(walls, key=walls.__getitem__)
    marked = page.locator('td.best[data-metric="final/wall_s"]')
    assert marked.count() == 1
    assert f"#{fastest} " in marked.locator("xpath=..").locator("td.runs-cell").inner_text()
    assert marked.locator(".best-mark").inner_text() == "★"
    lens = [r["metrics"]["final/avg_len"]["mean"] for r in table["rows"]]
    assert page.locator('td.best[data-metric="final/avg_len"]').count() == (
        0 if len(set(lens)) == 1 else lens.count(min(lens))
    )
    assert page.locator('td.best[data-metric="final/std_len"]').count() == 0  # neither direction is better

    # learning curves: whole-number step ticks, and each row's best evaluation step
    fig = page.locator(".curve-chart figure.chart")
    fig.wait_for()
    page.wait_for_function("() => !!document.querySelector('.curve-chart figure.chart')?.dataset.xTicks")
    ticks = [float(t) for t in (fig.get_attribute("data-x-ticks") or "").split(",")]
    assert ticks and all(t == int(t) for t in ticks), ticks
    assert page.locator("select.curve-key option:checked").inner_text() == "validation episode length (steps)"
    steps = page.locator(".best-steps li")
    assert steps.count() == 2
    for row in table["rows"]:
        series = [live.client.get(f"/api/runs/{rid}/metrics", params={"keys": "eval/avg_len"}).json()["series"]["eval/avg_len"]
                  for rid in row["runs"]]  # fmt: skip
        assert all(s["steps"] == series[0]["steps"] for s in series)
        means = [sum(v) / len(v) for v in zip(*(s["values"] for s in series), strict=True)]
        best = series[0]["steps"][means.index(min(means))]
        li = page.locator(f".best-steps li[data-step='{best}']")
        assert li.count() >= 1 and f"best at step {best}" in li.first.inner_text()
    shot(page, "compare-labels")


def test_sensitivity_view_from_the_sweep(live: Any, sweep: list[dict[str, Any]], page: Any) -> None:
    api = live.client.get(
        f"/api/sweeps/{GROUP}/sensitivity", params={"metric": "final/avg_len", "x": "omega"}
    ).json()
    assert [ln["label"] for ln in api["lines"]] == ["reach perceived n=6 m=6"]
    assert [(p["x"], p["count"]) for p in api["lines"][0]["points"]] == [(0.5, 2), (1.0, 2)]

    page.goto(f"{live.url}/#/compare?group={GROUP}")
    page.click(f'button.sens-open[data-group="{GROUP}"]')
    view = page.locator(".sensitivity-view")
    page.wait_for_function("() => document.querySelector('.sensitivity-view')?.dataset.ready === '1'")
    assert "sens=sens-sweep" in page.url
    rows = view.locator("table.sensitivity tbody tr")
    assert rows.count() == 2, (
        view.get_attribute("data-mounts"),
        view.locator("table.sensitivity").inner_html()[:3000],
    )
    for tr, p in zip(rows.all(), api["lines"][0]["points"], strict=True):
        cells = [c.inner_text() for c in tr.locator("td").all()]
        assert cells[0] == "reach perceived n=6 m=6" and float(cells[1]) == p["x"]
        assert abs(float(cells[2].split()[0]) - p["mean"]) <= 0.01 * max(abs(p["mean"]), 1)
        if p["ci_low"] is not None:  # two seeds: an interval, no "± 0"
            assert cells[2].count("[") == 1 and "±" not in cells[2]
        for rid in p["run_ids"]:
            assert f"#{rid}" in cells[3]
    view.locator(".sens-chart figure.chart canvas").wait_for()
    # the learning curves still draw in their own box beside the view (each chart in its container)
    page.locator(".curves .curve-chart figure.chart canvas").wait_for()
    assert (
        page.locator(".curve-chart figure.chart").count() == 1
        and page.locator(".sens-chart figure.chart").count() == 1
    )
    assert (page.locator(".curve-chart figure.chart").get_attribute("aria-label") or "").startswith(
        "validation episode length"
    )
    assert (view.locator(".sens-chart figure.chart").get_attribute("aria-label") or "").startswith(
        "avg episode length"
    )
    assert "avg episode length (steps)" in view.locator("table.sensitivity thead").inner_text()
    assert "4 runs used" in view.locator(".sens-note").inner_text()
    # the ω axis ticks at the ω swept (a symmetric-log scale: web/test's omegaAxis), not uPlot's spacing
    page.wait_for_function("() => !!document.querySelector('.sens-chart figure.chart')?.dataset.xTickPos")
    fig = view.locator(".sens-chart figure.chart")
    assert [float(t) for t in (fig.get_attribute("data-x-ticks") or "").split(",")] == [0.5, 1.0]
    left, right = (int(v) for v in (fig.get_attribute("data-x-tick-pos") or "").split(","))
    assert 0 <= left < right
    assert fig.get_attribute("data-x-tick-labels") == "0.5,1"  # each ω labelled (none filtered out)
    shot(page, "sensitivity-omega")

    # against n − m: a line per ω, each at n − m = 0; whole-number ticks
    page.select_option("select.sens-x", "n_minus_m")
    page.wait_for_function("() => document.querySelector('.sensitivity-view')?.dataset.ready === '1'"
                           " && document.querySelectorAll('table.sensitivity tbody tr[data-line^=\"reach perceived ω\"]').length === 2")  # fmt: skip
    labels = [tr.get_attribute("data-line") for tr in rows.all()]
    assert labels == ["reach perceived ω=0.5", "reach perceived ω=1"]
    assert all(tr.get_attribute("data-x") == "0" for tr in rows.all())
    page.wait_for_function("() => !!document.querySelector('.sens-chart figure.chart')?.dataset.xTicks")
    ticks = [
        float(t)
        for t in (view.locator(".sens-chart figure.chart").get_attribute("data-x-ticks") or "").split(",")
    ]
    assert all(t == int(t) for t in ticks), ticks
    # another metric, by its label
    page.select_option("select.sens-metric", "final/success")
    page.wait_for_function(
        "() => document.querySelector('table.sensitivity thead')?.textContent.includes('success rate (%)')"
    )
    assert "sx=n_minus_m" in page.url and "smetric=final%2Fsuccess" in page.url

    # the choice survives a reload (it is in the URL)
    page.reload()
    page.wait_for_function("() => document.querySelector('.sensitivity-view')?.dataset.ready === '1'")
    assert page.locator("select.sens-x").input_value() == "n_minus_m"
    assert page.locator("select.sens-metric").input_value() == "final/success"

    # a group without runs: the server's 404 message on the page, not a blank chart
    page.goto(f"{live.url}/#/compare?group=ghost&sens=ghost")
    page.wait_for_function("() => document.querySelector('.sensitivity-view')?.dataset.ready === 'error'")
    assert "group 'ghost' has no runs" in page.locator(".sens-error").inner_text()
