/** Formatting of numbers, times and durations for tables. */

export function fmtNum(v: number | null | undefined, digits = 3): string {
  if (v === null || v === undefined || Number.isNaN(v)) return "–";
  if (Number.isInteger(v) && Math.abs(v) < 1e6) return String(v);
  const a = Math.abs(v);
  if (a !== 0 && (a < 1e-3 || a >= 1e6)) return v.toExponential(2);
  const s = v.toPrecision(digits);
  return s.includes(".") && !s.includes("e") ? s.replace(/0+$/, "").replace(/\.$/, "") : s;
}

/** Bytes → "812 B", "14.1 KiB", "5.7 MiB". */
export function fmtBytes(n: number): string {
  if (n < 1024) return `${n} B`;
  if (n < 1024 ** 2) return `${(n / 1024).toFixed(1)} KiB`;
  if (n < 1024 ** 3) return `${(n / 1024 ** 2).toFixed(1)} MiB`;
  return `${(n / 1024 ** 3).toFixed(2)} GiB`;
}

export function fmtPct(v: number | null | undefined): string {
  if (v === null || v === undefined || Number.isNaN(v)) return "–";
  return `${Math.round(v * 100)}%`;
}

/** Seconds → "12 s", "3 m 05 s", "2 h 04 m". */
export function fmtDuration(seconds: number | null | undefined): string {
  if (seconds === null || seconds === undefined || !Number.isFinite(seconds) || seconds < 0) return "–";
  const s = Math.round(seconds);
  if (s < 60) return `${s} s`;
  const m = Math.floor(s / 60);
  if (m < 60) return `${m} m ${String(s % 60).padStart(2, "0")} s`;
  return `${Math.floor(m / 60)} h ${String(m % 60).padStart(2, "0")} m`;
}

/** ISO time (or epoch seconds) → "09:55:06" today, else "12-11 09:55", in local time. */
export function fmtTime(t: string | number | null | undefined, now: Date = new Date()): string {
  const d = toDate(t);
  if (!d) return "–";
  const p = (n: number) => String(n).padStart(2, "0");
  if (d.toDateString() === now.toDateString()) return `${p(d.getHours())}:${p(d.getMinutes())}:${p(d.getSeconds())}`;
  return `${p(d.getMonth() + 1)}-${p(d.getDate())} ${p(d.getHours())}:${p(d.getMinutes())}`;
}

/** Parse an ISO string (naive strings are UTC, as the server writes them) or epoch seconds. */
export function toDate(t: string | number | null | undefined): Date | null {
  if (t === null || t === undefined || t === "") return null;
  if (typeof t === "number") return new Date(t * 1000);
  const iso = /[zZ]|[+-]\d\d:?\d\d$/.test(t) ? t : `${t}Z`;
  const d = new Date(iso);
  return Number.isNaN(d.getTime()) ? null : d;
}

export function fmtMeanStd(mean: number | null | undefined, std: number | null | undefined, digits = 3): string {
  if (mean === null || mean === undefined) return "–";
  return std === null || std === undefined ? fmtNum(mean, digits) : `${fmtNum(mean, digits)} ± ${fmtNum(std, 2)}`;
}

/** Seconds left if the rest goes at the pace so far: elapsed × (1 − f) / f; null before 1% (april.metrics.eta_seconds). */
export function etaSeconds(elapsedS: number, fraction: number): number | null {
  if (!Number.isFinite(elapsedS) || !Number.isFinite(fraction) || fraction < 0.01 || elapsedS < 0) return null;
  return Math.max((elapsedS * (1 - Math.min(fraction, 1))) / fraction, 0);
}

/** Below this fraction the pace so far says little (the start-up, a first phase's share): the time
 * left comes from earlier runs' time if known, else is not guessed. */
export const PACE_FROM = 0.05;

/**
 * Seconds left: from earlier runs of the kind (`expectedS`, the estimate's median) at the start,
 * from the pace so far as the run goes on (all of it by 30%); null when neither says anything yet.
 */
export function timeLeft(elapsedS: number, fraction: number, expectedS: number | null = null): number | null {
  const pace = fraction >= PACE_FROM ? etaSeconds(elapsedS, fraction) : null;
  const planned = expectedS !== null && Number.isFinite(expectedS) ? Math.max(expectedS - elapsedS, 0) : null;
  if (pace === null) return planned;
  if (planned === null) return pace;
  const w = Math.min(fraction / 0.3, 1);
  return w * pace + (1 - w) * planned;
}

/** What a progress bar reads: "done" for a finished run, "loop 42% · 1 m 05 s left" while it runs. */
export function progressLabel(
  r: { progress: number; phase: string; status: string; started_at?: string | null },
  nowMs: number = Date.now(),
  expectedS: number | null = null,
): string {
  if (r.status === "succeeded" || r.phase === "done") return "done";
  const p = Math.max(0, Math.min(1, r.progress || 0));
  if (r.status !== "running" && !r.phase) return "";
  const phase = r.phase === "imagine" || r.phase === "relabel" || r.phase === "update" ? "RL loop" : r.phase.replace("_", " ");
  const base = `${phase || r.status} ${fmtPct(p)}`;
  if (r.status !== "running") return base;
  const started = toDate(r.started_at ?? null);
  const eta = started ? timeLeft((nowMs - started.getTime()) / 1000, p, expectedS) : null;
  return eta === null ? base : `${base} · ${fmtDuration(eta)} left`;
}

/** GET/POST /api/estimate's answer (server/estimate.py). */
export interface Estimate {
  seconds: number | null;
  phases: Record<string, number>;
  runs: number;
  run_ids: number[];
  match: "same" | "budget" | "none";
  basis: string;
}

/** "about 1 m 20 s (median of 3 earlier runs of this kind)"; × runs for a sweep; "–" with the basis when none. */
export function fmtEstimate(e: Estimate, runs = 1): string {
  if (e.seconds === null) return `– (${e.basis})`;
  const one = `about ${fmtDuration(e.seconds)}`;
  const total = runs > 1 ? ` per run, ${runs} runs ≈ ${fmtDuration(e.seconds * runs)}` : "";
  return `${one}${total} (${e.basis})`;
}

/** "explore 20 s · fit perception 30 s · RL loop 25 s" — the phases that took at least half a second. */
export function fmtPhases(phases: Record<string, number>): string {
  const names: Record<string, string> = { rl: "RL loop", fit_gp: "fit GP", fit_perception: "fit perception" };
  return Object.entries(phases)
    .filter(([, s]) => s >= 0.5)
    .map(([p, s]) => `${names[p] ?? p} ${fmtDuration(s)}`)
    .join(" · ");
}
