/**
 * The metric catalogue the server serves (GET /api/metrics/catalogue, april.metrics.CATALOGUE): each
 * key's label, unit, display scale and direction. The page reads labels and units from here; keys are
 * typed by the generated `MetricKey` union, so a key constant the server does not know fails to compile.
 */

import { get } from "./api";
import { fmtNum } from "./format";
import type { MetricCatalogue, MetricInfo, MetricKey } from "./types";

let loading: Promise<Catalogue> | null = null;

/** The catalogue, fetched once per page load (a failed fetch is retried on the next call). */
export function loadCatalogue(): Promise<Catalogue> {
  loading ??= get<MetricCatalogue>("/api/metrics/catalogue").then(
    (c) => new Catalogue(c.metrics),
    (e) => {
      loading = null;
      throw e;
    },
  );
  return loading;
}

export class Catalogue {
  readonly byKey: ReadonlyMap<string, MetricInfo>;

  constructor(readonly metrics: MetricInfo[]) {
    this.byKey = new Map(metrics.map((m) => [m.key, m]));
  }

  info(key: string): MetricInfo | undefined {
    return this.byKey.get(key);
  }

  /** "wall time (s)", "perceived gripper x error (cm)"; an unknown key reads as itself. */
  label(key: string): string {
    const m = this.byKey.get(key);
    if (!m) return key;
    return m.unit ? `${m.label} (${m.unit})` : m.label;
  }

  /** The header tooltip: what the metric is, which way is better, and its key. */
  describe(key: string): string {
    const m = this.byKey.get(key);
    if (!m) return key;
    const dir = m.lower_is_better === null ? "" : m.lower_is_better ? " Lower is better." : " Higher is better.";
    return `${m.description}${dir} (${m.key})`;
  }

  /** The value as shown: times the scale (m → cm, fraction → %), `digits` significant figures. */
  show(key: string, v: number | null | undefined, digits = 3): string {
    if (v === null || v === undefined || !Number.isFinite(v)) return "–";
    return fmtNum(v * (this.byKey.get(key)?.scale ?? 1), digits);
  }

  /** The final metrics (one point per run), in the catalogue's order (headline ones first). */
  finals(): MetricInfo[] {
    return this.metrics.filter((m) => m.final);
  }

  /** Keys offered as learning curves: the catalogue's curve metrics first, then every other series. */
  curveKeys(): MetricKey[] {
    const series = this.metrics.filter((m) => !m.final);
    return [...series.filter((m) => m.curve), ...series.filter((m) => !m.curve)].map((m) => m.key);
  }

  /** Whether `a` beats `b` for this key (null: the catalogue says neither direction is better). */
  better(key: string, a: number, b: number): boolean | null {
    const lower = this.byKey.get(key)?.lower_is_better;
    if (lower === null || lower === undefined) return null;
    return lower ? a < b : a > b;
  }
}
