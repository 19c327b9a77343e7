/**
 * The dashboard's entry: a hash router over four pages (Runs, Launch, Run, Compare). Each page
 * module mounts into <main> and returns a cleanup that closes its streams and charts.
 */

import "./style.css";
import { mountCompare } from "./pages/compare";
import { mountLaunch } from "./pages/launch";
import { mountRun } from "./pages/run";
import { mountRuns } from "./pages/runs";
import { type Cleanup, parseHash } from "./router";

let cleanup: Cleanup | null = null;

function render(): void {
  const app = document.getElementById("app") as HTMLElement;
  const route = parseHash(location.hash);
  cleanup?.();
  app.replaceChildren();
  for (const a of document.querySelectorAll<HTMLAnchorElement>("[data-nav]")) {
    const on = a.dataset.nav === route.page || (a.dataset.nav === "runs" && route.page === "run");
    if (on) a.setAttribute("aria-current", "page");
    else a.removeAttribute("aria-current");
  }
  const mount = { runs: mountRuns, launch: mountLaunch, run: mountRun, compare: mountCompare }[route.page];
  cleanup = mount(app, route);
}

window.addEventListener("hashchange", render);
render();
