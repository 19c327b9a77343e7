/**
 * The Compare page's table handling: rows of GET /api/compare (one per (env, RL input, n, m, ω),
 * aggregated over seeds; per group when several are asked for), our/paper ratio, sorting, the best
 * row per metric and the best evaluation step of a curve (the catalogue says which way is better).
 * The shapes are the server's (types.ts → generated api_types.ts).
 */

import type { Catalogue } from "./catalogue";
import { FINAL_LEN, FINAL_SUCCESS } from "./runs_model";
import type { CompareRow, CompareTable, Sensitivity, Stat } from "./types";

export type { CompareRow, CompareTable, Stat };

/** A table cell: `mean [lo, hi]`; one run shows no spread (never "± 0"). `scale` 100 shows percents. */
export function fmtInterval(s: Stat | undefined, digits = 2, scale = 1): string {
  if (!s) return "–";
  const f = (v: number) => (v * scale).toFixed(digits);
  const unit = scale === 100 ? "%" : "";
  if (s.count < 2 || s.ci_low === null || s.ci_low === undefined || s.ci_high === null || s.ci_high === undefined) {
    return `${f(s.mean)}${unit} (${s.count} seed${s.count === 1 ? "" : "s"}: no spread)`;
  }
  return `${f(s.mean)}${unit} [${f(s.ci_low)}, ${f(s.ci_high)}]`;
}

/** A metric cell without an interval (metrics other than the headline two): `mean ± std`, or the
 * mean alone with one seed (no spread, never "± 0"). */
export function fmtMean(s: Stat | undefined, digits = 2, scale = 1): string {
  if (!s) return "–";
  const f = (v: number) => (v * scale).toFixed(digits);
  const unit = scale === 100 ? "%" : "";
  if (s.std === null || s.count < 2) return `${f(s.mean)}${unit} (${s.count} seed${s.count === 1 ? "" : "s"}: no spread)`;
  return `${f(s.mean)}${unit} ± ${f(s.std)}`;
}

/** The cell's tooltip: the std and how the interval was made. */
export function intervalNote(s: Stat | undefined): string {
  if (!s) return "";
  if (s.std === null || s.count < 2) return "one seed: no spread or interval can be measured";
  if (s.ci_low === null || s.ci_low === undefined) return `std ${s.std.toFixed(3)} (sample, over ${s.count} seeds)`;
  const over = s.ci_episodes ? `seeds × ${s.ci_episodes} test episodes` : "seeds";
  return `std ${s.std.toFixed(3)} (sample, over ${s.count} seeds); 95% bootstrap interval over ${over}`;
}

/** A sortable column: a fixed one, or `metric:<key>` for a final metric's mean. */
export type CompareKey = "group" | "env" | "input" | "n" | "m" | "omega" | "count" | "len" | "success" | "paper" | "ratio" | `metric:${string}`;

/** Our mean average episode length over the paper's (1 = the paper's figure; lower is better). */
export function ratio(r: CompareRow): number | null {
  const ours = r.metrics[FINAL_LEN]?.mean;
  if (ours === undefined || !r.paper_avg_len) return null;
  return ours / r.paper_avg_len;
}

export function rowLabel(r: CompareRow): string {
  const cfg = r.input === "gt" ? "" : ` n=${r.n} m=${r.m} ω=${r.omega}`;
  return `${r.group ? `${r.group}: ` : ""}${r.env} ${r.input}${cfg}`;
}

/** A stable id for a row (group + key), used for selection. */
export function rowId(r: CompareRow): string {
  return JSON.stringify([r.group ?? "", r.env, r.input, r.n, r.m, r.omega]);
}

/** The row's runs as `#id name` pairs (ids and names in the server's order). */
export function runRefs(r: CompareRow): { id: number; name: string }[] {
  return r.runs.map((id, i) => ({ id, name: r.run_names[i] ?? "" }));
}

const GET: Record<string, (r: CompareRow) => string | number | null> = {
  group: (r) => r.group ?? "",
  env: (r) => r.env,
  input: (r) => r.input,
  n: (r) => r.n,
  m: (r) => r.m,
  omega: (r) => r.omega,
  count: (r) => r.runs.length,
  len: (r) => r.metrics[FINAL_LEN]?.mean ?? null,
  success: (r) => r.metrics[FINAL_SUCCESS]?.mean ?? null,
  paper: (r) => r.paper_avg_len,
  ratio,
};

function getter(key: CompareKey): (r: CompareRow) => string | number | null {
  if (key.startsWith("metric:")) {
    const k = key.slice("metric:".length);
    return (r) => r.metrics[k]?.mean ?? null;
  }
  return GET[key];
}

/** Sort a copy by a column; nulls last; ties keep the server's (paper) order. */
export function sortRows(rows: CompareRow[], key: CompareKey | null, desc: boolean): CompareRow[] {
  if (!key) return rows.slice();
  const get = getter(key);
  const sign = desc ? -1 : 1;
  return rows
    .map((r, i) => [get(r), i, r] as const)
    .sort(([a, ia], [b, ib]) => {
      if (a === null && b === null) return ia - ib;
      if (a === null) return 1;
      if (b === null) return -1;
      return a < b ? -sign : a > b ? sign : ia - ib;
    })
    .map(([, , r]) => r);
}

/**
 * The rows with the best mean of `key` (ties: all of them), by the catalogue's direction; empty when
 * the metric has no better direction, or fewer than two rows have it (nothing to beat).
 */
export function bestRows(rows: CompareRow[], key: string, cat: Catalogue): Set<string> {
  const have = rows.filter((r) => Number.isFinite(r.metrics[key]?.mean));
  const lower = cat.info(key)?.lower_is_better;
  if (have.length < 2 || lower === null || lower === undefined) return new Set();
  const means = have.map((r) => r.metrics[key].mean);
  const best = lower ? Math.min(...means) : Math.max(...means);
  if (means.every((m) => m === best)) return new Set(); // all equal: no row is best
  return new Set(have.filter((r) => r.metrics[key].mean === best).map(rowId));
}

/** The index of the best finite value of a curve (first on ties), or -1 (no direction, no value). */
export function bestIndex(values: number[], lowerIsBetter: boolean | null | undefined): number {
  if (lowerIsBetter === null || lowerIsBetter === undefined) return -1;
  let best = -1;
  values.forEach((v, i) => {
    if (!Number.isFinite(v)) return;
    if (best < 0 || (lowerIsBetter ? v < values[best] : v > values[best])) best = i;
  });
  return best;
}

/** GET /api/compare for these groups (one repeated `group` each: rows stay per group) or run ids. */
export function compareUrl(groups: string[], ids: number[] | string[] = [], format?: "csv"): string {
  const sp = new URLSearchParams();
  if (ids.length) sp.set("ids", ids.join(","));
  else for (const g of groups) sp.append("group", g);
  if (format) sp.set("format", format);
  const q = sp.toString();
  return q ? `/api/compare?${q}` : "/api/compare";
}

/** GET /api/sweeps/{group}/sensitivity (the group's slashes stay path separators the server reads back). */
export function sensitivityUrl(group: string, metric: string, x: string): string {
  const path = group.split("/").map(encodeURIComponent).join("/");
  return `/api/sweeps/${path}/sensitivity?${new URLSearchParams({ metric, x }).toString()}`;
}

/**
 * The ω axis: ticks at the ω values swept (every line's, sorted) and a symmetric-log scale linear
 * within half the smallest ω above 0, so 0, 0.1, 0.25 … 4 spread evenly instead of bunching left.
 */
export function omegaAxis(s: Sensitivity): { ticks: number[]; asinh: number } {
  const ticks = [...new Set(s.lines.flatMap((l) => l.points.map((p) => p.x)))].sort((a, b) => a - b);
  const positive = ticks.filter((x) => x > 0);
  return { ticks, asinh: positive.length ? positive[0] / 2 : 1 };
}
