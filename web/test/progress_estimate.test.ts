import { describe, expect, it } from "vitest";
import { type Estimate, etaSeconds, fmtEstimate, fmtPhases, progressLabel, timeLeft } from "../src/format";
import { progressBar } from "../src/shared";

const T0 = Date.parse("2026-12-12T10:00:00Z");

describe("progress labels", () => {
  it("estimates the time left from the elapsed time and the fraction", () => {
    expect(etaSeconds(30, 0.25)).toBe(90);
    expect(etaSeconds(30, 1)).toBe(0);
    expect(etaSeconds(30, 0.005)).toBeNull();
    expect(etaSeconds(Number.NaN, 0.5)).toBeNull();
  });
  it("reads done for a finished run, the phase, percent and time left while running", () => {
    const running = { progress: 0.25, phase: "fit_perception", status: "running", started_at: "2026-12-12T10:00:00" };
    expect(progressLabel(running, T0 + 30_000)).toBe("fit perception 25% · 1 m 30 s left");
    expect(progressLabel({ ...running, phase: "update", progress: 0.5 }, T0 + 60_000)).toBe("RL loop 50% · 1 m 00 s left");
    expect(progressLabel({ ...running, progress: 0.001 }, T0 + 5_000)).toBe("fit perception 0%");
    expect(progressLabel({ ...running, status: "succeeded", phase: "evaluate", progress: 1 })).toBe("done");
    expect(progressLabel({ ...running, phase: "done", progress: 1 }, T0 + 60_000)).toBe("done");
    expect(progressLabel({ ...running, status: "failed" })).toBe("fit perception 25%");
    expect(progressLabel({ progress: 0, phase: "", status: "queued" })).toBe("");
  });
  it("guesses no time left from the pace before 5%, and uses earlier runs' time when known", () => {
    const start = { progress: 0.012, phase: "explore", status: "running", started_at: "2026-12-12T10:00:00" };
    // 7 s of start-up at 1.2%: the pace alone would say 9 m 36 s
    expect(progressLabel(start, T0 + 7_000)).toBe("explore 1%");
    expect(progressLabel(start, T0 + 7_000, 100)).toBe("explore 1% · 1 m 33 s left");
    expect(timeLeft(30, 0.25, null)).toBe(90);
    expect(timeLeft(60, 0.5, 100)).toBe(60); // past 30%: the pace
    expect(timeLeft(10, 0.1, 100)).toBeCloseTo((1 / 3) * 90 + (2 / 3) * 90);
    expect(timeLeft(200, 0.02, 100)).toBe(0);
    expect(timeLeft(5, 0.01, null)).toBeNull();
  });
  it("draws a finished run's bar full with done", () => {
    const html = progressBar({ progress: 0.95, phase: "evaluate", status: "succeeded", message: "avg length 3.1" });
    expect(html).toContain('aria-valuenow="100"');
    expect(html).toContain(">done</span>");
    expect(html).not.toContain("evaluate 100%");
  });
});

describe("time estimates", () => {
  const e: Estimate = {
    seconds: 80,
    phases: { explore: 20, fit_gp: 0.2, fit_perception: 30, rl: 25, evaluate: 4.8 },
    runs: 3,
    run_ids: [4, 3, 1],
    match: "same",
    basis: "median of 3 earlier runs of this kind",
  };
  it("says how long and on what basis", () => {
    expect(fmtEstimate(e)).toBe("about 1 m 20 s (median of 3 earlier runs of this kind)");
    expect(fmtEstimate(e, 4)).toBe("about 1 m 20 s per run, 4 runs ≈ 5 m 20 s (median of 3 earlier runs of this kind)");
    const none: Estimate = { seconds: null, phases: {}, runs: 0, run_ids: [], match: "none", basis: "no earlier run of this kind" };
    expect(fmtEstimate(none)).toBe("– (no earlier run of this kind)");
  });
  it("lists the phases that took time", () => {
    expect(fmtPhases(e.phases)).toBe("explore 20 s · fit perception 30 s · RL loop 25 s · evaluate 5 s");
    expect(fmtPhases({})).toBe("");
  });
});
