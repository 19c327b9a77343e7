import { describe, expect, it } from "vitest";
import { chartData, MetricStore, sections } from "../src/metrics_model";

describe("MetricStore", () => {
  it("merges a page and live points, tracking the last step and dirty keys", () => {
    const s = new MetricStore();
    s.loadPage({ run_id: 1, series: { "rl/loss": { steps: [0, 1], values: [1, 0.5], wall_time: [100, 101] } }, last_step: 1, downsampled: false });
    expect(s.takeDirty()).toEqual(["rl/loss"]);
    s.addPoints([["rl/loss", 2, 0.25, 102], ["eval/avg_len", 2, 30, 102], ["rl/loss", 1, 0.4, 101]]);
    expect(s.lastStep).toBe(2);
    expect(s.series.get("rl/loss")?.value).toEqual([1, 0.4, 0.25]);
    expect(s.takeDirty().sort()).toEqual(["eval/avg_len", "rl/loss"]);
    expect(s.takeDirty()).toEqual([]);
    expect(s.t0()).toBe(100);
    s.addPoints([["gp/fit_s", 0, 3.5, 100]]);
    expect(s.sinceStep()).toBe(0); // gp/fit_s is behind: asking since step 0 misses nothing
    s.takeDirty();
    const [x, y] = chartData(s.series.get("rl/loss")!, "wall", s.t0(), 0);
    expect(x).toEqual([0, 1, 2]);
    expect(y).toEqual([1, 0.4, 0.25]);
  });
});

describe("sections", () => {
  it("groups by prefix in a fixed order, leaves final/ out", () => {
    const got = sections(["gp/rmse_m", "final/avg_len", "rl/loss", "eval/success", "eval/avg_len", "zzz", "budget/sim_steps"]);
    expect(got).toEqual([
      ["eval", ["eval/avg_len", "eval/success"]],
      ["rl", ["rl/loss"]],
      ["gp", ["gp/rmse_m"]],
      ["budget", ["budget/sim_steps"]],
      ["other", ["zzz"]],
    ]);
  });
});
