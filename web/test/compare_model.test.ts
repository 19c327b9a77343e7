import { describe, expect, it } from "vitest";
import { Catalogue } from "../src/catalogue";
import {
  bestIndex,
  bestRows,
  type CompareRow,
  compareUrl,
  fmtInterval,
  fmtMean,
  intervalNote,
  omegaAxis,
  ratio,
  rowId,
  runRefs,
  sensitivityUrl,
  sortRows,
  type Stat,
} from "../src/compare_model";
import type { MetricInfo, Sensitivity } from "../src/types";

function row(over: Partial<CompareRow>): CompareRow {
  return {
    group: null, env: "reach", input: "perceived", n: 6, m: 6, omega: 1, runs: [1], run_names: ["r1"], seeds: [0],
    metrics: {}, paper_table: null, paper_avg_len: null, ...over,
  };
}

function stat(mean: number, std: number | null, count: number, ci?: [number, number], episodes: number | null = null): Stat {
  return { mean, std, count, ci_low: ci?.[0] ?? null, ci_high: ci?.[1] ?? null, ci_episodes: episodes };
}

function info(key: MetricInfo["key"], over: Partial<MetricInfo>): MetricInfo {
  return { key, label: key, unit: "", description: "d", lower_is_better: null, scale: 1, final: true, curve: false, ...over };
}

const CAT = new Catalogue([
  info("final/avg_len", { label: "avg episode length", unit: "steps", lower_is_better: true }),
  info("final/success", { label: "success rate", unit: "%", scale: 100, lower_is_better: false }),
  info("final/wall_s", { label: "wall time", unit: "s", lower_is_better: true, description: "Seconds." }),
  info("final/std_len", { label: "episode length std", unit: "steps" }),
  info("perception/err_m/x", { label: "perceived gripper x error", unit: "cm", scale: 100, final: false, lower_is_better: true }),
  info("eval/avg_len", { label: "validation episode length", unit: "steps", final: false, curve: true, lower_is_better: true }),
]);

describe("compare rows", () => {
  const a = row({ omega: 1, metrics: { "final/avg_len": stat(24.84, 1, 3) }, paper_avg_len: 12.42, paper_table: 2 });
  const b = row({ omega: 0.5, metrics: { "final/avg_len": stat(10, 2, 3) }, paper_avg_len: 17.06, paper_table: 2 });
  const c = row({ omega: 0.25, metrics: { "final/avg_len": stat(40, null, 1) } });
  it("gives ours/paper only where the paper has a figure", () => {
    expect(ratio(a)).toBeCloseTo(2, 10);
    expect(ratio(c)).toBeNull();
  });
  it("sorts by ratio with rows without a paper figure last, by ω, and by any final metric", () => {
    expect(sortRows([a, b, c], "ratio", false).map((r) => r.omega)).toEqual([0.5, 1, 0.25]);
    expect(sortRows([a, b, c], "omega", true).map((r) => r.omega)).toEqual([1, 0.5, 0.25]);
    expect(sortRows([a, b, c], "metric:final/avg_len", false).map((r) => r.omega)).toEqual([0.5, 1, 0.25]);
    expect(sortRows([a, b, c], null, false)).toEqual([a, b, c]);
  });
  it("keeps the same setting from two groups as two rows", () => {
    const g1 = { ...a, group: "g1" };
    const g2 = { ...a, group: "g2" };
    expect(new Set([g1, g2].map(rowId)).size).toBe(2);
    expect(sortRows([g2, g1], "group", false).map((r) => r.group)).toEqual(["g1", "g2"]);
  });
  it("names each run beside its id", () => {
    expect(runRefs(row({ runs: [3, 4], run_names: ["a s0", "a s1"] }))).toEqual([
      { id: 3, name: "a s0" },
      { id: 4, name: "a s1" },
    ]);
  });
  it("asks the server once for several groups (repeated group), or for ids", () => {
    expect(compareUrl(["sweep A", "b,c"])).toBe("/api/compare?group=sweep+A&group=b%2Cc");
    expect(compareUrl(["a", "b"], [], "csv")).toBe("/api/compare?group=a&group=b&format=csv");
    expect(compareUrl(["a"], [3, 4])).toBe("/api/compare?ids=3%2C4");
    expect(compareUrl([])).toBe("/api/compare");
    expect(sensitivityUrl("sw/ω 1", "final/avg_len", "omega")).toBe(
      "/api/sweeps/sw/%CF%89%201/sensitivity?metric=final%2Favg_len&x=omega",
    );
  });
});

describe("the best row and the best step", () => {
  const a = row({ omega: 0, metrics: { "final/avg_len": stat(12, 1, 2), "final/success": stat(0.5, 0.1, 2), "final/std_len": stat(3, 1, 2) } });
  const b = row({ omega: 1, metrics: { "final/avg_len": stat(8, 1, 2), "final/success": stat(0.9, 0.1, 2), "final/std_len": stat(1, 1, 2) } });
  it("marks the lowest length and the highest success, and nothing where neither direction is better", () => {
    expect([...bestRows([a, b], "final/avg_len", CAT)]).toEqual([rowId(b)]);
    expect([...bestRows([a, b], "final/success", CAT)]).toEqual([rowId(b)]);
    expect(bestRows([a, b], "final/std_len", CAT).size).toBe(0);
    expect(bestRows([a], "final/avg_len", CAT).size).toBe(0); // one row: nothing to beat
    const tie = row({ omega: 2, metrics: { "final/avg_len": stat(12, 1, 2) } });
    expect(bestRows([a, tie], "final/avg_len", CAT).size).toBe(0); // all equal: no best
  });
  it("finds the best evaluation step of a curve by its direction", () => {
    expect(bestIndex([30, 12, Number.NaN, 14], true)).toBe(1);
    expect(bestIndex([0.1, 0.8, 0.8], false)).toBe(1);
    expect(bestIndex([1, 2], null)).toBe(-1);
    expect(bestIndex([Number.NaN], true)).toBe(-1);
  });
});

describe("the catalogue", () => {
  it("labels keys with their units, scales values and says which way is better", () => {
    expect(CAT.label("final/wall_s")).toBe("wall time (s)");
    expect(CAT.label("perception/err_m/x")).toBe("perceived gripper x error (cm)");
    expect(CAT.label("custom/key")).toBe("custom/key");
    expect(CAT.show("perception/err_m/x", 0.0123)).toBe("1.23");
    expect(CAT.describe("final/wall_s")).toBe("Seconds. Lower is better. (final/wall_s)");
    expect(CAT.finals().map((m) => m.key)).toEqual(["final/avg_len", "final/success", "final/wall_s", "final/std_len"]);
    expect(CAT.curveKeys()).toEqual(["eval/avg_len", "perception/err_m/x"]);
    expect(CAT.better("final/success", 0.9, 0.5)).toBe(true);
    expect(CAT.better("final/std_len", 1, 2)).toBeNull();
  });
});

describe("interval cells", () => {
  it("reads mean [lo, hi], and one seed shows no spread, never ± 0", () => {
    const three = stat(3.214, 0.29, 3, [2.95, 3.47], 100);
    expect(fmtInterval(three)).toBe("3.21 [2.95, 3.47]");
    expect(intervalNote(three)).toBe("std 0.290 (sample, over 3 seeds); 95% bootstrap interval over seeds × 100 test episodes");
    const one = stat(3.53, null, 1);
    expect(fmtInterval(one)).toBe("3.53 (1 seed: no spread)");
    expect(fmtInterval(one)).not.toContain("±");
    expect(fmtMean(one)).toBe("3.53 (1 seed: no spread)");
    expect(fmtMean(stat(120.5, 4.25, 2))).toBe("120.50 ± 4.25");
    expect(intervalNote(one)).toContain("no spread");
    expect(fmtInterval(stat(0.95, 0.02, 2, [0.93, 0.97]), 0, 100)).toBe("95% [93, 97]");
    expect(fmtInterval(undefined)).toBe("–");
  });
});

describe("omegaAxis", () => {
  const sens = (lines: number[][]) =>
    ({ lines: lines.map((xs) => ({ label: "l", points: xs.map((x) => ({ x })) })) }) as unknown as Sensitivity;

  it("ticks at every line's ω, once each, sorted; linear within half the smallest ω above 0", () => {
    const a = omegaAxis(sens([[0.1, 0.25, 0.5, 1, 2, 4], [4, 0, 0.5]]));
    expect(a.ticks).toEqual([0, 0.1, 0.25, 0.5, 1, 2, 4]);
    expect(a.asinh).toBe(0.05);
    // on uPlot's asinh scale (x ↦ asinh(x / a)) the grid spreads: 0 → 0.1 takes over half the room of
    // 2 → 4 (a linear axis gives it 1/20 of it)
    const pos = (x: number) => Math.asinh(x / a.asinh);
    expect((pos(0.1) - pos(0)) / (pos(4) - pos(2))).toBeGreaterThan(0.5);
  });

  it("only ω = 0 (or none): a threshold of 1, never 0", () => {
    expect(omegaAxis(sens([[0]]))).toEqual({ ticks: [0], asinh: 1 });
    expect(omegaAxis(sens([]))).toEqual({ ticks: [], asinh: 1 });
  });
});
