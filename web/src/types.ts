/**
 * The API's shapes, by the names the page imports. Every REST shape is an alias into
 * `api_types.ts`, which `make types` (scripts/gen_types.py → openapi-typescript) generates from the
 * server's OpenAPI schema; tests/web/test_types.py fails when that file is stale. Do not re-type a
 * server model here: change server/models.py and run `make types`.
 */

import type { components } from "./api_types";

type Schemas = components["schemas"];

export type RunStatus = Schemas["RunStatus"];

export const STATUSES: RunStatus[] = ["queued", "running", "succeeded", "failed", "cancelled", "interrupted"];
export const ACTIVE: ReadonlySet<string> = new Set(["queued", "running", "interrupted"]);

/** GET /api/runs/{id}; `config` is null in lists asked for with `config=false` (the Runs page's list). */
export type Run = Schemas["RunPublic"];
/** GET /api/runs */
export type RunsPage = Schemas["RunsPublic"];
/** GET /api/groups: one run group with its run counts. */
export type GroupInfo = Schemas["GroupPublic"];
export type MetricSeriesWire = Schemas["MetricSeries"];
/** GET /api/runs/{id}/metrics */
export type MetricsPage = Schemas["MetricsPublic"];
/** GET /api/runs/{id}/episodes (`trajectory` only where asked for). */
export type EpisodeSummary = Schemas["EpisodePublic"];
/** GET /api/viewer: where the 3-D viewer is (``url``), or why it is not running. */
export type ViewerInfo = Schemas["ViewerInfo"];
export type ArtifactInfo = Schemas["ArtifactPublic"];

/** GET /api/compare */
export type CompareTable = Schemas["CompareTable"];
export type CompareRow = Schemas["CompareRow"];
export type Stat = Schemas["Stat"];
/** GET /api/sweeps/{group}/sensitivity */
export type Sensitivity = Schemas["Sensitivity"];
export type SensitivityLine = Schemas["SensitivityLine"];
export type SensitivityPoint = Schemas["SensitivityPoint"];
export type SensitivityX = Sensitivity["x"];
/** GET /api/metrics/catalogue */
export type MetricCatalogue = Schemas["MetricCatalogue"];
export type MetricInfo = Schemas["MetricInfoPublic"];
/** Every metric key the core reports (april.metrics.CATALOGUE): a typo in a key constant fails to compile. */
export type MetricKey = MetricInfo["key"];

/** One server-sent event, parsed: its SSE id, its kind (the SSE `event:`) and its JSON data (not a REST shape). */
export interface ServerEvent {
  id: string;
  kind: string;
  data: Record<string, unknown>;
}
