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
