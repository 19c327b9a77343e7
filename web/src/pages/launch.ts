/**
 * Launch page: a RunConfig form built from GET /api/config/schema, filled from a preset (GET
 * /api/presets: a named recipe such as "quick", or a paper row) if asked, sent as one run (POST
 * /api/runs) or as a sweep over lists of ω, m, n and seeds (POST /api/sweeps); "Quick run" fills the
 * form with the quick recipe; "Reproduce Table 2 / 3" queue a paper table's rows over seeds. The
 * time estimate (POST /api/estimate, from earlier finished runs of the same kind) follows the form as
 * it changes. The server's 422 messages appear under the field they name.
 */

import { ApiError, get, post, request } from "../api";
import { esc } from "../dom";
import { type Estimate, fmtDuration, fmtEstimate, fmtPhases } from "../format";
import { clearErrors, formHtml, readValues, resetValues, showErrors, writeValues } from "../form";
import type { Route } from "../router";
import { changedPaths, type Field, flattenConfig, nestConfig, parseList, schemaToSections } from "../schema";
import { configSchema, confirmDialog, errorBox, quickRunTime } from "../shared";
import type { Run } from "../types";

interface Preset {
  id: string;
  kind: "recipe" | "table_row";
  table: number | null;
  label: string;
  description: string;
  paper_avg_len: number | null;
  config: Record<string, unknown>;
}

const ESTIMATE_DEBOUNCE_MS = 400;

interface SweepResult {
  group: string;
  count: number;
  runs: Run[];
}

/** Sweep axes: the dotted grid key, the label, whether values are integers. */
const AXES: [string, string, boolean][] = [
  ["perception.omega", "ω values", false],
  ["perception.m", "m values", true],
  ["perception.n", "n values", true],
  ["seed", "seeds", true],
];

export function mountLaunch(root: HTMLElement, route: Route): () => void {
  root.innerHTML = `
    <section class="page launch-page">
      <div class="page-head"><h1>Launch</h1></div>
      <div class="load-error"></div>
      <div class="launch-tools">
        <div class="quick-tools">
          <button type="button" class="quick-run primary" aria-describedby="quick-help">Quick run</button>
          <small id="quick-help" class="help">Fills the form with the quick recipe: a perceived reach run, smaller but still learning; <span class="quick-time">timing it…</span>.</small>
        </div>
        <label>Preset <select class="preset"><option value="">— defaults —</option></select></label>
        <fieldset class="reproduce"><legend>Reproduce a paper table</legend>
          <label>seeds <input class="repro-seeds" value="0-2" size="8" aria-describedby="repro-help"></label>
          <button type="button" data-table="table2">Reproduce Table 2</button>
          <button type="button" data-table="table3">Reproduce Table 3</button>
          <small id="repro-help" class="help">Queues every row of the table (default budget) for each seed, as group table2 / table3.</small>
          <p class="field-error repro-error" role="alert"></p>
        </fieldset>
      </div>
      <form class="launch" novalidate aria-label="Run configuration">
        <fieldset class="mode"><legend>Mode</legend>
          <label><input type="radio" name="__mode" value="single" checked> single run</label>
          <label><input type="radio" name="__mode" value="sweep"> sweep (a group of runs)</label>
        </fieldset>
        <fieldset class="sweep" hidden><legend>Sweep axes (comma lists; seeds may be a range like 0-4)</legend>
          <div class="grid">${AXES.map(
            ([key, label, int]) =>
              `<div class="field" data-path="grid.${key}"><label for="g-${key.replace(".", "-")}">${esc(label)}</label>` +
              `<input id="g-${key.replace(".", "-")}" name="__grid.${key}" inputmode="${int ? "numeric" : "decimal"}" placeholder="not swept" aria-describedby="ge-${key.replace(".", "-")}">` +
              `<p class="field-error" id="ge-${key.replace(".", "-")}" role="alert"></p></div>`,
          ).join("")}</div>
          <p class="sweep-count" aria-live="polite"></p>
          <div class="sweep-errors" role="alert"></div>
        </fieldset>
        <div class="form-body"><p class="loading">loading the config schema…</p></div>
        <div class="form-errors" role="alert"></div>
        <div class="buttons">
          <button type="submit" class="primary">Launch</button>
          <button type="button" class="reset">Reset to defaults</button>
          <div class="estimate" aria-live="polite"><b>Time estimate:</b> <span class="estimate-text">…</span>
            <div class="estimate-phases sub"></div></div>
        </div>
        <p class="launch-result" role="status" aria-live="polite"></p>
      </form>
    </section>`;

  const $ = <T extends Element>(sel: string) => root.querySelector(sel) as T;
  const form = $<HTMLFormElement>("form.launch");
  const presetSel = $<HTMLSelectElement>("select.preset");
  let fields: Field[] = [];
  let presets: Preset[] = [];
  let busy = false;

  const mode = () => (form.elements.namedItem("__mode") as RadioNodeList).value as "single" | "sweep";

  function grid(): { grid: Record<string, number[]>; errors: Record<string, string> } {
    const g: Record<string, number[]> = {};
    const errors: Record<string, string> = {};
    for (const [key, , int] of AXES) {
      const text = (form.elements.namedItem(`__grid.${key}`) as HTMLInputElement).value.trim();
      if (!text) continue;
      const parsed = parseList(text, int);
      if (Array.isArray(parsed)) g[key] = parsed;
      else errors[key] = parsed.error;
    }
    return { grid: g, errors };
  }

  function updateSweepCount(): void {
    const { grid: g } = grid();
    const n = Object.values(g).reduce((a, v) => a * Math.max(v.length, 1), 1);
    $(".sweep-count").textContent = Object.keys(g).length ? `${n} run${n === 1 ? "" : "s"} in the group` : "";
  }

  form.addEventListener("change", (e) => {
    if ((e.target as HTMLInputElement).name === "__mode") ($("fieldset.sweep") as HTMLElement).hidden = mode() !== "sweep";
  });
  /** Mark the fields whose value differs from the default (a dot beside the label). */
  function markChanged(): void {
    const changed = new Set(changedPaths(fields, readValues(form, fields)));
    for (const el of form.querySelectorAll<HTMLElement>(".field[data-path]"))
      el.classList.toggle("changed", changed.has(el.dataset.path ?? ""));
  }
  form.addEventListener("input", () => {
    updateSweepCount();
    markChanged();
  });

  void quickRunTime().then((t) => {
    $(".quick-time").textContent = t;
  });
  Promise.all([configSchema(), get<Preset[]>("/api/presets").catch((e: ApiError) => e)])
    .then(([schema, pr]) => {
      fields = schemaToSections(schema).flatMap((s) => s.fields);
      $(".form-body").innerHTML = formHtml(schemaToSections(schema));
      if (pr instanceof ApiError) {
        $(".load-error").innerHTML = errorBox(`presets: ${pr.message}`);
      } else {
        presets = pr;
        const option = (p: Preset) =>
          `<option value="${esc(p.id)}" title="${esc(p.description)}">${esc(p.label)}` +
          `${p.paper_avg_len === null ? (p.description ? ` — ${esc(p.description)}` : "") : ` — paper ${p.paper_avg_len}`}</option>`;
        const recipes = presets.filter((p) => p.kind === "recipe");
        const rows = presets.filter((p) => p.kind !== "recipe");
        presetSel.insertAdjacentHTML(
          "beforeend",
          `<optgroup label="Recipes">${recipes.map(option).join("")}</optgroup>` +
            `<optgroup label="Paper rows">${rows.map(option).join("")}</optgroup>`,
        );
      }
      const want = route.query.get("preset");
      if (want && presets.some((p) => p.id === want)) {
        presetSel.value = want;
        applyPreset();
      }
      const table = route.query.get("reproduce");
      const reproBtn = table ? root.querySelector<HTMLButtonElement>(`.reproduce button[data-table="${CSS.escape(table)}"]`) : null;
      if (reproBtn) {
        reproBtn.scrollIntoView({ block: "center" });
        reproBtn.focus();
      }
      refreshEstimate();
      root.dataset.ready = "1";
    })
    .catch((e: Error) => {
      $(".form-body").innerHTML = errorBox(`Could not load the config schema: ${e.message}`);
    });

  function applyPreset(): void {
    resetValues(form, fields);
    const p = presets.find((x) => x.id === presetSel.value);
    if (p) writeValues(form, fields, flattenConfig(fields, p.config));
    clearErrors(form);
    markChanged();
    scheduleEstimate();
  }
  presetSel.addEventListener("change", applyPreset);
  $(".quick-run").addEventListener("click", () => {
    if (!presets.some((p) => p.id === "quick")) return;
    (form.elements.namedItem("__mode") as RadioNodeList).value = "single";
    ($("fieldset.sweep") as HTMLElement).hidden = true;
    presetSel.value = "quick";
    applyPreset();
    $<HTMLButtonElement>('form.launch button[type="submit"]').focus();
  });

  // --- the time estimate: the form's config as POST /api/runs would get it, debounced ----------
  let estimateTimer: ReturnType<typeof setTimeout> | undefined;
  let estimateSeq = 0;
  let estimateAbort: AbortController | null = null;
  function scheduleEstimate(): void {
    clearTimeout(estimateTimer);
    estimateTimer = setTimeout(refreshEstimate, ESTIMATE_DEBOUNCE_MS);
  }
  async function refreshEstimate(): Promise<void> {
    if (!fields.length) return;
    const seq = ++estimateSeq;
    estimateAbort?.abort();
    estimateAbort = new AbortController();
    const box = $<HTMLElement>(".estimate");
    box.dataset.state = "loading";
    const body = nestConfig(fields, readValues(form, fields));
    const { grid: g } = grid();
    const count = mode() === "sweep" ? Object.values(g).reduce((a, v) => a * Math.max(v.length, 1), 1) : 1;
    try {
      const e = await request<Estimate>("POST", "/api/estimate", body, estimateAbort.signal);
      if (seq !== estimateSeq) return;
      $(".estimate-text").textContent = fmtEstimate(e, count);
      $(".estimate-phases").textContent = fmtPhases(e.phases);
      box.dataset.state = e.match;
    } catch (err) {
      if (seq !== estimateSeq || (err as Error).name === "AbortError") return;
      $(".estimate-text").textContent =
        err instanceof ApiError && err.status === 422 ? "– (the config is not valid yet)" : `– (${err instanceof Error ? err.message : String(err)})`;
      $(".estimate-phases").textContent = "";
      box.dataset.state = "error";
    }
  }
  form.addEventListener("input", scheduleEstimate);
  form.addEventListener("change", scheduleEstimate);
  $(".reset").addEventListener("click", () => {
    presetSel.value = "";
    applyPreset();
  });

  function showFailure(e: unknown, offset = ""): void {
    const box = $(".form-errors");
    if (!(e instanceof ApiError)) {
      box.innerHTML = errorBox(String(e));
      return;
    }
    // sweep errors name the base config as `base.perception.m`; strip it to reach the field
    const fieldsErr: Record<string, string[]> = {};
    for (const [p, m] of Object.entries(e.fields)) fieldsErr[offset && p.startsWith(offset) ? p.slice(offset.length) : p] = m;
    if (offset) {
      // a sweep's refused points, listed in the sweep form too (each names its point and field)
      const points = Object.values(e.fields).flat().filter((m) => m.startsWith("sweep point"));
      $(".sweep-errors").innerHTML = points.length ? errorBox(`Nothing was queued.\n${points.join("\n")}`) : "";
    }
    const unplaced = Object.keys(e.fields).length ? showErrors(form, fieldsErr) : { "": [e.message] };
    const lines = Object.entries(unplaced).map(([p, m]) => `${p ? `${p}: ` : ""}${m.join("; ")}`);
    const placed = Object.keys(fieldsErr).length - Object.keys(unplaced).length;
    box.innerHTML =
      (placed ? `<p>The server refused the config (HTTP ${e.status}); see the marked fields.</p>` : "") +
      (lines.length ? errorBox(lines.join("\n")) : "");
  }

  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    if (busy || !fields.length) return;
    clearErrors(form);
    $(".form-errors").innerHTML = "";
    $(".sweep-errors").innerHTML = "";
    const result = $(".launch-result");
    result.textContent = "";
    const body = nestConfig(fields, readValues(form, fields));
    busy = true;
    try {
      if (mode() === "single") {
        const run = await post<Run>("/api/runs", body);
        result.innerHTML = `Queued run <a href="#/runs/${run.id}">#${run.id} ${esc(run.name)}</a>.`;
        location.hash = "#/runs";
      } else {
        const { grid: g, errors } = grid();
        for (const [k, msg] of Object.entries(errors)) $(`#ge-${k.replace(".", "-")}`).textContent = msg;
        if (Object.keys(errors).length) return;
        if (!Object.keys(g).length) {
          $(".form-errors").innerHTML = errorBox("sweep: give at least one list of values (ω, m, n or seeds)");
          return;
        }
        const group = String((body as { group?: string }).group ?? "");
        const sweep = { group, base: body, grid: g };
        // every point is validated first (the config's one validation, as each run would be at
        // start): a bad point is refused here, named, before anything is queued
        const check = await post<SweepResult>("/api/sweeps?dry_run=true", sweep);
        const axes = Object.entries(g).map(([k, v]) => `${v.length} ${AXES.find(([a]) => a === k)?.[1] ?? k}`);
        const ok = await confirmDialog(
          `Queue ${check.count} run${check.count === 1 ? "" : "s"} (${axes.join(" × ")}) in group ${check.group}? ` +
            `Time: ${$(".estimate-text").textContent ?? "–"}. The group can be cancelled in one click on the Runs page.`,
          `Queue ${check.count} run${check.count === 1 ? "" : "s"}`,
        );
        if (!ok) return;
        const res = await post<SweepResult>("/api/sweeps", sweep);
        result.innerHTML = `Queued ${res.count} runs in group <b>${esc(res.group)}</b>.`;
        location.hash = `#/runs?group=${encodeURIComponent(res.group)}`;
      }
    } catch (err) {
      showFailure(err, mode() === "sweep" ? "base." : "");
    } finally {
      busy = false;
    }
  });

  /** "Queue 12 runs (4 rows × 3 seeds) of Table 2? …" with the time the earlier runs of each row took. */
  async function confirmReproduce(table: string, seeds: number[]): Promise<boolean> {
    const rows = presets.filter((p) => p.kind === "table_row" && `table${p.table}` === table);
    const count = rows.length * seeds.length;
    const estimates = await Promise.all(
      rows.map((p) => post<Estimate>("/api/estimate", p.config).catch(() => null)),
    );
    const known = estimates.filter((e): e is Estimate => e !== null && e.seconds !== null);
    const each = known.reduce((sum, e) => sum + (e.seconds ?? 0), 0);
    const time =
      known.length === rows.length && rows.length
        ? `about ${fmtDuration(each * seeds.length)} of training, from earlier runs of these rows`
        : known.length
          ? `at least ${fmtDuration(each * seeds.length)} (earlier runs of ${known.length} of the ${rows.length} rows)`
          : "no earlier runs of these rows to estimate from";
    const label = table.replace("table", "Table ");
    return confirmDialog(
      `Queue ${count} runs (${rows.length} rows × ${seeds.length} seed${seeds.length === 1 ? "" : "s"}) of ${label}? ` +
        `They run one after another: ${time}. The group can be cancelled in one click on the Runs page.`,
      `Queue ${count} runs`,
    );
  }

  root.querySelector(".reproduce")?.addEventListener("click", async (e) => {
    const btn = (e.target as HTMLElement).closest<HTMLButtonElement>("button[data-table]");
    if (!btn) return;
    const errEl = $(".repro-error");
    errEl.textContent = "";
    const seeds = parseList($<HTMLInputElement>(".repro-seeds").value, true);
    if (!Array.isArray(seeds) || !seeds.length) {
      errEl.textContent = Array.isArray(seeds) ? "give at least one seed" : seeds.error;
      return;
    }
    btn.disabled = true;
    try {
      if (!(await confirmReproduce(btn.dataset.table ?? "", seeds as number[]))) return;
      const res = await post<SweepResult>("/api/sweeps", { preset: btn.dataset.table, group: btn.dataset.table, seeds });
      location.hash = `#/runs?group=${encodeURIComponent(res.group)}`;
    } catch (err) {
      errEl.textContent = err instanceof Error ? err.message : String(err);
    } finally {
      btn.disabled = false;
    }
  });

  return () => {
    clearTimeout(estimateTimer);
    estimateAbort?.abort();
  };
}
