"""The dashboard in headless Chromium against a real server, database and pipeline (issue 7's list).

Launch a tiny run from the form and watch it reach ``succeeded`` on the Runs page without a reload;
open it and see charts with points; compare two groups, sort, and download the server's CSV; submit
an invalid form and see the server's message under the field; cancel and delete from the table.
Screenshots of every page go to ``test-artifacts/web/``.
"""

from __future__ import annotations

import csv
import io
import time
from typing import Any

import pytest

from tests.web.conftest import TINY, shot

pytestmark = [pytest.mark.browser, pytest.mark.timeout(420)]

RUN_TIMEOUT_MS = 240_000


def post_run(live: Any, **over: Any) -> dict[str, Any]:
    body = {**TINY, **over}
    r = live.client.post("/api/runs", json=body)
    assert r.status_code == 201, r.text
    return r.json()


def wait_status(live: Any, run_id: int, statuses: set[str], timeout: float = 240) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    run: dict[str, Any] = {}
    while time.monotonic() < deadline:
        run = live.client.get(f"/api/runs/{run_id}").json()
        if run["status"] in statuses:
            return run
        time.sleep(0.3)
    raise AssertionError(f"run {run_id} never reached {statuses}: {str(run)[:1500]}")


def open_section(page: Any, name: str) -> None:
    details = page.locator(f'details[data-section="{name}"]')
    if details.get_attribute("open") is None:
        details.locator("summary").click()


def test_invalid_form_shows_the_servers_field_errors(live: Any, page: Any) -> None:
    before = live.client.get("/api/runs?limit=1").json()["count"]
    page.goto(f"{live.url}/#/launch")
    page.fill('[name="perception.n"]', "4")
    page.fill('[name="perception.m"]', "6")
    open_section(page, "a2c")
    page.fill('[name="a2c.gamma"]', "1.5")
    page.click('button[type="submit"]')
    m_err = page.locator('[data-path="perception.m"] .field-error')
    m_err.wait_for(state="visible")
    assert "m (6) must not exceed n (4)" in m_err.inner_text()
    gamma_err = page.locator('[data-path="a2c.gamma"] .field-error')
    assert "less than or equal to 1" in gamma_err.inner_text()
    assert page.get_attribute("#f-perception-m", "aria-invalid") == "true"
    # the keyboard lands on the first field the server refused, so it can be fixed at once
    focused = page.evaluate("document.activeElement && document.activeElement.name")
    assert focused in {"perception.m", "a2c.gamma"}
    shot(page, "launch-invalid")
    assert live.client.get("/api/runs?limit=1").json()["count"] == before, "an invalid config was stored"
    # fixing the fields clears the errors on the next submit
    page.fill('[name="perception.m"]', "4")
    page.fill('[name="a2c.gamma"]', "0.95")
    page.fill('[name="name"]', "")  # now only the name is wrong (min_length 1)
    page.click('button[type="submit"]')
    page.locator('[data-path="name"] .field-error').wait_for(state="visible")
    assert m_err.inner_text() == "" and gamma_err.inner_text() == ""


def test_launch_from_the_form_and_watch_it_succeed_live(live: Any, page: Any) -> None:
    page.goto(f"{live.url}/#/launch")
    page.wait_for_selector('[name="budget.iterations"]')
    shot(page, "launch")
    page.evaluate("window.__sameDocument = 42")
    page.fill('[name="name"]', "tiny-form")
    page.fill('[name="group"]', "form-group")
    for path, value in (
        ("budget.iterations", "2"),
        ("budget.imagined_per_iter", "16"),
        ("budget.updates_per_iter", "2"),
        ("budget.eval_episodes", "3"),
    ):
        page.fill(f'[name="{path}"]', value)
    open_section(page, "explore")
    page.fill('[name="explore.episodes"]', "2")
    open_section(page, "")
    page.fill('[name="threads"]', "1")
    page.click('button[type="submit"]')

    page.wait_for_url("**/#/runs*")
    row = page.locator("table.runs tr.run", has_text="tiny-form")
    row.wait_for()
    run_id = int(row.get_attribute("data-id"))
    run = live.client.get(f"/api/runs/{run_id}").json()
    assert run["config"]["budget"]["iterations"] == 2 and run["config"]["explore"]["episodes"] == 2
    assert run["group"] == "form-group" and run["config"]["threads"] == 1

    # live: the row moves through running to succeeded with no reload of the page
    page.wait_for_selector(
        f'tr[data-id="{run_id}"][data-status="running"], tr[data-id="{run_id}"][data-status="succeeded"]',
        timeout=RUN_TIMEOUT_MS,
    )
    shot(page, "runs-running")
    page.wait_for_selector(f'tr[data-id="{run_id}"][data-status="succeeded"]', timeout=RUN_TIMEOUT_MS)
    assert page.evaluate("window.__sameDocument") == 42, "the page was reloaded"
    row = page.locator(f'tr[data-id="{run_id}"]')
    cells = row.locator("td")
    final_len = cells.nth(11).inner_text()
    assert final_len not in ("", "–"), f"no final average episode length in the row: {row.inner_text()}"
    assert 1 <= float(final_len) <= 50
    assert cells.nth(12).inner_text().endswith("%")
    shot(page, "runs")

    # open it: charts with points, the final figures, episodes and the config
    row.locator("td.name a").click()
    page.wait_for_url(f"**/#/runs/{run_id}")
    page.wait_for_selector("figure.chart canvas")
    page.wait_for_function("() => Number(document.querySelector('#app > .page-host').dataset.points || 0) > 0")
    keys = live.client.get(f"/api/runs/{run_id}/metric-keys").json()
    wanted = {k for k in keys if not k.startswith("final/")}
    page.wait_for_function(f"() => document.querySelectorAll('figure.chart[data-key]').length >= {len(wanted)}")
    charted = page.eval_on_selector_all("figure.chart[data-key]", "els => els.map(e => e.dataset.key)")
    assert set(charted) == wanted, (charted, keys)
    assert page.locator(".finals table").inner_text().count("final/") >= 2
    assert page.locator(".run-title .badge").inner_text() == "succeeded"
    assert '"iterations": 2' in page.locator("pre.config").text_content()
    page.locator(".episodes table tbody tr").first.wait_for()
    # this server runs without the viewer (APRIL_VIEWER=false): the viewer section says why
    note = page.locator("#viewer .viewer-unavailable")
    note.wait_for()
    assert "unavailable" in note.inner_text() and "APRIL_VIEWER=false" in note.inner_text()
    assert page.locator("#viewer iframe").count() == 0
    assert page.locator(".episodes button[data-view-episode]").first.is_disabled()
    # smoothing and the wall-time axis redraw every chart
    page.select_option("select.xaxis", "wall")
    page.wait_for_function(f"() => document.querySelectorAll('figure.chart[data-key]').length === {len(charted)}")
    page.wait_for_function("() => Number(document.querySelector('#app > .page-host').dataset.points || 0) > 0")
    shot(page, "run")


def test_compare_two_groups_sort_and_download_the_csv(live: Any, page: Any) -> None:
    a = post_run(live, name="cmp-a", group="cmp-a", seed=1)
    b = post_run(live, name="cmp-b", group="cmp-b", seed=2, input="perceived",
                 perception={"n": 6, "m": 6, "omega": 0.5, "epochs": 2})  # fmt: skip
    for r in (a, b):
        done = wait_status(live, r["id"], {"succeeded", "failed", "cancelled"})
        assert done["status"] == "succeeded", done.get("error")

    # Runs page: filter one group, then select both runs to compare
    page.goto(f"{live.url}/#/runs?group=cmp-a")
    page.wait_for_selector(f'tr[data-id="{a["id"]}"]')
    assert page.locator("table.runs tr.run").count() == 1
    # any config field, by dotted path (the server's `param` filter), typed into the filter bar
    page.goto(f"{live.url}/#/runs")
    page.fill('input[name="param"]', "perception.omega=0.5")
    page.wait_for_function(
        f"() => {{ const r = document.querySelectorAll('table.runs tr.run');"
        f" return r.length >= 1 && [...r].every(x => x.dataset.id !== '{a['id']}'); }}"
    )
    assert page.locator(f'tr[data-id="{b["id"]}"]').count() == 1
    page.goto(f"{live.url}/#/runs")
    for r in (a, b):
        page.check(f'tr[data-id="{r["id"]}"] input[type="checkbox"]')
    page.click("button.compare-btn")
    page.wait_for_url("**/#/compare?ids=*")
    page.wait_for_selector("table.compare tbody tr[data-row]")
    assert page.locator("table.compare tbody tr[data-row]").count() == 2

    # Compare page over the two groups
    page.goto(f"{live.url}/#/compare?group=cmp-a,cmp-b")
    rows = page.locator("table.compare tbody tr[data-row]")
    rows.first.wait_for()
    assert rows.count() == 2
    text = page.locator("table.compare").inner_text()
    assert "cmp-a" in text and "cmp-b" in text
    assert "17.06" in text  # the paper's figure beside reach / perceived n=6 m=6 ω=0.5
    assert "1 seed: no spread" in text and "± 0" not in text  # one run per row: no spread, never ± 0
    # sort by the ratio column, both ways
    header = page.locator('th[data-sort="ratio"] button')
    header.click()
    assert page.get_attribute('th[data-sort="ratio"]', "aria-sort") == "ascending"
    header.click()
    assert page.get_attribute('th[data-sort="ratio"]', "aria-sort") == "descending"
    # overlaid learning curves of both rows (mean ± std band)
    page.wait_for_selector(".curve-chart figure.chart canvas")
    page.wait_for_function("() => Number(document.querySelector('#app > .page-host').dataset.curvePoints || 0) > 0")
    shot(page, "compare")

    # the groups picker lists both groups from GET /api/groups
    picker = page.locator(".group-list").inner_text()
    assert "cmp-a" in picker and "cmp-b" in picker

    # the server's one CSV for both groups: a row per group, with a group column
    with page.expect_download() as dl:
        page.click('a.csv:has-text("compare-cmp-a+cmp-b.csv")')  # the name it is saved under (issue 36)
    assert dl.value.suggested_filename == "compare-cmp-a+cmp-b.csv"
    content = open(dl.value.path(), encoding="utf-8").read()
    table = list(csv.DictReader(io.StringIO(content)))
    assert [(t["group"], t["run_ids"], t["env"]) for t in table] == [
        ("cmp-a", str(a["id"]), "reach"),
        ("cmp-b", str(b["id"]), "reach"),
    ], content
    assert all(1 <= float(t["final/avg_len_mean"]) <= 50 for t in table)

    # the perceived run's page shows its reconstructions grid (input | reconstruction)
    page.goto(f"{live.url}/#/runs/{b['id']}")
    img = page.locator('.recon img[alt="reconstructions.png"]')
    img.wait_for()
    page.wait_for_function(
        "() => { const i = document.querySelector('.recon img'); return i && i.complete && i.naturalWidth > 0; }"
    )
    shot(page, "run-perceived")


def test_cancel_and_delete_from_the_table(live: Any, page: Any) -> None:
    big = post_run(live, name="to-cancel", budget={"iterations": 500})
    page.goto(f"{live.url}/#/runs")
    row = page.locator(f'tr[data-id="{big["id"]}"][data-status="running"]')
    row.wait_for(timeout=60_000)
    row.locator('button[data-act="cancel"]').click()
    page.locator("dialog.confirm button[value=ok]").click()  # stopping a running run asks first
    page.wait_for_selector(f'tr[data-id="{big["id"]}"][data-status="cancelled"]', timeout=60_000)
    # a refused action shows its error in that run's row: deleting is fine, retrying a cancelled
    # run too; so ask to delete, decline, then confirm
    page.locator(f'tr[data-id="{big["id"]}"] button[data-act="delete"]').click()
    page.locator("dialog.confirm button[value=cancel]").click()
    assert page.locator(f'tr[data-id="{big["id"]}"]').count() == 1
    page.locator(f'tr[data-id="{big["id"]}"] button[data-act="delete"]').click()
    shot(page, "runs-confirm-delete")
    page.locator("dialog.confirm button[value=ok]").click()
    page.wait_for_selector(f'tr[data-id="{big["id"]}"]', state="detached")
    assert live.client.get(f"/api/runs/{big['id']}").status_code == 404


def test_a_run_page_open_while_its_run_is_deleted_elsewhere_says_so(live: Any, page: Any) -> None:
    run = post_run(live, name="deleted-elsewhere")
    live.client.post(f"/api/runs/{run['id']}/cancel")
    wait_status(live, run["id"], {"cancelled"}, timeout=60)
    page.goto(f"{live.url}/#/runs/{run['id']}")
    page.wait_for_selector('.run-actions button[data-act="delete"]', timeout=30_000)
    page.wait_for_selector(".conn.ok", timeout=30_000)  # its stream is open
    assert live.client.delete(f"/api/runs/{run['id']}").status_code == 204  # another client deletes it
    status = page.locator(".run-status .error", has_text=f"Run {run['id']} was deleted")
    status.wait_for(timeout=30_000)  # in place of the run's own status ("cancelled by request")
    assert "gone" in status.inner_text()
    assert page.locator(".run-actions button").count() == 0  # nothing left to act on
    shot(page, "run-deleted-elsewhere")


def test_narrow_window_and_keyboard(live: Any, browser: Any) -> None:
    run = post_run(live, name="narrow-window-run")  # a row for the Runs page (cancelled at once)
    live.client.post(f"/api/runs/{run['id']}/cancel")
    ctx = browser.new_context(viewport={"width": 420, "height": 800})
    try:  # closed however the test ends
        page = ctx.new_page()
        page.goto(f"{live.url}/#/launch")
        page.wait_for_selector('[name="perception.omega"]')
        # nothing wider than the window but the tables' own scroll boxes
        overflow = page.evaluate("document.documentElement.scrollWidth - window.innerWidth")
        assert overflow <= 1, f"the launch page is {overflow}px wider than a 420px window"
        # every form control has a label the browser associates with it
        unlabelled = page.evaluate(
            "[...document.querySelectorAll('form.launch input, form.launch select')]"
            ".filter(e => e.type !== 'radio' && !(e.labels && e.labels.length)).map(e => e.name)"
        )
        assert unlabelled == []
        # the form is usable from the keyboard: Tab reaches the ω field, typing sets it
        page.focus('[name="perception.m"]')
        page.keyboard.press("Tab")
        assert page.evaluate("document.activeElement.name") == "perception.omega"
        page.keyboard.type("0.5")
        shot(page, "launch-narrow")
        wait_status(live, run["id"], {"cancelled"}, timeout=60)
        page.goto(f"{live.url}/#/runs")
        page.wait_for_selector(f'tr.run[data-id="{run["id"]}"][data-status="cancelled"]')
        # on a phone the status and progress of every run stay in view (config columns give way)
        prog = page.locator(f'tr.run[data-id="{run["id"]}"] td.prog')
        box = None
        for _ in range(20):  # a live redraw may replace the row between two looks
            prog.wait_for(state="visible")
            box = prog.bounding_box()
            if box is not None:
                break
            time.sleep(0.1)
        assert box is not None and box["x"] + box["width"] <= 420, box
        shot(page, "runs-narrow")
    finally:
        ctx.close()


def cancel_all(live: Any, group: str) -> None:
    runs = live.client.get("/api/runs", params={"group": group, "limit": 1000}).json()["data"]
    for r in runs:
        if r["status"] in ("queued", "running"):
            live.client.post(f"/api/runs/{r['id']}/cancel")
    for r in runs:
        wait_status(live, r["id"], {"cancelled", "failed", "succeeded"}, timeout=60)


def test_presets_sweep_and_reproduce_buttons(live: Any, page: Any) -> None:
    page.goto(f"{live.url}/#/launch")
    page.wait_for_selector("select.preset option[value='table3-row9']", state="attached")
    # a paper row fills the form from the server's preset
    page.select_option("select.preset", "table3-row9")
    assert page.input_value('[name="env.name"]') == "reach_obstacle"
    assert page.input_value('[name="perception.n"]') == "8"
    assert page.input_value('[name="perception.m"]') == "6"
    assert page.input_value('[name="input"]') == "perceived"
    assert page.locator('.field.changed[data-path="perception.n"]').count() == 1
    page.click("button.reset")
    assert page.input_value('[name="perception.n"]') == "6"

    # sweep mode: ω × seeds → one group of runs
    page.check('input[name="__mode"][value="sweep"]')
    page.fill('[name="group"]', "ui-sweep")
    page.select_option('[name="input"]', "perceived")
    # (ω = 0 needs simulator episodes: refused at submit, tests/web/test_newcomer.py)
    page.fill('[name="__grid.perception.omega"]', "0.5, 1")
    page.fill('[name="__grid.seed"]', "0-1")
    assert page.locator(".sweep-count").inner_text() == "4 runs in the group"
    page.fill('[name="budget.iterations"]', "1")
    page.click('button[type="submit"]')
    dialog = page.locator("dialog.confirm")  # a sweep asks first, with its count (issue 36)
    dialog.wait_for()
    assert "Queue 4 runs" in dialog.inner_text()
    dialog.locator('button[value="ok"]').click()
    page.wait_for_url("**/#/runs?group=ui-sweep*")
    page.wait_for_function("() => document.querySelectorAll('table.runs tr.run').length === 4")
    runs = live.client.get("/api/runs", params={"group": "ui-sweep"}).json()["data"]
    assert sorted((r["omega"], r["seed"]) for r in runs) == [(0.5, 0), (0.5, 1), (1, 0), (1, 1)]
    cancel_all(live, "ui-sweep")

    # a sweep axis that does not parse is refused in place, before anything is sent
    page.goto(f"{live.url}/#/launch")
    page.check('input[name="__mode"][value="sweep"]')
    page.fill('[name="__grid.perception.m"]', "2, x")
    page.click('button[type="submit"]')
    assert "'x' is not a whole number" in page.locator("#ge-perception-m").inner_text()

    # "Reproduce Table 2" asks first, with the run count, then queues each row for each seed (group table2)
    page.fill(".repro-seeds", "0-1")
    page.click('button[data-table="table2"]')
    dialog = page.locator("dialog.confirm")
    assert "Queue 8 runs (4 rows × 2 seeds) of Table 2?" in dialog.inner_text()
    dialog.locator('button[value="cancel"]').click()  # nothing is queued
    assert live.client.get("/api/runs", params={"group": "table2"}).json()["count"] == 0
    page.click('button[data-table="table2"]')
    page.locator('dialog.confirm button[value="ok"]').click()
    page.wait_for_url("**/#/runs?group=table2*")
    page.wait_for_function("() => document.querySelectorAll('table.runs tr.run').length === 8")
    shot(page, "runs-table2")
    # one click cancels the whole group, the queued runs and the running one alike
    page.click("button.cancel-group")
    page.locator('dialog.confirm button[value="ok"]').click()
    for r in live.client.get("/api/runs", params={"group": "table2", "limit": 100}).json()["data"]:
        wait_status(live, r["id"], {"cancelled", "failed", "succeeded"}, timeout=60)
    statuses = [r["status"] for r in live.client.get("/api/runs", params={"group": "table2"}).json()["data"]]
    assert statuses.count("cancelled") >= 7 and "queued" not in statuses and "running" not in statuses
    page.wait_for_function("() => document.querySelector('button.cancel-group').hidden")
    # every run of this module, as the README's screenshot shows them
    page.goto(f"{live.url}/#/runs")
    page.wait_for_selector("table.runs tr.run")
    shot(page, "runs-all")


def test_leaving_a_page_while_its_replies_and_refreshes_are_in_flight(live: Any, page: Any) -> None:
    """A reply or throttled refresh that lands after its page was left writes nowhere.

    The Runs page re-reads its list at most once a second: two new runs within that second leave one
    re-read pending, and the page is left before it fires. The Run page asks for its run, metrics,
    episodes, artifacts, log and viewer on mounting, and is left before any reply. Either used to
    throw ``Cannot set properties of null`` into the next page (a CI run failed on it)."""
    page.goto(f"{live.url}/#/runs")
    page.wait_for_function("() => document.querySelector('.runs-page .count')?.textContent !== ''")  # listed
    ids = [post_run(live, name=f"in-flight-{i}", group="in-flight", budget={"iterations": 500})["id"] for i in range(2)]
    page.wait_for_selector(f'tr[data-id="{ids[1]}"]')  # the first re-read landed; the second waits
    page.evaluate("location.hash = '#/launch'")
    page.wait_for_selector("form.launch")
    page.evaluate(
        "async (id) => { location.hash = `#/runs/${id}`;"
        " await new Promise((r) => setTimeout(r, 0)); location.hash = '#/launch'; }",
        ids[0],
    )
    page.wait_for_timeout(2_500)  # past the Runs page's one-second re-read and every reply
    assert page.locator("form.launch").count() == 1
    assert not page.page_errors, page.page_errors
    cancel_all(live, "in-flight")
