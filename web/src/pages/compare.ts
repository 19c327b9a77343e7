/**
 * Compare page: one GET /api/compare for the chosen groups (from GET /api/groups) or for the ids
 * selected on the Runs page: rows by (group, env, RL input, n, m, ω) with each final metric's mean over
 * seeds (the headline two with their 95% interval, april.stats via the API; one seed shows no spread),
 * the runs by id and name, the paper's figure and our/paper ratio; ★ marks the best row per metric
 * (the catalogue says whether lower or higher is better). Labels, units and header tooltips come from
 * GET /api/metrics/catalogue. Sortable; the server's CSV; the sensitivity view of a chosen group
 * (compare_sensitivity.ts); overlaid learning curves of the selected rows (mean over the row's runs
 * with a ±1 sample-std band, none for a single run) and each row's best evaluation step.
 */

import { type ApiError, get, withQuery } from "../api";
import { type Catalogue, loadCatalogue } from "../catalogue";
import { Chart, type LineSpec, PALETTE } from "../chart";
import {
  bestIndex,
  bestRows,
  type CompareKey,
  type CompareRow,
  type CompareTable,
  compareUrl,
  fmtInterval,
  fmtMean,
  intervalNote,
  ratio,
  rowId,
  rowLabel,
  runRefs,
  sortRows,
} from "../compare_model";
import { mountSensitivity, type SensitivityState } from "../compare_sensitivity";
import { esc } from "../dom";
import { fmtNum } from "../format";
import type { Route } from "../router";
import { FINAL_LEN, FINAL_SUCCESS } from "../runs_model";
import { align, meanStd, type Series } from "../series";
import { errorBox } from "../shared";
import type { GroupInfo, MetricsPage, SensitivityX } from "../types";

const MAX_CURVES = 8;
const INTERVAL_KEYS: ReadonlySet<string> = new Set([FINAL_LEN, FINAL_SUCCESS]); // the API's intervals

/** The fixed columns: key, header, tooltip. Metric columns come from the table and the catalogue. */
const HEAD: [CompareKey, string, string][] = [
  ["group", "group", "The run group (sweep) the row's runs belong to."],
  ["env", "env", "The Fetch task: reach, or reach_obstacle (a box in the way)."],
  ["input", "RL input", "What the policy acts on: gt the true state s̄; perceived the auto-encoder's m conditioned latents; latent all n latents."],
  ["n", "n", "Latent dimensions of the auto-encoder."],
  ["m", "m", "Latent dimensions conditioned on the state s̄ (the rest, n − m, are free)."],
  ["omega", "ω", "Weight ω of the conditioning loss L_c in L = L_r + ω·L_c."],
  ["count", "runs", "The succeeded runs (one per seed) the row aggregates: #id and name."],
];
const TAIL: [CompareKey, string, string][] = [
  ["paper", "paper", "The paper's average episode length for this setting (its table number beside it)."],
  ["ratio", "ours / paper", "Our mean average episode length over the paper's: 1 is the paper's figure, below 1 better."],
];

export function mountCompare(root: HTMLElement, route: Route): () => void {
  let groups = (route.query.get("group") ?? "").split(",").filter(Boolean);
  const ids = (route.query.get("ids") ?? "").split(",").filter((x) => /^\d+$/.test(x));
  let table: CompareTable = { rows: [], metrics: [], claims: [] };
  let sort: { key: CompareKey | null; desc: boolean } = { key: null, desc: false };
  const chosen = new Set<string>();
  let curveKey = route.query.get("metric") ?? "eval/avg_len";
  let sens: SensitivityState = {
    group: route.query.get("sens") ?? "",
    metric: route.query.get("smetric") ?? FINAL_LEN,
    x: (route.query.get("sx") === "n_minus_m" ? "n_minus_m" : "omega") as SensitivityX,
  };
  let chart: Chart | null = null;
  let cat: Catalogue | null = null;
  let unmountSens: (() => void) | null = null;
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
      <p class="sub">Average episode length: actions to success, 50 on failure (lower is better). Each cell: the mean over seeds; the episode length and success rate with [their 95% bootstrap interval] (over seeds × test episodes where the runs stored them), the others ± their sample std (hover for the std); one seed shows no spread. ★ marks the best row of a column. Ratio = ours / paper. Monitoring curves (eval/*) act on each run's test-time input on the validation resets. Hover a header for what it is.</p>
      <section class="claims" aria-labelledby="h-claims" hidden></section>
      <section class="sensitivity-view curves" aria-labelledby="h-sens" hidden></section>
      <section class="curves" aria-labelledby="h-curves">
        <div class="section-head"><h2 id="h-curves">Learning curves</h2>
          <label>metric <select class="curve-key"></select></label>
        </div>
        <div class="curves-error"></div>
        <div class="curve-chart"></div>
        <ul class="best-steps sub"></ul>
      </section>
    </section>`;
  const $ = <T extends Element>(sel: string) => root.querySelector(sel) as T;

  function writeQuery(): void {
    const sp = new URLSearchParams();
    if (groups.length) sp.set("group", groups.join(","));
    if (ids.length) sp.set("ids", ids.join(","));
    if (sens.group && groups.includes(sens.group)) {
      sp.set("sens", sens.group);
      sp.set("smetric", sens.metric);
      sp.set("sx", sens.x);
    }
    const next = `#/compare${sp.toString() ? `?${sp.toString()}` : ""}`;
    if (location.hash !== next) history.replaceState(null, "", next);
  }

  /** The final metrics the table has, in the catalogue's order, then any it does not know. */
  function metricKeys(): string[] {
    const known = cat ? cat.finals().map((m) => m.key as string) : [FINAL_LEN, FINAL_SUCCESS];
    return [...known.filter((k) => table.metrics.includes(k)), ...table.metrics.filter((k) => !known.includes(k))];
  }

  function th(key: CompareKey, label: string, tip: string): string {
    const s = sort.key === key ? (sort.desc ? "descending" : "ascending") : "none";
    return `<th scope="col" data-sort="${esc(key)}" aria-sort="${s}" title="${esc(tip)}"><button type="button">${esc(label)}</button></th>`;
  }

  function metricCell(r: CompareRow, key: string, best: Set<string>): string {
    const s = r.metrics[key];
    const info = cat?.info(key);
    const scale = info?.scale ?? 1;
    const digits = scale === 100 ? 0 : 2;
    const text = INTERVAL_KEYS.has(key) ? fmtInterval(s, digits, scale) : fmtMean(s, digits, scale);
    const isBest = best.has(rowId(r));
    const dir = info?.lower_is_better ? "lowest" : "highest";
    const mark = isBest ? `<span class="best-mark" title="best of these rows (${dir} ${esc(info?.label ?? key)})" aria-label="best">★</span> ` : "";
    return `<td class="num${isBest ? " best" : ""}" data-metric="${esc(key)}" title="${esc(intervalNote(s))}">${mark}${esc(text)}</td>`;
  }

  function drawTable(): void {
    const showGroup = table.rows.some((r) => r.group);
    const keys = metricKeys();
    const head = HEAD.filter(([k]) => k !== "group" || showGroup);
    const metricHead = keys.map((k) => th(`metric:${k}`, cat ? cat.label(k) : k, `${cat ? cat.describe(k) : k} Mean over seeds.`));
    $("thead").innerHTML =
      `<tr><th scope="col" title="Tick to plot the row's learning curves"><span class="sr-only">plot</span></th>` +
      head.map(([k, l, t]) => th(k, l, t)).join("") +
      metricHead.join("") +
      TAIL.map(([k, l, t]) => th(k, l, t)).join("") +
      `</tr>`;
    const best = new Map(keys.map((k) => [k, cat ? bestRows(table.rows, k, cat) : new Set<string>()]));
    const rows = sortRows(table.rows, sort.key, sort.desc);
    $("tbody").innerHTML = rows.length
      ? rows
          .map((r) => {
            const q = ratio(r);
            const idr = rowId(r);
            const refs = runRefs(r)
              .map(({ id, name }) => `<a href="#/runs/${id}">#${id}</a> <span class="run-name">${esc(name)}</span>`)
              .join("<br>");
            return (
              `<tr data-row="${esc(idr)}">` +
              `<td><input type="checkbox" aria-label="plot ${esc(rowLabel(r))}" ${chosen.has(idr) ? "checked" : ""}></td>` +
              (showGroup ? `<td>${esc(r.group ?? "")}</td>` : "") +
              `<td>${esc(r.env)}</td><td>${esc(r.input)}</td><td class="num">${fmtNum(r.n)}</td><td class="num">${fmtNum(r.m)}</td>` +
              `<td class="num">${fmtNum(r.omega)}</td>` +
              `<td class="runs-cell" title="seeds ${esc(r.seeds.join(", "))}"><span class="count">${r.runs.length}</span>: ${refs}</td>` +
              keys.map((k) => metricCell(r, k, best.get(k) ?? new Set())).join("") +
              `<td class="num">${r.paper_avg_len === null ? "–" : `${fmtNum(r.paper_avg_len, 4)} <span class="sub">T${r.paper_table}</span>`}</td>` +
              `<td class="num ${q === null ? "" : q <= 1 ? "good" : "bad"}">${q === null ? "–" : fmtNum(q, 3)}</td></tr>`
            );
          })
          .join("")
      : `<tr><td colspan="${head.length + keys.length + TAIL.length + 1}" class="empty">No succeeded runs ${groups.length || ids.length ? "in this selection" : "yet"}.</td></tr>`;
  }

  /** The table groups' claims, judged by the results files' rule (the API calls april.stats). */
  function drawClaims(): void {
    const el = $<HTMLElement>(".claims");
    const claims = table.claims ?? [];
    el.hidden = !claims.length;
    el.innerHTML = claims.length
      ? `<h2 id="h-claims">Claims</h2>
        <p class="sub">Each ordering the group's table states, judged as <code>april reproduce</code> judges it: the paired difference A − B of the seeds' average lengths, its 95% interval (${esc(claims[0].method)}), P(A beats B) over pairs of seeds. <b>holds</b>: the interval lies below 0; <b>reversed</b>: above; <b>too few seeds</b>: under 5, no verdict.</p>
        <table class="claims-table"><thead><tr><th scope="col">group</th><th scope="col">claim</th><th scope="col">seeds</th><th scope="col">diff [95%]</th><th scope="col">P(A better)</th><th scope="col">verdict</th></tr></thead><tbody>` +
        claims
          .map(
            (c) =>
              `<tr data-claim="${esc(c.claim)}"><td>${esc(c.group ?? "")}</td><td>${esc(c.claim)}</td><td class="num">${c.seeds}</td>` +
              `<td class="num">${esc(fmtNum(c.diff, 3))} ${c.ci_low === null || c.ci_high === null ? "" : `[${esc(fmtNum(c.ci_low, 3))}, ${esc(fmtNum(c.ci_high, 3))}]`}</td>` +
              `<td class="num">${esc(fmtNum(c.p_improve, 2))}</td><td class="verdict"><b>${esc(c.verdict)}</b></td></tr>`,
          )
          .join("") +
        `</tbody></table>`
      : "";
  }

  function csvLinks(): void {
    const href = compareUrl(groups, ids, "csv");
    const name = csvName(groups, ids);
    $(".csv-links").innerHTML = `<a class="button csv" href="${esc(href)}" download="${esc(name)}">CSV: ${esc(name)}</a>`;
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
        ? all
            .map(
              (g) =>
                `<span class="group-pick"><label><input type="checkbox" name="group" value="${esc(g)}" ${groups.includes(g) ? "checked" : ""}> ${esc(g)}${note(g)}</label>` +
                ` <button type="button" class="small sens-open" data-group="${esc(g)}" title="Plot a final metric of ${esc(g)} against ω or n − m">sensitivity</button></span>`,
            )
            .join("")
        : `<p class="empty">no groups yet (runs launched with a group name or as a sweep appear here)</p>`;
    } catch (e) {
      $(".group-list").innerHTML = errorBox(`groups: ${(e as ApiError).message}`);
    }
  }

  async function ensureCatalogue(): Promise<Catalogue | null> {
    if (cat) return cat;
    try {
      cat = await loadCatalogue();
    } catch (e) {
      $(".compare-error").innerHTML = errorBox(`metric catalogue: ${(e as ApiError).message} (raw keys shown)`);
    }
    return cat;
  }

  function drawSensitivity(): void {
    unmountSens?.();
    unmountSens = null;
    const el = $<HTMLElement>(".sensitivity-view");
    if (!cat || !sens.group || !groups.includes(sens.group)) {
      el.hidden = true;
      el.innerHTML = "";
      return;
    }
    el.hidden = false;
    unmountSens = mountSensitivity(el, groups, cat, sens, (s) => {
      sens = s;
      writeQuery();
    });
  }

  async function loadTable(): Promise<void> {
    const my = ++gen;
    $(".compare-error").innerHTML = "";
    try {
      const [t] = await Promise.all([get<CompareTable>(compareUrl(groups, ids)), ensureCatalogue()]);
      if (my !== gen) return;
      table = t;
      chosen.clear();
      for (const r of table.rows.slice(0, MAX_CURVES)) chosen.add(rowId(r));
      drawTable();
      drawClaims();
      csvLinks();
      drawSensitivity();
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
    // a null value (NaN or inf reported) reads as NaN: meanStd skips it
    const s: Series = w ? { step: w.steps, value: w.values.map((v) => v ?? Number.NaN), t: w.wall_time } : { step: [], value: [], t: [] };
    seriesCache.set(ck, s);
    return s;
  }

  async function drawCurves(): Promise<void> {
    const my = gen;
    const keys = cat ? cat.curveKeys() : [curveKey];
    const sel = $<HTMLSelectElement>(".curve-key");
    sel.innerHTML = keys
      .map((k) => `<option value="${esc(k)}"${k === curveKey ? " selected" : ""} title="${esc(cat?.describe(k) ?? k)}">${esc(cat?.label(k) ?? k)}</option>`)
      .join("");
    const rows = table.rows.filter((r) => chosen.has(rowId(r)));
    $(".curves-error").innerHTML = "";
    $(".best-steps").innerHTML = "";
    if (!rows.length) {
      chart?.destroy();
      chart = null;
      $(".curve-chart").innerHTML = `<p class="empty">tick rows of the table to plot them</p>`;
      return;
    }
    const info = cat?.info(curveKey);
    const scale = info?.scale ?? 1;
    const label = cat?.label(curveKey) ?? curveKey;
    try {
      const bands = await Promise.all(rows.map(async (r) => meanStd(await Promise.all(r.runs.map((id) => runSeries(id, curveKey))))));
      if (my !== gen) return;
      const xs: number[][] = [];
      const ys: number[][] = [];
      const lines: LineSpec[] = [];
      const fills: [number, number][] = [];
      const bestSteps: string[] = [];
      bands.forEach((b, j) => {
        const color = PALETTE[j % PALETTE.length];
        const name = rowLabel(rows[j]);
        const mean = b.mean.map((m) => m * scale);
        xs.push(b.x, b.x, b.x); // a single run's band is NaN (no spread): nothing is drawn
        ys.push(mean, mean.map((m, i) => m + b.std[i] * scale), mean.map((m, i) => m - b.std[i] * scale));
        lines.push({ label: name, color }, { label: `${name} +std`, color, edge: true }, { label: `${name} −std`, color, edge: true });
        fills.push([3 * j + 2, 3 * j + 3]);
        const i = bestIndex(b.mean, info?.lower_is_better);
        if (i >= 0)
          bestSteps.push(
            `<li data-row="${esc(rowId(rows[j]))}" data-step="${b.x[i]}"><span class="swatch" style="background:${color}"></span>${esc(name)}: best at step <b>${fmtNum(b.x[i])}</b> — ${esc(cat?.show(curveKey, b.mean[i]) ?? fmtNum(b.mean[i]))}${info?.unit ? ` ${esc(info.unit)}` : ""}</li>`,
          );
      });
      const data = align(xs, ys);
      if (!data[0].length) {
        chart?.destroy();
        chart = null;
        $(".curve-chart").innerHTML = `<p class="empty">the selected runs reported no ${esc(label)}</p>`;
        return;
      }
      $(".curve-chart").querySelector(".empty")?.remove();
      chart?.destroy();
      const dir = info?.lower_is_better === true ? "lower is better" : info?.lower_is_better === false ? "higher is better" : "";
      chart = new Chart($(".curve-chart"), {
        title: `${label}: mean ± sample std over seeds${dir ? ` (${dir})` : ""}`,
        xLabel: "step",
        lines,
        bands: fills,
        height: 320,
        integerX: true,
      });
      chart.setData(data);
      $(".best-steps").innerHTML = bestSteps.join("");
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
    writeQuery();
    void loadTable();
  });
  $("form.pick").addEventListener("click", (e) => {
    const b = (e.target as HTMLElement).closest<HTMLButtonElement>("button.sens-open");
    if (!b) return;
    const g = b.dataset.group as string;
    sens = { ...sens, group: g };
    if (!groups.includes(g)) {
      groups = [...groups, g];
      const box = root.querySelector<HTMLInputElement>(`input[name="group"][value="${CSS.escape(g)}"]`);
      if (box) box.checked = true;
    }
    writeQuery();
    void loadTable().then(() => $(".sensitivity-view").scrollIntoView({ block: "start" }));
  });

  void loadGroups();
  void loadTable();
  return () => {
    gen++;
    chart?.destroy();
    unmountSens?.();
  };
}

/** The CSV's file name, as the server's Content-Disposition gives it (server/api/routes/compare.py's
 * csv_filename), so the link says the name the file is saved under. */
export function csvName(groups: string[], ids: (string | number)[]): string {
  const names = groups.flatMap((g) => g.split(",")).filter((g) => g.trim());
  const label = ids.length ? `ids-${ids.map(Number).join("-")}` : names.length ? names.join("+") : "all";
  return `compare-${label.replace(/[^A-Za-z0-9_.+-]+/g, "_").slice(0, 120)}.csv`;
}
