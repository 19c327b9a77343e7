/** The API's shapes, as server/models.py defines them (RunPublic, RunsPublic, MetricsPublic, …). */

export type RunStatus = "queued" | "running" | "succeeded" | "failed" | "cancelled" | "interrupted";

export const STATUSES: RunStatus[] = ["queued", "running", "succeeded", "failed", "cancelled", "interrupted"];
export const ACTIVE: ReadonlySet<string> = new Set(["queued", "running", "interrupted"]);

export interface Run {
  id: number;
  name: string;
  group: string;
  env: string;
  input: string;
  n: number | null;
  m: number | null;
  omega: number | null;
  seed: number;
  status: RunStatus;
  created_at: string;
  started_at: string | null;
  finished_at: string | null;
  error: string | null;
  phase: string;
  progress: number;
  message: string;
  executor: string;
  attempts: number;
  cancel_requested: boolean;
  final: Record<string, number> | null;
  /** null in lists asked for with `config=false` (the Runs page's list) */
  config: Record<string, unknown> | null;
}

/** GET /api/groups: one run group with its run counts. */
export interface GroupInfo {
  group: string;
  count: number;
  by_status: Record<string, number>;
}

export interface RunsPage {
  data: Run[];
  count: number;
}

export interface MetricSeriesWire {
  steps: number[];
  values: number[];
  wall_time: number[];
}

export interface MetricsPage {
  run_id: number;
  series: Record<string, MetricSeriesWire>;
  last_step: number | null;
  downsampled: boolean;
}

export interface EpisodeSummary {
  id: number;
  run_id: number;
  phase: string;
  index: number;
  length: number;
  success: boolean;
  frames_path: string | null;
  trajectory?: Record<string, unknown> | null;
}

/** GET /api/viewer: where the 3-D viewer is (``url``), or why it is not running. */
export interface ViewerInfo {
  available: boolean;
  port: number | null;
  url: string | null;
  reason: string | null;
}

export interface ArtifactInfo {
  name: string;
  size: number;
  sha256: string;
  created_at: string;
}

/** One server-sent event, parsed: its SSE id, its kind (the SSE `event:`) and its JSON data. */
export interface ServerEvent {
  id: string;
  kind: string;
  data: Record<string, unknown>;
}
