/**
 * The not-found page: an unknown route (`#/nonexistent`, `/nonexistent/page`) or a run that does not
 * exist (`#/runs/99999`). One message saying what was not found, and the ways back.
 */

import { esc } from "../dom";
import type { Route } from "../router";

/** Draw the not-found view into `root`: `what` names the missing thing ("run 99999", "the page #/x"). */
export function showNotFound(root: HTMLElement, what: string, why: string): void {
  document.title = "Not found · APRiL Lab";
  root.innerHTML = `
    <section class="page not-found" aria-labelledby="h-not-found">
      <h1 id="h-not-found">Not found</h1>
      <p class="not-found-what">There is no ${esc(what)}. ${esc(why)}</p>
      <p class="not-found-links">
        <a class="button primary" href="/#/runs">Back to the runs</a>
        <a class="button" href="/#/launch">Launch a run</a>
        <a class="button" href="/#/compare">Compare</a>
      </p>
    </section>`;
  root.dataset.notFound = what;
}

export function mountNotFound(root: HTMLElement, route: Route): () => void {
  showNotFound(root, `page ${route.asked ?? ""}`.trim(), "The address may be mistyped, or the link is from another version.");
  return () => {};
}
