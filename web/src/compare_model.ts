/**
 * The Compare page's table handling: rows of GET /api/compare (one per (env, RL input, n, m, ω),
 * aggregated over seeds; per group when several are asked for), our/paper ratio, sorting.
 */

import { FINAL_LEN, FINAL_SUCCESS } from "./runs_model";

export interface Stat {
  mean: number;
  std: number;
  count: number;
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
