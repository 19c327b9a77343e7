/**
 * The Runs table's data handling, kept free of the DOM so it is unit-tested: filters (which the
 * server also applies, as query parameters), client-side sorting, merging live events into rows,
 * and the derived cells (final episode length, success, duration).
 */

import { toDate } from "./format";
import { getPath } from "./schema";
import type { MetricKey, Run } from "./types";

/** The headline final metrics. Typed by the server's catalogue (`MetricKey`, generated): a key the
 * server does not know fails to compile; labels and units come from GET /api/metrics/catalogue. */
export const FINAL_LEN: MetricKey = "final/avg_len";
export const FINAL_SUCCESS: MetricKey = "final/success";

export interface RunFilter {
  status?: string;
  env?: string;
  group?: string;
  input?: string;
  n?: string;
  m?: string;
  omega?: string;
  /** any config field by dotted path, `a2c.lr=0.001` (the server's `param`; value read as JSON) */
  param?: string;
}

export const FILTER_KEYS: (keyof RunFilter)[] = ["status", "env", "group", "input", "n", "m", "omega", "param"];

/** `a2c.lr=0.001` → ["a2c.lr", 0.001]; null when it is not `path=value`. */
export function parseParam(text: string): [string, unknown] | null {
  const i = text.indexOf("=");
  if (i <= 0) return null;
  const raw = text.slice(i + 1).trim();
  let value: unknown = raw;
  try {
    value = JSON.parse(raw);
  } catch {
    /* a bare string */
  }
  return [text.slice(0, i).trim(), value];
}

export type SortKey =
  | "id"
  | "name"
  | "group"
  | "env"
  | "input"
  | "n"
  | "m"
  | "omega"
  | "seed"
  | "status"
  | "progress"
  | "final_len"
  | "final_success"
  | "started"
  | "duration";

export interface Sort {
  key: SortKey;
  desc: boolean;
}

export function finalLen(r: Run): number | null {
  return r.final?.[FINAL_LEN] ?? null;
}

export function finalSuccess(r: Run): number | null {
  return r.final?.[FINAL_SUCCESS] ?? null;
}

/** Seconds from start to finish, or to `now` for a run still going; null if it never started. */
export function duration(r: Run, now: number = Date.now()): number | null {
  const s = toDate(r.started_at);
  if (!s) return null;
  const f = toDate(r.finished_at);
  return ((f ? f.getTime() : now) - s.getTime()) / 1000;
}

const ACCESSORS: Record<SortKey, (r: Run) => string | number | null> = {
  id: (r) => r.id,
  name: (r) => r.name.toLowerCase(),
  group: (r) => r.group.toLowerCase(),
  env: (r) => r.env,
  input: (r) => r.input,
  n: (r) => r.n,
  m: (r) => r.m,
  omega: (r) => r.omega,
  seed: (r) => r.seed,
  status: (r) => r.status,
  progress: (r) => r.progress,
  final_len: finalLen,
  final_success: finalSuccess,
  started: (r) => toDate(r.started_at)?.getTime() ?? null,
  duration: (r) => duration(r),
};

/** Sort a copy; nulls always go last; ties break on id (newest first) so the order is stable. */
export function sortRuns(runs: Run[], sort: Sort): Run[] {
  const get = ACCESSORS[sort.key];
  const sign = sort.desc ? -1 : 1;
  return runs
    .map((r) => [get(r), r] as const)
    .sort(([a, ra], [b, rb]) => {
      if (a === null && b === null) return rb.id - ra.id;
      if (a === null) return 1;
      if (b === null) return -1;
      if (a < b) return -sign;
      if (a > b) return sign;
      return rb.id - ra.id;
    })
    .map(([, r]) => r);
}

/** Whether a run passes the filter (used for runs that arrive by SSE after the server filtered). */
export function matches(r: Run, f: RunFilter): boolean {
  if (f.status && r.status !== f.status) return false;
  if (f.env && r.env !== f.env) return false;
  if (f.group && r.group !== f.group) return false;
  if (f.input && r.input !== f.input) return false;
  if (f.n && r.n !== Number(f.n)) return false;
  if (f.m && r.m !== Number(f.m)) return false;
  if (f.omega && (r.omega === null || Math.abs(r.omega - Number(f.omega)) > 1e-9)) return false;
  if (f.param && r.config) {
    // a list item without its config (config=false) passed the server's param filter; configs never change
    const p = parseParam(f.param);
    if (p && JSON.stringify(getPath(r.config, p[0])) !== JSON.stringify(p[1])) return false;
  }
  return true;
}

/** The filter as query parameters for GET /api/runs. */
export function filterQuery(f: RunFilter): Record<string, string> {
  const q: Record<string, string> = {};
  for (const k of FILTER_KEYS) if (f[k]) q[k] = String(f[k]);
  return q;
}

const MERGED: (keyof Run)[] = [
  "status",
  "phase",
  "progress",
  "message",
  "error",
  "started_at",
  "finished_at",
  "final",
  "attempts",
  "cancel_requested",
  "executor",
];

/**
 * Merge a status/progress event's data into a copy of the run. Only fields the event carries
 * change. Returns null when the event says nothing new (so the row need not be redrawn).
 */
export function mergeEvent(r: Run, data: Record<string, unknown>): Run | null {
  let changed = false;
  const next = { ...r } as Record<string, unknown>;
  const src = (data.run && typeof data.run === "object" ? data.run : data) as Record<string, unknown>;
  for (const k of MERGED) {
    if (!(k in src)) continue;
    if (JSON.stringify(next[k]) !== JSON.stringify(src[k])) {
      next[k] = src[k];
      changed = true;
    }
  }
  if (typeof src.fraction === "number" && src.fraction !== r.progress) {
    next.progress = src.fraction;
    changed = true;
  }
  return changed ? (next as unknown as Run) : null;
}

/** Parse the Runs page's hash query (`#/runs?status=running&sort=-id`) into filter and sort. */
export function parseRunsQuery(q: URLSearchParams): { filter: RunFilter; sort: Sort } {
  const filter: RunFilter = {};
  for (const k of FILTER_KEYS) {
    const v = q.get(k);
    if (v) filter[k] = v;
  }
  const s = q.get("sort") ?? "-id";
  const key = s.replace(/^-/, "") as SortKey;
  return { filter, sort: { key: key in ACCESSORS ? key : "id", desc: s.startsWith("-") } };
}

export function runsQueryString(filter: RunFilter, sort: Sort): string {
  const sp = new URLSearchParams(filterQuery(filter));
  sp.set("sort", `${sort.desc ? "-" : ""}${sort.key}`);
  return sp.toString();
}
