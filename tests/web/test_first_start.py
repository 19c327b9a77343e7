"""First start and honest progress in Chromium (issues 20 and 22): an empty database says how to start;
"Quick run" fills the Launch form with the quick recipe and shows the time estimate; a real small
quick run's bar only moves forward (on the page and in the stored events) and ends "done"; then the
estimate for the same kind is the run just made.

The module has its own server (the ``live`` fixture is per module), so its database starts empty.
"""

from __future__ import annotations

import json
import sqlite3
from typing import Any

import pytest

from tests.web.conftest import shot

pytestmark = [pytest.mark.browser, pytest.mark.timeout(420)]

# the quick recipe cut to seconds: the whole pipeline with an auto-encoder, a GP and the loop
TINY_QUICK = {
    "budget.iterations": "3",
    "budget.imagined_per_iter": "16",
    "budget.updates_per_iter": "2",
    "budget.eval_episodes": "3",
    "explore.episodes": "2",
    "explore.perception_episodes": "1",
    "perception.epochs": "2",
    "threads": "1",
}
SECTIONS = {"budget": "budget", "explore": "explore", "perception": "perception", "threads": ""}

# every progress bar's state each time the table changes: {run id: [[valuenow, label], ...]}
RECORD_PROGRESS = """() => {
  window.__progress = {};
  const take = () => {
    for (const tr of document.querySelectorAll("table.runs tr.run")) {
      const bar = tr.querySelector(".progress");
      if (!bar) continue;
      const seen = (window.__progress[tr.dataset.id] ??= []);
      const now = [Number(bar.getAttribute("aria-valuenow")), bar.textContent];
      const last = seen[seen.length - 1];
      if (!last || last[0] !== now[0] || last[1] !== now[1]) seen.push(now);
    }
  };
  new MutationObserver(take).observe(document.body, { subtree: true, childList: true, attributes: true });
  take();
}"""


def fill_tiny(page: Any) -> None:
    for path, value in TINY_QUICK.items():
        section = SECTIONS[path.split(".")[0]]
        details = page.locator(f'details[data-section="{section}"]')
        if details.get_attribute("open") is None:
            details.locator("summary").click()
        page.fill(f'[name="{path}"]', value)


def quick_config(live: Any) -> dict[str, Any]:
    """The quick recipe as the server lays it under the defaults (GET /api/presets)."""
    return next(p for p in live.client.get("/api/presets").json() if p["id"] == "quick")["config"]


def test_an_empty_database_shows_how_to_start(live: Any, page: Any) -> None:
    assert live.client.get("/api/runs?limit=1").json()["count"] == 0
    quick = quick_config(live)
    page.goto(f"{live.url}/#/runs")
    hint = page.locator(".empty-state")
    hint.wait_for(state="visible")
    assert "No runs yet" in hint.inner_text()
    assert not page.locator(".table-wrap").is_visible(), "an empty table beside the hint"
    shot(page, "runs-empty")
    # a filter that matches nothing is not an empty database: the table stays, no hint
    page.goto(f"{live.url}/#/runs?status=failed")
    page.wait_for_selector("table.runs")
    page.wait_for_timeout(300)
    assert not hint.is_visible()

    page.goto(f"{live.url}/#/runs")
    page.click(".empty-state >> text=Reproduce Table 2")
    page.wait_for_url("**/#/launch?reproduce=table2")
    page.wait_for_function("() => document.activeElement && document.activeElement.dataset.table === 'table2'")
    assert page.locator('button[data-table="table2"]').is_visible()

    page.goto(f"{live.url}/#/runs")
    page.click(".empty-state >> text=Quick run")
    page.wait_for_url("**/#/launch?preset=quick")
    page.wait_for_function("n => document.querySelector('[name=\"budget.iterations\"]')?.value === n",
                           arg=str(quick["budget"]["iterations"]))
    assert page.input_value('[name="input"]') == "perceived"
    assert page.input_value('[name="name"]') == "quick"
    assert live.client.get("/api/runs?limit=1").json()["count"] == 0, "a link queued a run"


def test_quick_run_fills_the_form_shows_an_estimate_and_its_progress_only_moves_forward(
    live: Any, page: Any
) -> None:
    quick = quick_config(live)
    page.goto(f"{live.url}/#/launch")
    page.wait_for_selector('[name="budget.iterations"]')
    assert page.input_value('[name="input"]') == "gt"
    assert quick["budget"]["iterations"] != live.client.get("/api/config/defaults").json()["budget"]["iterations"]
    page.click("button.quick-run")
    assert page.input_value('[name="input"]') == "perceived"
    assert page.input_value('[name="budget.iterations"]') == str(quick["budget"]["iterations"])
    assert page.input_value('[name="perception.epochs"]') == str(quick["perception"]["epochs"])
    assert page.input_value('[name="explore.perception_episodes"]') == str(quick["explore"]["perception_episodes"])
    assert page.input_value("select.preset") == "quick"
    estimate = page.locator(".estimate-text")
    page.wait_for_function("() => document.querySelector('.estimate')?.dataset.state === 'none'")
    assert estimate.inner_text() == "– (no earlier run of this kind)"
    shot(page, "launch-quick")

    fill_tiny(page)
    page.fill('[name="name"]', "tiny-quick")
    # the estimate follows the form: an invalid field says so, a fixed one asks again
    page.fill('[name="perception.m"]', "9")
    page.wait_for_function("() => document.querySelector('.estimate')?.dataset.state === 'error'")
    assert "not valid" in estimate.inner_text()
    page.fill('[name="perception.m"]', "6")
    page.wait_for_function("() => document.querySelector('.estimate')?.dataset.state === 'none'")
    page.click('button[type="submit"]')

    page.wait_for_url("**/#/runs*")
    page.evaluate(RECORD_PROGRESS)
    row = page.locator("table.runs tr.run", has_text="tiny-quick")
    row.wait_for()
    run_id = int(row.get_attribute("data-id"))
    page.wait_for_selector(f'tr[data-id="{run_id}"][data-status="succeeded"], tr[data-id="{run_id}"][data-status="failed"]',
                           timeout=300_000)  # fmt: skip
    run = live.client.get(f"/api/runs/{run_id}").json()
    assert run["status"] == "succeeded", run["error"]
    cfg = run["config"]
    assert cfg["input"] == "perceived" and cfg["budget"]["iterations"] == 3 and cfg["perception"]["epochs"] == 2

    # on the page: the bar never went back and ends "done"
    seen = page.evaluate(f"window.__progress[{run_id}]")
    values = [v for v, _ in seen]
    assert values == sorted(values), seen
    assert seen[-1] == [100, "done"]
    assert any(label.endswith(" left") for _, label in seen), f"no time left shown: {seen}"
    assert not any("100%" in label for _, label in seen), seen
    shot(page, "runs-quick-done")

    # in the database: every stored progress event of the run, forward only, ending "done"
    db = sqlite3.connect(live.db_url.removeprefix("sqlite:///"))
    try:
        rows = db.execute("SELECT data FROM event WHERE run_id = ? AND kind = 'progress' ORDER BY id", (run_id,))
        stored = [(d["phase"], d["fraction"]) for d in (json.loads(r[0]) for r in rows)]
    finally:
        db.close()
    fractions = [f for _, f in stored]
    assert fractions == sorted(fractions), stored
    assert stored[-1] == ("done", 1.0)
    assert {"explore", "fit_perception", "evaluate"} <= {p for p, _ in stored}
    fit = [f for p, f in stored if p == "fit_perception"]
    assert max(fit) <= 0.62 + 1e-6, "the auto-encoder's epochs took more than its share of the bar"

    # the run page reads "done" too
    page.goto(f"{live.url}/#/runs/{run_id}")
    page.wait_for_selector(".run-progress .progress")
    assert page.locator(".run-progress .progress span").inner_text() == "done"

    # the same kind again (another seed and name): the estimate is that run
    page.goto(f"{live.url}/#/launch")
    page.wait_for_selector('[name="budget.iterations"]')
    page.click("button.quick-run")
    fill_tiny(page)
    page.fill('[name="seed"]', "5")
    page.wait_for_function("() => document.querySelector('.estimate')?.dataset.state === 'same'")
    text = estimate.inner_text()
    assert text.startswith("about ") and text.endswith("(1 earlier run of this kind)"), text
    assert "explore" in page.locator(".estimate-phases").inner_text()
    shot(page, "launch-estimate")
