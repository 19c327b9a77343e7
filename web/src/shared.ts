/** Shared page pieces: the cached config schema, status badges, progress bars, the confirm dialog. */

import { get } from "./api";
import { esc } from "./dom";
import { type Estimate, fmtDuration, progressLabel } from "./format";
import type { JsonSchema } from "./schema";
import type { Run } from "./types";

let schemaPromise: Promise<JsonSchema> | null = null;

/** GET /api/config/schema once per page load (the RunConfig JSON schema). */
export function configSchema(): Promise<JsonSchema> {
  schemaPromise ??= get<JsonSchema>("/api/config/schema").catch((e) => {
    schemaPromise = null;
    throw e;
  });
  return schemaPromise;
}

/** Enum values of a $defs entry or property path in the schema, e.g. enumOf(s, "EnvName"). */
export function enumOf(schema: JsonSchema, defName: string): string[] {
  return (schema.$defs?.[defName]?.enum ?? []).map(String);
}

export function statusBadge(status: string): string {
  return `<span class="badge s-${esc(status)}">${esc(status)}</span>`;
}

/** The run's bar: forward-only fraction from the core; "done" once succeeded, the time left while running. */
export function progressBar(
  r: Pick<Run, "progress" | "phase" | "status" | "message"> & { started_at?: string | null },
  nowMs: number = Date.now(),
  expectedS: number | null = null,
): string {
  const p = r.status === "succeeded" ? 1 : Math.max(0, Math.min(1, r.progress || 0));
  const label = progressLabel(r, nowMs, expectedS);
  return (
    `<div class="progress" role="progressbar" aria-valuemin="0" aria-valuemax="100" aria-valuenow="${Math.round(p * 100)}"` +
    ` aria-label="progress" title="${esc(r.message || r.phase)}">` +
    `<div class="bar" style="width:${(p * 100).toFixed(1)}%"></div><span>${esc(label)}</span></div>`
  );
}

/** A modal confirmation (a real <dialog>, keyboard-usable); resolves true on confirm. */
export function confirmDialog(message: string, confirmLabel: string): Promise<boolean> {
  return new Promise((resolve) => {
    const dlg = document.createElement("dialog");
    dlg.className = "confirm";
    dlg.innerHTML =
      `<form method="dialog"><p>${esc(message)}</p><div class="buttons">` +
      `<button value="cancel" type="submit">Cancel</button>` +
      `<button value="ok" type="submit" class="danger">${esc(confirmLabel)}</button></div></form>`;
    document.body.append(dlg);
    dlg.addEventListener("close", () => {
      resolve(dlg.returnValue === "ok");
      dlg.remove();
    });
    dlg.showModal();
    (dlg.querySelector('button[value="cancel"]') as HTMLButtonElement).focus();
  });
}

/** An error box with the message (multi-line kept), for errors that belong to a page area. */
export function errorBox(msg: string): string {
  return `<div class="error" role="alert">${esc(msg)}</div>`;
}

/** A run's error: the reason up front, the worker's log tail (after "--- log tail ---") folded. */
export function runErrorBox(error: string): string {
  const [reason, tail] = error.split(/\n-+ ?log tail ?-+\n/, 2);
  return (
    `<div class="error run-failure" role="alert"><strong>${esc(reason.trim())}</strong>` +
    (tail ? `<details><summary>log tail</summary><pre>${esc(tail)}</pre></details>` : "") +
    `</div>`
  );
}

/** How long the quick recipe takes on this machine, from its own finished quick runs (GET
 * /api/estimate?preset=quick, server/estimate.py): what the empty state and the Quick run help say
 * instead of a promise. */
export async function quickRunTime(): Promise<string> {
  try {
    const e = await get<Estimate>("/api/estimate?preset=quick");
    if (e.seconds === null) return "this server has no finished quick run yet to time it by: the first one tells";
    return `about ${fmtDuration(e.seconds)} on this machine (${e.basis})`;
  } catch (err) {
    return `its time could not be estimated (${err instanceof Error ? err.message : String(err)})`;
  }
}
