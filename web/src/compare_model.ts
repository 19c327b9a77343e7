/**
 * The Compare page's table handling: rows of GET /api/compare (one per (env, RL input, n, m, ω),
 * aggregated over seeds; per group when several are asked for), our/paper ratio, sorting.
 */

import { FINAL_LEN, FINAL_SUCCESS } from "./runs_model";

/** One metric over a row's runs (server/compare.py, april.stats): std is the sample std (ddof = 1),
 * null with one run; ci_low/ci_high a 95% bootstrap interval (null with one run or for other metrics). */
export interface Stat {
  mean: number;
  std: number | null;
  count: number;
  ci_low?: number | null;
  ci_high?: number | null;
  ci_episodes?: number | null;
}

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

/** The cell's tooltip: the std and how the interval was made. */
export function intervalNote(s: Stat | undefined): string {
  if (!s) return "";
  if (s.std === null || s.count < 2) return "one seed: no spread or interval can be measured";
  const over = s.ci_episodes ? `seeds × ${s.ci_episodes} test episodes` : "seeds";
  return `std ${s.std.toFixed(3)} (sample, over ${s.count} seeds); 95% bootstrap interval over ${over}`;
}

export interface CompareRow {
  group?: string;
  env: string;
  input: string;
  n: number | null;
  m: number | null;
  omega: number | null;
  runs: number[];
  seeds: number[];
  metrics: Record<string, Stat>;
  paper_table: number | null;
  paper_avg_len: number | null;
}

export interface CompareTable {
  rows: CompareRow[];
  metrics: string[];
}

export type CompareKey = "group" | "env" | "input" | "n" | "m" | "omega" | "count" | "len" | "success" | "paper" | "ratio";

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

const GET: Record<CompareKey, (r: CompareRow) => string | number | null> = {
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

/** Sort a copy by a column; nulls last; ties keep the server's (paper) order. */
export function sortRows(rows: CompareRow[], key: CompareKey | null, desc: boolean): CompareRow[] {
  if (!key) return rows.slice();
  const get = GET[key];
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

/** GET /api/compare for these groups (one repeated `group` each: rows stay per group) or run ids. */
export function compareUrl(groups: string[], ids: number[] | string[] = [], format?: "csv"): string {
  const sp = new URLSearchParams();
  if (ids.length) sp.set("ids", ids.join(","));
  else for (const g of groups) sp.append("group", g);
  if (format) sp.set("format", format);
  const q = sp.toString();
  return q ? `/api/compare?${q}` : "/api/compare";
}
