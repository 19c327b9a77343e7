/**
 * Compare page: one GET /api/compare for the chosen groups (from GET /api/groups) or for the ids
 * selected on the Runs page: rows by (group, env, RL input, n, m, ω) with the mean over seeds and its 95%
 * interval (`mean [lo, hi]`, april.stats via the API; one seed shows no spread), count, the paper's figure
 * and our/paper ratio; sortable; the server's CSV; overlaid curves of the selected rows (mean over the
 * row's runs with a ±1 sample-std band, none for a single run).
 */

import { type ApiError, get, withQuery } from "../api";
import { Chart, type LineSpec, PALETTE } from "../chart";
import {
  type CompareKey,
  type CompareTable,
  compareUrl,
  fmtInterval,
  intervalNote,
  ratio,
  rowId,
  rowLabel,
  sortRows,
} from "../compare_model";
import { esc } from "../dom";
import { fmtNum } from "../format";
import { type Route, setQuery } from "../router";
import { FINAL_LEN, FINAL_SUCCESS } from "../runs_model";
import { align, meanStd, type Series } from "../series";
import { errorBox } from "../shared";
import type { GroupInfo, MetricsPage } from "../types";

const CURVE_KEYS = ["eval/avg_len", "eval/success", "rl/imagined_len", "rl/loss", "perception/loss", "gp/rmse_m"];
const MAX_CURVES = 8;

export function mountCompare(root: HTMLElement, route: Route): () => void {
  let groups = (route.query.get("group") ?? "").split(",").filter(Boolean);
  const ids = (route.query.get("ids") ?? "").split(",").filter((x) => /^\d+$/.test(x));
  let table: CompareTable = { rows: [], metrics: [] };
  let sort: { key: CompareKey | null; desc: boolean } = { key: null, desc: false };
  const chosen = new Set<string>();
  let curveKey = route.query.get("metric") ?? "eval/avg_len";
  let chart: Chart | null = null;
  const seriesCache = new Map<string, Series>(); // `${runId} ${key}` → series
  let gen = 0;

  root.innerHTML = `
    <section class="page compare-page">
      <div class="page-head"><h1>Compare</h1><div class="head-actions csv-links"></div></div>
      <form class="pick" aria-label="Choose what to compare">
        <fieldset><legend>Groups</legend><div class="group-list"><p class="empty">loading groups…</p></div></fieldset>
        ${ids.length ? `<p class="sub">Runs selected on the Runs page: ${ids.map((i) => `<a href="#/runs/${i}">#${i}</a>`).join(", ")} <a href="#/compare">clear</a></p>` : ""}
      </form>
      <div class="compare-error"></div>
      <div class="table-wrap"><table class="compare"><thead></thead><tbody></tbody></table></div>
      <p class="sub">Average episode length: actions to success, 50 on failure (lower is better). Each cell: the mean over seeds [its 95% bootstrap interval] (over seeds × test episodes where the runs stored them; hover for the sample std); one seed shows no spread. Ratio = ours / paper. Monitoring curves (eval/*) act on each run's test-time input on the validation resets.</p>
      <section class="curves" aria-labelledby="h-curves">
        <div class="section-head"><h2 id="h-curves">Learning curves</h2>
          <label>metric <select class="curve-key"></select></label>
        </div>
        <div class="curves-error"></div>
        <div class="curve-chart"></div>
      </section>
    </section>`;
  const $ = <T extends Element>(sel: string) => root.querySelector(sel) as T;

  const COLS: [CompareKey, string][] = [
    ["group", "group"],
    ["env", "env"],
    ["input", "RL input"],
    ["n", "n"],
    ["m", "m"],
    ["omega", "ω"],
    ["count", "runs"],
    ["len", "avg ep. length"],
    ["success", "success"],
    ["paper", "paper"],
    ["ratio", "ours / paper"],
  ];

  function drawTable(): void {
    const showGroup = table.rows.some((r) => r.group);
    const cols = COLS.filter(([k]) => k !== "group" || showGroup);
    $("thead").innerHTML =
      `<tr><th scope="col"><span class="sr-only">plot</span></th>` +
      cols
        .map(([k, label]) => {
          const s = sort.key === k ? (sort.desc ? "descending" : "ascending") : "none";
          return `<th scope="col" data-sort="${k}" aria-sort="${s}"><button type="button">${esc(label)}</button></th>`;
        })
        .join("") +
      `</tr>`;
    const rows = sortRows(table.rows, sort.key, sort.desc);
    $("tbody").innerHTML = rows.length
      ? rows
          .map((r) => {
            const len = r.metrics[FINAL_LEN];
            const suc = r.metrics[FINAL_SUCCESS];
            const q = ratio(r);
            const idr = rowId(r);
            return (
              `<tr data-row="${esc(idr)}">` +
              `<td><input type="checkbox" aria-label="plot ${esc(rowLabel(r))}" ${chosen.has(idr) ? "checked" : ""}></td>` +
              (showGroup ? `<td>${esc(r.group ?? "")}</td>` : "") +
              `<td>${esc(r.env)}</td><td>${esc(r.input)}</td><td class="num">${fmtNum(r.n)}</td><td class="num">${fmtNum(r.m)}</td>` +
              `<td class="num">${fmtNum(r.omega)}</td>` +
              `<td class="num" title="seeds ${esc(r.seeds.join(", "))}">${r.runs.length}</td>` +
              `<td class="num" title="${esc(intervalNote(len))}">${esc(fmtInterval(len, 2))}</td>` +
              `<td class="num" title="${esc(intervalNote(suc))}">${esc(fmtInterval(suc, 0, 100))}</td>` +
              `<td class="num">${r.paper_avg_len === null ? "–" : `${fmtNum(r.paper_avg_len, 4)} <span class="sub">T${r.paper_table}</span>`}</td>` +
              `<td class="num ${q === null ? "" : q <= 1 ? "good" : "bad"}">${q === null ? "–" : fmtNum(q, 3)}</td></tr>`
            );
          })
          .join("")
      : `<tr><td colspan="${cols.length + 1}" class="empty">No succeeded runs ${groups.length || ids.length ? "in this selection" : "yet"}.</td></tr>`;
  }

  function csvLinks(): void {
    const label = ids.length ? `ids ${ids.join(",")}` : groups.length ? groups.join(" + ") : "all runs";
    const href = compareUrl(groups, ids, "csv");
    $(".csv-links").innerHTML =
      `<a class="button csv" href="${esc(href)}" download="compare-${esc(label.replace(/[^\w.-]+/g, "_"))}.csv">CSV: ${esc(label)}</a>`;
  }

  async function loadGroups(): Promise<void> {
    try {
      const listed = await get<GroupInfo[]>("/api/groups");
      const all = listed.map((g) => g.group);
      const counts = new Map(listed.map((g) => [g.group, g]));
      for (const g of groups) if (!all.includes(g)) all.push(g);
      const note = (g: string) => {
        const c = counts.get(g);
        return c ? ` <span class="sub">${c.by_status.succeeded ?? 0}/${c.count} succeeded</span>` : "";
      };
      $(".group-list").innerHTML = all.length
        ? all.map((g) => `<label><input type="checkbox" name="group" value="${esc(g)}" ${groups.includes(g) ? "checked" : ""}> ${esc(g)}${note(g)}</label>`).join("")
        : `<p class="empty">no groups yet (runs launched with a group name or as a sweep appear here)</p>`;
    } catch (e) {
      $(".group-list").innerHTML = errorBox(`groups: ${(e as ApiError).message}`);
    }
  }

  async function loadTable(): Promise<void> {
    const my = ++gen;
    $(".compare-error").innerHTML = "";
    try {
      table = await get<CompareTable>(compareUrl(groups, ids));
      if (my !== gen) return;
      chosen.clear();
      for (const r of table.rows.slice(0, MAX_CURVES)) chosen.add(rowId(r));
      drawTable();
      csvLinks();
      void drawCurves();
      root.dataset.ready = "1";
    } catch (e) {
      $(".compare-error").innerHTML = errorBox(`compare: ${(e as ApiError).message}`);
    }
  }

  async function runSeries(runId: number, key: string): Promise<Series> {
    const ck = `${runId} ${key}`;
    const hit = seriesCache.get(ck);
    if (hit) return hit;
    const page = await get<MetricsPage>(withQuery(`/api/runs/${runId}/metrics`, { keys: key, max_points: 2000 }));
    const w = page.series[key];
    const s: Series = w ? { step: w.steps, value: w.values, t: w.wall_time } : { step: [], value: [], t: [] };
    seriesCache.set(ck, s);
    return s;
  }

  async function drawCurves(): Promise<void> {
    const my = gen;
    const keys = new Set([...CURVE_KEYS, ...table.metrics.filter((k) => !k.startsWith("final/"))]);
    const sel = $<HTMLSelectElement>(".curve-key");
    sel.innerHTML = [...keys].map((k) => `<option${k === curveKey ? " selected" : ""}>${esc(k)}</option>`).join("");
    const rows = table.rows.filter((r) => chosen.has(rowId(r)));
    $(".curves-error").innerHTML = "";
    if (!rows.length) {
      chart?.destroy();
      chart = null;
      $(".curve-chart").innerHTML = `<p class="empty">tick rows of the table to plot them</p>`;
      return;
    }
    try {
      const bands = await Promise.all(rows.map(async (r) => meanStd(await Promise.all(r.runs.map((id) => runSeries(id, curveKey))))));
      if (my !== gen) return;
      const xs: number[][] = [];
      const ys: number[][] = [];
      const lines: LineSpec[] = [];
      const fills: [number, number][] = [];
      bands.forEach((b, j) => {
        const color = PALETTE[j % PALETTE.length];
        const label = rowLabel(rows[j]);
        xs.push(b.x, b.x, b.x); // a single run's band is NaN (no spread): nothing is drawn
        ys.push(b.mean, b.mean.map((m, i) => m + b.std[i]), b.mean.map((m, i) => m - b.std[i]));
        lines.push({ label, color }, { label: `${label} +std`, color, edge: true }, { label: `${label} −std`, color, edge: true });
        fills.push([3 * j + 2, 3 * j + 3]);
      });
      const data = align(xs, ys);
      if (!data[0].length) {
        chart?.destroy();
        chart = null;
        $(".curve-chart").innerHTML = `<p class="empty">the selected runs reported no ${esc(curveKey)}</p>`;
        return;
      }
      $(".curve-chart").querySelector(".empty")?.remove();
      chart?.destroy();
      chart = new Chart($(".curve-chart"), { title: `${curveKey}: mean ± sample std over seeds`, xLabel: "step", lines, bands: fills, height: 320 });
      chart.setData(data);
      root.dataset.curvePoints = String(data[0].length);
    } catch (e) {
      $(".curves-error").innerHTML = errorBox(`learning curves: ${(e as ApiError).message}`);
    }
  }

  $("thead").addEventListener("click", (e) => {
    const th = (e.target as HTMLElement).closest<HTMLElement>("th[data-sort]");
    if (!th) return;
    const key = th.dataset.sort as CompareKey;
    sort = { key, desc: sort.key === key ? !sort.desc : false };
    drawTable();
  });
  $("tbody").addEventListener("change", (e) => {
    const t = e.target as HTMLInputElement;
    const tr = t.closest<HTMLElement>("tr[data-row]");
    if (!tr) return;
    if (t.checked) chosen.add(tr.dataset.row as string);
    else chosen.delete(tr.dataset.row as string);
    void drawCurves();
  });
  $(".curve-key").addEventListener("change", (e) => {
    curveKey = (e.target as HTMLSelectElement).value;
    void drawCurves();
  });
  $("form.pick").addEventListener("change", () => {
    groups = [...root.querySelectorAll<HTMLInputElement>('input[name="group"]:checked')].map((i) => i.value);
    setQuery("compare", groups.length ? `group=${groups.map(encodeURIComponent).join(",")}` : "");
    void loadTable();
  });

  void loadGroups();
  void loadTable();
  return () => {
    gen++;
    chart?.destroy();
  };
}
