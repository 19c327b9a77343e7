/**
 * Metric series handling for the charts: columnar series, appending live points, smoothing, and
 * mean ± std across seeds on a common step axis (the Compare page's overlaid curves).
 */

export interface Series {
  step: number[];
  value: number[];
  t: number[]; // wall time, epoch seconds (NaN when unknown)
}

export function emptySeries(): Series {
  return { step: [], value: [], t: [] };
}

/**
 * Append points keeping the series sorted by step; a point at an already-seen step replaces the old
 * one (a resumed run re-reports steps). Returns the number of points that were new.
 */
export function appendPoints(s: Series, steps: number[], values: number[], times?: number[]): number {
  let added = 0;
  for (let i = 0; i < steps.length; i++) {
    const st = steps[i];
    const v = values[i];
    const tt = times?.[i] ?? Number.NaN;
    const last = s.step.length - 1;
    if (last < 0 || st > s.step[last]) {
      s.step.push(st);
      s.value.push(v);
      s.t.push(tt);
      added++;
      continue;
    }
    // out of order: binary search for the slot
    let lo = 0;
    let hi = s.step.length;
    while (lo < hi) {
      const mid = (lo + hi) >> 1;
      if (s.step[mid] < st) lo = mid + 1;
      else hi = mid;
    }
    if (s.step[lo] === st) {
      s.value[lo] = v;
      s.t[lo] = tt;
    } else {
      s.step.splice(lo, 0, st);
      s.value.splice(lo, 0, v);
      s.t.splice(lo, 0, tt);
      added++;
    }
  }
  return added;
}

/**
 * Debiased exponential moving average (as TensorBoard's smoothing slider): weight w in [0, 1);
 * w = 0 returns the values unchanged. Non-finite values pass through and do not poison the average.
 */
export function smooth(values: number[], w: number): number[] {
  if (!(w > 0)) return values.slice();
  const out = new Array<number>(values.length);
  let acc = 0;
  let norm = 0;
  for (let i = 0; i < values.length; i++) {
    const v = values[i];
    if (!Number.isFinite(v)) {
      out[i] = v;
      continue;
    }
    acc = acc * w + (1 - w) * v;
    norm = norm * w + (1 - w);
    out[i] = acc / norm;
  }
  return out;
}

export interface Band {
  x: number[];
  mean: number[];
  std: number[];
  count: number[];
}

/**
 * Mean and (population) std over several runs' series at each step any of them reported, using the
 * last value each run had at or before that step (runs log on slightly different steps). A step
 * counts only runs that had reported by then, so early steps are not biased by missing seeds.
 */
export function meanStd(series: Series[]): Band {
  const steps = Array.from(new Set(series.flatMap((s) => s.step))).sort((a, b) => a - b);
  const idx = series.map(() => -1);
  const band: Band = { x: steps, mean: [], std: [], count: [] };
  for (const st of steps) {
    let sum = 0;
    let sq = 0;
    let n = 0;
    series.forEach((s, j) => {
      while (idx[j] + 1 < s.step.length && s.step[idx[j] + 1] <= st) idx[j]++;
      if (idx[j] >= 0) {
        const v = s.value[idx[j]];
        if (Number.isFinite(v)) {
          sum += v;
          sq += v * v;
          n++;
        }
      }
    });
    const mean = n ? sum / n : Number.NaN;
    band.mean.push(mean);
    // sample std (ddof = 1, as april.stats and the table); one run: no spread (NaN, not 0)
    band.std.push(n > 1 ? Math.sqrt(Math.max((sq - n * mean * mean) / (n - 1), 0)) : Number.NaN);
    band.count.push(n);
  }
  return band;
}

/**
 * Several (x, y) series → uPlot's aligned data: one sorted x array (the union) and, per series, a
 * y array with null where that series has no point at that x.
 */
export function align(xs: number[][], ys: number[][]): [number[], ...(number | null)[][]] {
  const all = Array.from(new Set(xs.flat())).sort((a, b) => a - b);
  const pos = new Map(all.map((x, i) => [x, i]));
  const cols = ys.map((y, j) => {
    const col = new Array<number | null>(all.length).fill(null);
    xs[j].forEach((x, i) => {
      const v = y[i];
      col[pos.get(x) as number] = Number.isFinite(v) ? v : null;
    });
    return col;
  });
  return [all, ...cols];
}

/** An x range that is the data's span, widened around a single value. */
export function spanOf(_u: unknown, lo: number, hi: number): [number, number] {
  if (lo !== hi) return [lo, hi];
  const pad = Math.max(Math.abs(lo), 1) / 2;
  return [lo - pad, hi + pad];
}
