/**
 * The RunConfig form: inputs built from the schema's fields, values read back as JSON, and the
 * server's 422 field errors shown under the field they name (or its section, or the form's top).
 */

import { esc } from "./dom";
import { type Field, formatValue, parseValue, type Section } from "./schema";

/** Fields shown first, outside the collapsed sections: what a researcher changes every day. */
export const ESSENTIAL = ["name", "group", "seed", "input", "env.name", "perception.n", "perception.m", "perception.omega"];
const OPEN_SECTIONS = new Set(["budget"]);

export const fieldId = (path: string) => `f-${path.replace(/\./g, "-")}`;
const errId = (path: string) => `e-${path.replace(/\./g, "-")}`;

function inputHtml(f: Field): string {
  const id = fieldId(f.path);
  const common = `id="${id}" name="${esc(f.path)}" aria-describedby="${errId(f.path)} ${id}-help"`;
  const val = esc(formatValue(f, f.default));
  switch (f.kind) {
    case "boolean":
      return `<input type="checkbox" ${common} ${f.default ? "checked" : ""}>`;
    case "enum":
      return `<select ${common}>${(f.options ?? []).map((o) => `<option${o === String(f.default) ? " selected" : ""}>${esc(o)}</option>`).join("")}</select>`;
    case "integer":
    case "number": {
      const lo = f.min ?? f.exclusiveMin;
      const hi = f.max ?? f.exclusiveMax;
      const step = f.kind === "integer" ? "1" : "any";
      return (
        `<input type="number" step="${step}" ${lo !== undefined ? `min="${lo}"` : ""} ${hi !== undefined ? `max="${hi}"` : ""}` +
        ` inputmode="${f.kind === "integer" ? "numeric" : "decimal"}" ${common} value="${val}"${f.nullable ? ' placeholder="none"' : ""}>`
      );
    }
    case "list":
      return `<input type="text" ${common} value="${val}" spellcheck="false" placeholder="comma-separated">`;
    default:
      return `<input type="text" ${common} value="${val}"${f.maxLength ? ` maxlength="${f.maxLength}"` : ""}>`;
  }
}

function rangeHint(f: Field): string {
  const parts: string[] = [];
  if (f.min !== undefined) parts.push(`≥ ${f.min}`);
  if (f.exclusiveMin !== undefined) parts.push(`> ${f.exclusiveMin}`);
  if (f.max !== undefined) parts.push(`≤ ${f.max}`);
  if (f.exclusiveMax !== undefined) parts.push(`< ${f.exclusiveMax}`);
  if (f.length) parts.push(`${f.length} values`);
  if (f.nullable) parts.push("empty = none");
  return parts.length ? ` (${parts.join(", ")})` : "";
}

export function fieldHtml(f: Field): string {
  const id = fieldId(f.path);
  const label = f.section && !ESSENTIAL.includes(f.path) ? f.label : f.path.replace(/\./g, " ");
  const control = inputHtml(f);
  const box = f.kind === "boolean" ? "field check" : "field";
  return (
    `<div class="${box}" data-path="${esc(f.path)}">` +
    `<label for="${id}">${esc(label)}</label>${control}` +
    `<small id="${id}-help" class="help">${esc(f.description)}${esc(rangeHint(f))}</small>` +
    `<p class="field-error" id="${errId(f.path)}" role="alert"></p></div>`
  );
}

/** The whole form body: essentials, then one <details> per section. */
export function formHtml(sections: Section[]): string {
  const all = sections.flatMap((s) => s.fields);
  const essentials = ESSENTIAL.map((p) => all.find((f) => f.path === p)).filter((f): f is Field => !!f);
  const rest = sections
    .map((s) => ({ ...s, fields: s.fields.filter((f) => !ESSENTIAL.includes(f.path)) }))
    .filter((s) => s.fields.length);
  return (
    `<fieldset class="essentials"><legend>Run</legend><div class="grid">${essentials.map(fieldHtml).join("")}</div></fieldset>` +
    rest
      .map(
        (s) =>
          `<details class="section" data-section="${esc(s.name)}"${OPEN_SECTIONS.has(s.name) ? " open" : ""}>` +
          `<summary>${esc(s.name || "run (more)")} <span class="sub">${esc(s.name ? s.description : "device, threads and switches")}</span></summary>` +
          `<p class="field-error section-error" id="${errId(s.name || "config")}" role="alert"></p>` +
          `<div class="grid">${s.fields.map(fieldHtml).join("")}</div></details>`,
      )
      .join("")
  );
}

/** Read every field's JSON value; unparsable text is sent as typed so the server's 422 names it. */
export function readValues(form: HTMLFormElement, fields: Field[]): Record<string, unknown> {
  const out: Record<string, unknown> = {};
  for (const f of fields) {
    const el = form.elements.namedItem(f.path) as HTMLInputElement | HTMLSelectElement | null;
    if (!el) continue;
    const raw = el instanceof HTMLInputElement && el.type === "checkbox" ? el.checked : el.value;
    const parsed = parseValue(f, raw);
    out[f.path] = "value" in parsed ? parsed.value : raw === "" ? null : raw;
  }
  return out;
}

export function writeValues(form: HTMLFormElement, fields: Field[], values: Record<string, unknown>): void {
  for (const f of fields) {
    if (!(f.path in values)) continue;
    const el = form.elements.namedItem(f.path) as HTMLInputElement | HTMLSelectElement | null;
    if (!el) continue;
    if (el instanceof HTMLInputElement && el.type === "checkbox") el.checked = Boolean(values[f.path]);
    else el.value = formatValue(f, values[f.path]);
  }
}

export function resetValues(form: HTMLFormElement, fields: Field[]): void {
  writeValues(form, fields, Object.fromEntries(fields.map((f) => [f.path, f.default])));
}

export function clearErrors(form: HTMLFormElement): void {
  for (const p of form.querySelectorAll<HTMLElement>(".field-error")) p.textContent = "";
  for (const el of form.querySelectorAll("[aria-invalid]")) el.removeAttribute("aria-invalid");
}

/**
 * Put each error under the field its path names; a path that is a section (a model-level check such
 * as m ≤ n) goes to the section and to the fields its message names. Returns what found no place.
 */
export function showErrors(form: HTMLFormElement, errors: Record<string, string[]>): Record<string, string[]> {
  const unplaced: Record<string, string[]> = {};
  let first: HTMLElement | null = null;
  for (const [path, msgs] of Object.entries(errors)) {
    const text = msgs.join("; ");
    const slot = form.querySelector<HTMLElement>(`#${errId(path || "config")}`);
    if (!slot) {
      unplaced[path] = msgs;
      continue;
    }
    slot.textContent = text;
    const input = form.querySelector<HTMLElement>(`#${fieldId(path)}`);
    const details = slot.closest("details");
    if (details) details.open = true;
    if (input) {
      input.setAttribute("aria-invalid", "true");
      first ??= input;
    } else {
      // a section-level error: also mark the section's fields its message mentions, e.g. "m (8) … n (6)"
      for (const f of form.querySelectorAll<HTMLElement>(`[data-path^="${path}."]`)) {
        const leaf = (f.dataset.path ?? "").split(".").pop() ?? "";
        if (new RegExp(`\\b${leaf}\\b`).test(text)) {
          const fi = f.querySelector<HTMLElement>("input,select");
          fi?.setAttribute("aria-invalid", "true");
          const fe = f.querySelector<HTMLElement>(".field-error");
          if (fe) fe.textContent = text;
          first ??= fi;
        }
      }
      first ??= slot;
    }
  }
  // focusing the first bad input scrolls it into view and puts the keyboard there
  if (first instanceof HTMLInputElement || first instanceof HTMLSelectElement) first.focus();
  else first?.scrollIntoView?.({ block: "center" });
  return unplaced;
}
