/**
 * A run's metric store for the Run page: series by key from GET /api/runs/{id}/metrics, live points
 * from `metrics` events appended in place, keys grouped into chart sections by their prefix
 * (`gp/`, `rl/`, `perception/`, `eval/`, `budget/`; `final/` are single numbers, shown as a table).
 */

import { appendPoints, emptySeries, type Series, smooth } from "./series";
import type { MetricsPage } from "./types";

export const SECTION_ORDER = ["eval", "rl", "perception", "gp", "budget"];

export class MetricStore {
  readonly series = new Map<string, Series>();
  lastStep: number | null = null;
  /** keys changed since the last call of takeDirty() */
  private dirty = new Set<string>();

  loadPage(page: MetricsPage): void {
    // a null value (NaN or inf reported) stays null: the chart draws a gap there
    for (const [key, s] of Object.entries(page.series)) this.add(key, s.steps, s.values as number[], s.wall_time);
    if (page.last_step !== null && (this.lastStep === null || page.last_step > this.lastStep)) this.lastStep = page.last_step;
  }

  /** Points as a `metrics` event carries them: [key, step, value, wall_time]. */
  addPoints(points: [string, number, number, number][]): void {
    const by = new Map<string, [number[], number[], number[]]>();
    for (const [k, st, v, t] of points) {
      let b = by.get(k);
      if (!b) by.set(k, (b = [[], [], []]));
      b[0].push(st);
      b[1].push(v);
      b[2].push(t);
      if (this.lastStep === null || st > this.lastStep) this.lastStep = st;
    }
    for (const [k, [st, v, t]] of by) this.add(k, st, v, t);
  }

  private add(key: string, steps: number[], values: number[], times: number[]): void {
    let s = this.series.get(key);
    if (!s) this.series.set(key, (s = emptySeries()));
    appendPoints(s, steps, values, times);
    this.dirty.add(key);
  }

  /** The smallest last step over the keys: reading `since_step` from it misses no key's points
   * (keys report on their own steps; repeats are merged by step). */
  sinceStep(): number | null {
    let m: number | null = null;
    for (const s of this.series.values()) {
      const last = s.step[s.step.length - 1];
      if (last !== undefined && (m === null || last < m)) m = last;
    }
    return m;
  }

  takeDirty(): string[] {
    const d = [...this.dirty];
    this.dirty.clear();
    return d;
  }

  /** The earliest wall time over all series (the origin of the wall-time axis). */
  t0(): number {
    let t = Infinity;
    for (const s of this.series.values()) for (const x of s.t) if (Number.isFinite(x) && x < t) t = x;
    return Number.isFinite(t) ? t : 0;
  }
}

/** Chart sections: prefix → keys (sorted), in SECTION_ORDER then alphabetical; `final/` left out. */
export function sections(keys: Iterable<string>): [string, string[]][] {
  const by = new Map<string, string[]>();
  for (const k of keys) {
    const prefix = k.includes("/") ? k.split("/")[0] : "other";
    if (prefix === "final") continue;
    if (!by.has(prefix)) by.set(prefix, []);
    by.get(prefix)?.push(k);
  }
  const rank = (p: string) => {
    const i = SECTION_ORDER.indexOf(p);
    return i < 0 ? SECTION_ORDER.length : i;
  };
  return [...by.entries()]
    .sort(([a], [b]) => rank(a) - rank(b) || a.localeCompare(b))
    .map(([p, ks]) => [p, ks.sort()]);
}

/** (x, y) of one series for a chart: x = step or seconds since t0; y smoothed with weight w. */
export function chartData(s: Series, xAxis: "step" | "wall", t0: number, w: number): [number[], number[]] {
  const x = xAxis === "step" ? s.step.slice() : s.t.map((t) => t - t0);
  return [x, smooth(s.value, w)];
}
