"""What a newcomer tripped on (issue 36), in headless Chromium against a real server and database.

A sweep with a point every run would refuse at start is refused at submit, named, with nothing
queued, and a valid one asks for confirmation with its count; "Cancel group" is not drawn when its
group has nothing to cancel; the empty state says what this machine's own quick runs took; a missing
run and an unknown route are one not-found view with a way back (no viewer of another run); the
Runs table keeps its actions in view at 1280 px and is cards with 44 px targets at 390 × 844; the
CSV link names the file it saves; axe-core finds no critical or serious violation on five pages.
"""

from __future__ import annotations

import time
from typing import Any

import pytest

from tests.web.conftest import TINY, WEB, shot

pytestmark = [pytest.mark.browser, pytest.mark.timeout(300)]

PHONE = {"width": 390, "height": 844}
AXE = WEB / "node_modules" / "axe-core" / "axe.min.js"


def _count(live: Any) -> int:
    return live.client.get("/api/runs?limit=1").json()["count"]


def _cancelled_run(live: Any, group: str) -> dict[str, Any]:
    """A run of ``group`` cancelled at once (the table and the Run page have a row, nothing trains long)."""
    r = live.client.post("/api/runs", json={**TINY, "name": f"{group} run", "group": group})
    assert r.status_code == 201, r.text
    run = r.json()
    assert live.client.post("/api/runs/cancel", json={"group": group}).status_code == 200
    deadline = time.monotonic() + 60
    while live.client.get(f"/api/runs/{run['id']}").json()["status"] not in {"cancelled", "succeeded", "failed"}:
        assert time.monotonic() < deadline, "the run never ended"
        time.sleep(0.2)
    return run


def _ready(page: Any) -> None:
    page.wait_for_selector('.page-host[data-ready="1"]')


def test_empty_state_says_this_machines_time_and_cancel_group_is_not_drawn(live: Any, page: Any) -> None:
    assert _count(live) == 0, "this test needs the module's fresh database"
    page.goto(f"{live.url}/#/runs")
    empty = page.locator(".empty-state")
    empty.wait_for(state="visible")
    page.wait_for_function("() => !document.querySelector('.quick-time').textContent.includes('timing')")
    text = empty.inner_text()
    assert "about a minute" not in text
    # what GET /api/estimate?preset=quick says on this server: no finished quick run yet
    assert live.client.get("/api/estimate?preset=quick").json()["seconds"] is None
    assert "no finished quick run yet" in text, text
    # drawn nowhere: not on the empty page ...
    assert not page.locator(".cancel-group").is_visible()
    # ... nor for a group whose runs are all cancelled (a fresh load with the group filter)
    _cancelled_run(live, "g36cancel")
    page.goto(f"{live.url}/#/runs?group=g36cancel")
    page.wait_for_selector('tr.run[data-status="cancelled"]')
    button = page.locator(".cancel-group")
    assert button.get_attribute("hidden") is not None
    assert not button.is_visible() and button.bounding_box() is None  # hidden, and not drawn either


def test_a_sweep_with_a_point_that_would_fail_at_start_is_refused_at_submit(live: Any, page: Any) -> None:
    before = _count(live)
    page.goto(f"{live.url}/#/launch")
    _ready(page)
    page.click("button.quick-run")
    page.check('input[name="__mode"][value="sweep"]')
    page.fill('[name="__grid.perception.omega"]', "0, 1")
    page.fill('[name="__grid.seed"]', "0-1")
    assert "4 runs in the group" in page.locator(".sweep-count").inner_text()
    dialogs: list[str] = []
    page.on("dialog", lambda d: dialogs.append(d.message))
    page.click('form.launch button[type="submit"]')
    errors = page.locator(".sweep-errors")
    errors.wait_for(state="visible")
    text = errors.inner_text()
    # the field and the point are named; nothing was queued and no confirmation was asked
    assert "Nothing was queued" in text and "budget.sim_per_iter" in text, text
    assert "omega=0" in text and "sweep point 1 of 4" in text, text
    assert "omega=1" not in text  # the good points are not blamed
    field = page.locator('[data-path="budget.sim_per_iter"] .field-error')
    assert "budget.sim_per_iter" in field.inner_text() and field.is_visible()
    assert page.locator("dialog.confirm").count() == 0 and not dialogs
    assert _count(live) == before
    shot(page, "sweep-refused")
    # a valid sweep asks first, with its count; cancelling queues nothing
    page.fill('[name="__grid.perception.omega"]', "0.5, 1")
    page.click('form.launch button[type="submit"]')
    dlg = page.locator("dialog.confirm")
    dlg.wait_for(state="visible")
    assert "Queue 4 runs (2 ω values × 2 seeds)" in dlg.inner_text(), dlg.inner_text()
    assert page.locator(".sweep-errors").inner_text() == ""
    dlg.locator('button[value="cancel"]').click()
    dlg.wait_for(state="detached")
    assert _count(live) == before


def test_a_missing_run_is_one_not_found_page_without_a_viewer(live: Any, page: Any) -> None:
    requests: list[str] = []
    page.on("request", lambda r: requests.append(r.url))
    page.goto(f"{live.url}/#/runs/99999")
    page.locator("h1", has_text="Not found").wait_for()
    body = page.locator("main").inner_text()
    assert body.count("99999") == 1 and "There is no run 99999" in body, body
    assert page.locator("iframe").count() == 0
    assert page.locator("#viewer").count() == 0
    page.wait_for_timeout(1500)  # no stream to a missing run, so nothing says "disconnected"
    assert "disconnected" not in page.locator("#conn").inner_text()
    asked = [u for u in requests if "/api/" in u]
    assert asked == [f"{live.url}/api/runs/99999"], asked  # the run only: no sections, stream nor viewer
    page.get_by_role("link", name="Back to the runs").click()
    page.wait_for_selector(".runs-page")


@pytest.mark.parametrize("where", ["/#/nonexistent", "/nonexistent/page"])
def test_an_unknown_route_is_not_found_with_a_way_back(live: Any, page: Any, where: str) -> None:
    page.goto(f"{live.url}{where}")
    page.locator("h1", has_text="Not found").wait_for()
    what = where.removeprefix("/") if where.startswith("/#") else where
    assert what in page.locator(".not-found-what").inner_text()
    assert page.locator(".runs-page").count() == 0
    page.get_by_role("link", name="Back to the runs").click()
    page.wait_for_selector(".runs-page")
    assert page.evaluate("location.pathname") == "/"


def _within(inner: dict[str, float] | None, outer: dict[str, float] | None) -> bool:
    assert inner is not None and outer is not None
    return (
        inner["x"] >= outer["x"] - 0.5
        and inner["x"] + inner["width"] <= outer["x"] + outer["width"] + 0.5
        and inner["width"] > 0
    )


def test_the_runs_table_keeps_its_actions_in_view(live: Any, browser: Any, page: Any) -> None:
    run = _cancelled_run(live, "g36layout")
    page.goto(f"{live.url}/#/runs")
    row = page.locator(f'tr.run[data-id="{run["id"]}"]')
    row.wait_for()
    wrap = page.locator(".table-wrap").bounding_box()
    for sel in ("td.actions", "td.name", "td.prog"):
        assert _within(row.locator(sel).bounding_box(), wrap), sel
    assert _within(row.locator('button[data-act="delete"]').bounding_box(), wrap)
    # a phone: name, status, progress and actions on screen, every control ≥ 44 px
    ctx = browser.new_context(viewport=PHONE)
    try:
        phone = ctx.new_page()
        phone.goto(f"{live.url}/#/runs")
        prow = phone.locator(f'tr.run[data-id="{run["id"]}"]')
        prow.wait_for()
        screen = {"x": 0, "y": 0, "width": PHONE["width"], "height": PHONE["height"]}
        for sel in ("td.name", "td.status", "td.prog", "td.actions"):
            assert _within(prow.locator(sel).bounding_box(), screen), sel
        small = phone.evaluate(
            """() => [...document.querySelectorAll('button, a.button, nav a, .brand, select, input, td.name a')]
                 .filter((e) => e.offsetParent !== null)
                 .map((e) => [e.outerHTML.slice(0, 80), e.getBoundingClientRect()])
                 .filter(([, b]) => b.height < 44 || b.width < 44)
                 .map(([h, b]) => `${h} ${Math.round(b.width)}×${Math.round(b.height)}`)"""
        )
        assert not small, small
        shot(phone, "runs-phone")
    finally:
        ctx.close()


def test_the_csv_link_names_the_file_it_saves(live: Any, page: Any) -> None:
    page.goto(f"{live.url}/#/compare?group=g36layout")
    link = page.locator("a.csv")
    link.wait_for()
    with page.expect_download() as got:
        link.click()
    saved = got.value.suggested_filename
    assert saved == "compare-g36layout.csv"
    assert saved in link.inner_text() and link.get_attribute("download") == saved


@pytest.mark.parametrize("viewport", [{"width": 1280, "height": 800}, PHONE], ids=["1280", "390"])
def test_axe_finds_no_critical_or_serious_violation(live: Any, browser: Any, viewport: dict[str, int]) -> None:
    assert AXE.is_file(), "axe-core is a dev dependency of web/ (npm ci installs it)"
    run = _cancelled_run(live, f"g36axe{viewport['width']}")
    pages = {
        "runs": "/#/runs",
        "launch": "/#/launch",
        "run": f"/#/runs/{run['id']}",
        "compare": f"/#/compare?group=g36axe{viewport['width']}",
        "not-found": "/#/nonexistent",
    }
    ctx = browser.new_context(viewport=viewport, bypass_csp=True)  # axe is injected as a script of the test's
    found: dict[str, list[str]] = {}
    try:
        pg = ctx.new_page()
        for name, where in pages.items():
            pg.goto(f"{live.url}{where}")
            pg.wait_for_selector(".page-host > *")
            pg.wait_for_load_state("networkidle")
            pg.add_script_tag(path=str(AXE))
            result = pg.evaluate(
                "async () => (await axe.run(document, {resultTypes: ['violations']})).violations"
                ".filter((v) => v.impact === 'critical' || v.impact === 'serious')"
                ".map((v) => `${v.id} (${v.impact}): ${v.nodes.slice(0, 3).map((n) => n.target.join(' ')).join(' | ')}`)"
            )
            if result:
                found[name] = result
    finally:
        ctx.close()
    assert not found, found
