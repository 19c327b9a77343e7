/**
 * The sensitivity view of a sweep group (issue 22): one final metric against ω (a line per (n, m))
 * or against n − m (a line per ω), each point the mean over its seeds with the 95% interval band of
 * april.stats, from GET /api/sweeps/{group}/sensitivity. Mounted in the Compare page's section.
 */

import type { ApiError } from "./api";
import { get } from "./api";
import type { Catalogue } from "./catalogue";
import { Chart, type LineSpec, PALETTE } from "./chart";
import { omegaAxis, sensitivityUrl } from "./compare_model";
import { esc } from "./dom";
import { fmtNum } from "./format";
import { FINAL_LEN } from "./runs_model";
import { align } from "./series";
import { errorBox } from "./shared";
import type { Sensitivity, SensitivityPoint, SensitivityX } from "./types";

export interface SensitivityState {
  group: string;
  metric: string;
  x: SensitivityX;
}

const X_CHOICES: [SensitivityX, string][] = [
  ["omega", "ω (a line per n, m)"],
  ["n_minus_m", "n − m (a line per ω)"],
];

/** A point's cell: `mean [lo, hi]` in the metric's display scale; one seed shows no spread. */
export function fmtPoint(p: SensitivityPoint, cat: Catalogue, metric: string): string {
  const v = (x: number) => cat.show(metric, x, 3);
  if (p.ci_low === null || p.ci_high === null) return `${v(p.mean)} (${p.count} seed${p.count === 1 ? "" : "s"}: no spread)`;
  return `${v(p.mean)} [${v(p.ci_low)}, ${v(p.ci_high)}]`;
}

/** The chart's data: x, then per line its mean and the interval's upper and lower edge (scaled). */
export function chartColumns(s: Sensitivity, scale: number): { xs: number[][]; ys: number[][] } {
  const xs: number[][] = [];
  const ys: number[][] = [];
  for (const line of s.lines) {
    const x = line.points.map((p) => p.x);
    const f = (v: number | null) => (v === null ? Number.NaN : v * scale); // one seed: no band there
    xs.push(x, x, x);
    ys.push(
      line.points.map((p) => p.mean * scale),
      line.points.map((p) => f(p.ci_high)),
      line.points.map((p) => f(p.ci_low)),
    );
  }
  return { xs, ys };
}

/**
 * Draw the view into `el` for `state`; `onChange` hears the user's new choice (for the URL).
 * Returns a cleanup. Groups are the Compare page's chosen groups.
 */
export function mountSensitivity(
  el: HTMLElement,
  groups: string[],
  cat: Catalogue,
  state: SensitivityState,
  onChange: (s: SensitivityState) => void,
): () => void {
  let chart: Chart | null = null;
  let gen = 0;
  const finals = cat.finals();
  el.dataset.mounts = String(Number(el.dataset.mounts ?? 0) + 1); // how often the view was (re)built
  if (!groups.includes(state.group)) state = { ...state, group: groups[0] };
  if (!finals.some((m) => m.key === state.metric)) state = { ...state, metric: FINAL_LEN };
  el.innerHTML = `
    <div class="section-head"><h2 id="h-sens">Sensitivity</h2>
      <label>group <select class="sens-group">${groups.map((g) => `<option${g === state.group ? " selected" : ""}>${esc(g)}</option>`).join("")}</select></label>
      <label>metric <select class="sens-metric">${finals
        .map((m) => `<option value="${esc(m.key)}"${m.key === state.metric ? " selected" : ""} title="${esc(cat.describe(m.key))}">${esc(cat.label(m.key))}</option>`)
        .join("")}</select></label>
      <label>against <select class="sens-x">${X_CHOICES.map(([k, l]) => `<option value="${k}"${k === state.x ? " selected" : ""}>${esc(l)}</option>`).join("")}</select></label>
    </div>
    <p class="sub">The group's succeeded runs: each point the mean over its seeds, the band its 95% bootstrap interval (april.stats; over seeds × test episodes where stored); one seed shows no band.</p>
    <div class="sens-error"></div>
    <div class="sens-chart"></div>
    <p class="sens-note sub"></p>
    <div class="table-wrap"><table class="sensitivity"><thead></thead><tbody></tbody></table></div>`;
  const $ = <T extends Element>(sel: string) => el.querySelector(sel) as T;

  async function load(): Promise<void> {
    const my = ++gen;
    $(".sens-error").innerHTML = "";
    delete el.dataset.ready;
    let s: Sensitivity;
    try {
      s = await get<Sensitivity>(sensitivityUrl(state.group, state.metric, state.x));
    } catch (e) {
      if (my !== gen) return;
      chart?.destroy();
      chart = null;
      $(".sens-error").innerHTML = errorBox(`sensitivity: ${(e as ApiError).message}`);
      $("table.sensitivity tbody").innerHTML = "";
      el.dataset.ready = "error";
      return;
    }
    if (my !== gen) return;
    draw(s);
    el.dataset.ready = "1";
    el.dataset.points = String(s.lines.reduce((n, l) => n + l.points.length, 0));
  }

  function draw(s: Sensitivity): void {
    const label = cat.label(s.metric);
    const info = cat.info(s.metric);
    const dir = info?.lower_is_better === true ? " (lower is better)" : info?.lower_is_better === false ? " (higher is better)" : "";
    const parts = [`${s.runs} run${s.runs === 1 ? "" : "s"} used`];
    if (s.skipped) parts.push(`${s.skipped} skipped (no n, m, ω: e.g. input gt, or no ${s.metric})`);
    if (s.pending) parts.push(`${s.pending} not finished yet`);
    if (s.failed) parts.push(`${s.failed} failed or cancelled`);
    $(".sens-note").textContent = parts.join(" · ");
    $("table.sensitivity thead").innerHTML =
      `<tr><th scope="col" title="The runs sharing everything but x">line</th>` +
      `<th scope="col" title="${esc(s.x_label)}">${s.x === "omega" ? "ω" : "n − m"}</th>` +
      `<th scope="col" title="${esc(cat.describe(s.metric))} Mean over seeds [95% bootstrap interval].">${esc(label)}</th>` +
      `<th scope="col" title="Runs (seeds) behind the point">runs</th></tr>`;
    const rows = s.lines.flatMap((line) =>
      line.points.map(
        (p) =>
          `<tr data-line="${esc(line.label)}" data-x="${p.x}"><td>${esc(line.label)}</td><td class="num">${fmtNum(p.x)}</td>` +
          `<td class="num" title="${p.std === null ? "one seed: no spread" : `std ${cat.show(s.metric, p.std)} (sample, ${p.count} seeds)`}">${esc(fmtPoint(p, cat, s.metric))}</td>` +
          `<td>${p.run_ids.map((id, i) => `<a href="#/runs/${id}" title="seed ${p.seeds[i]}">#${id}</a> <span class="sub">${esc(p.run_names[i] ?? "")}</span>`).join("<br>")}</td></tr>`,
      ),
    );
    $("table.sensitivity tbody").innerHTML = rows.length
      ? rows.join("")
      : `<tr><td colspan="4" class="empty">No succeeded runs with n, m and ω in group ${esc(s.group)} yet.</td></tr>`;
    chart?.destroy();
    chart = null;
    if (!s.lines.length) {
      $(".sens-chart").innerHTML = `<p class="empty">nothing to plot yet</p>`;
      return;
    }
    $(".sens-chart").innerHTML = "";
    const { xs, ys } = chartColumns(s, info?.scale ?? 1);
    const lines: LineSpec[] = [];
    const bands: [number, number][] = [];
    s.lines.forEach((line, j) => {
      const color = PALETTE[j % PALETTE.length];
      lines.push({ label: line.label, color }, { label: `${line.label} 95% high`, color, edge: true }, { label: `${line.label} 95% low`, color, edge: true });
      bands.push([3 * j + 2, 3 * j + 3]);
    });
    const omega = s.x === "omega" ? omegaAxis(s) : null;
    chart = new Chart($(".sens-chart"), {
      title: `${label} against ${s.x_label}${dir}`,
      xLabel: s.x === "omega" ? "ω" : "n − m",
      lines,
      bands,
      height: 320,
      integerX: s.x === "n_minus_m",
      ...(omega ? { xTicks: omega.ticks, xAsinh: omega.asinh } : {}),
    });
    chart.setData(align(xs, ys));
  }

  const pick = () => {
    state = {
      group: $<HTMLSelectElement>(".sens-group").value,
      metric: $<HTMLSelectElement>(".sens-metric").value,
      x: $<HTMLSelectElement>(".sens-x").value as SensitivityX,
    };
    onChange(state);
    void load();
  };
  for (const sel of [".sens-group", ".sens-metric", ".sens-x"]) $(sel).addEventListener("change", pick);
  void load();
  return () => {
    gen++;
    chart?.destroy();
  };
}
