/**
 * The dashboard's entry: a hash router over four pages (Runs, Launch, Run, Compare) and a not-found view. Each page
 * module mounts into a fresh element in <main> and returns a cleanup that closes its streams and
 * charts.
 */

import "./style.css";
import { mountCompare } from "./pages/compare";
import { mountLaunch } from "./pages/launch";
import { mountNotFound } from "./pages/notfound";
import { mountRun } from "./pages/run";
import { mountRuns } from "./pages/runs";
import { type Cleanup, parseHash } from "./router";

let cleanup: Cleanup | null = null;

function render(): void {
  const app = document.getElementById("app") as HTMLElement;
  const route = parseHash(location.hash, location.pathname);
  cleanup?.();
  // Each page mounts into an element of its own. A reply or throttled refresh that lands after the
  // page was left (its cleanup closes streams and timers, not fetches in flight) then writes into
  // the detached old element: never into the page now shown, and never a lookup that finds null.
  const host = document.createElement("div");
  host.className = "page-host"; // where a page keeps its data-* marks (tests and `april bench web` read them)
  app.replaceChildren(host);
  for (const a of document.querySelectorAll<HTMLAnchorElement>("[data-nav]")) {
    const on = a.dataset.nav === route.page || (a.dataset.nav === "runs" && route.page === "run");
    if (on) a.setAttribute("aria-current", "page");
    else a.removeAttribute("aria-current");
  }
  const mount = { runs: mountRuns, launch: mountLaunch, run: mountRun, compare: mountCompare, notfound: mountNotFound }[route.page];
  cleanup = mount(host, route);
}

window.addEventListener("hashchange", render);
render();
