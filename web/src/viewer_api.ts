/**
 * The embedded 3-D viewer's control calls (server/api/routes/viewer.py): name an iframe's viewer tab,
 * and switch that open tab to another episode without reloading it.
 */

import { post } from "./api";
import type { components } from "./api_types";

/** What POST /api/viewer/show answers: `shown` (the open tab switched) or `pending` (it opens there);
 * generated from the server's schema (`ViewerShown`, server/api/routes/viewer.py). */
export type ViewerShown = components["schemas"]["ViewerShown"];

/** A fresh tab name for one embedded viewer (16 hex digits; `crypto.randomUUID` needs a secure context). */
export function newViewerTab(): string {
  const bytes = new Uint8Array(8);
  crypto.getRandomValues(bytes);
  return Array.from(bytes, (b) => b.toString(16).padStart(2, "0")).join("");
}

/** The viewer URL for an iframe: this run (and episode) in the tab named `tab`. */
export function viewerSrc(base: string, tab: string, run: number, episode?: number): string {
  return `${base}/?run=${run}` + (episode === undefined ? "" : `&episode=${episode}`) + `&tab=${tab}`;
}

/** Ask the open viewer tab `tab` to show `run`'s `episode` in place. */
export function showInViewer(tab: string, run: number, episode?: number): Promise<ViewerShown> {
  return post<ViewerShown>("/api/viewer/show", { tab, run, episode: episode ?? null });
}
