import { describe, expect, it } from "vitest";
import { type CompareRow, compareUrl, fmtInterval, intervalNote, ratio, rowId, sortRows } from "../src/compare_model";

function row(over: Partial<CompareRow>): CompareRow {
  return {
    env: "reach", input: "perceived", n: 6, m: 6, omega: 1, runs: [1], seeds: [0], metrics: {},
    paper_table: null, paper_avg_len: null, ...over,
  };
}

describe("compare rows", () => {
  const a = row({ omega: 1, metrics: { "final/avg_len": { mean: 24.84, std: 1, count: 3 } }, paper_avg_len: 12.42, paper_table: 2 });
  const b = row({ omega: 0.5, metrics: { "final/avg_len": { mean: 10, std: 2, count: 3 } }, paper_avg_len: 17.06, paper_table: 2 });
  const c = row({ omega: 0.25, metrics: { "final/avg_len": { mean: 40, std: 0, count: 1 } } });
  it("gives ours/paper only where the paper has a figure", () => {
    expect(ratio(a)).toBeCloseTo(2, 10);
    expect(ratio(c)).toBeNull();
  });
  it("sorts by ratio with rows without a paper figure last, and by ω", () => {
    expect(sortRows([a, b, c], "ratio", false).map((r) => r.omega)).toEqual([0.5, 1, 0.25]);
    expect(sortRows([a, b, c], "omega", true).map((r) => r.omega)).toEqual([1, 0.5, 0.25]);
    expect(sortRows([a, b, c], null, false)).toEqual([a, b, c]);
  });
  it("keeps the same setting from two groups as two rows", () => {
    const g1 = { ...a, group: "g1" };
    const g2 = { ...a, group: "g2" };
    expect(new Set([g1, g2].map(rowId)).size).toBe(2);
    expect(sortRows([g2, g1], "group", false).map((r) => r.group)).toEqual(["g1", "g2"]);
  });
  it("asks the server once for several groups (repeated group), or for ids", () => {
    expect(compareUrl(["sweep A", "b,c"])).toBe("/api/compare?group=sweep+A&group=b%2Cc");
    expect(compareUrl(["a", "b"], [], "csv")).toBe("/api/compare?group=a&group=b&format=csv");
    expect(compareUrl(["a"], [3, 4])).toBe("/api/compare?ids=3%2C4");
    expect(compareUrl([])).toBe("/api/compare");
  });
});

describe("interval cells", () => {
  it("reads mean [lo, hi], and one seed shows no spread, never ± 0", () => {
    const three = { mean: 3.214, std: 0.29, count: 3, ci_low: 2.95, ci_high: 3.47, ci_episodes: 100 };
    expect(fmtInterval(three)).toBe("3.21 [2.95, 3.47]");
    expect(intervalNote(three)).toBe("std 0.290 (sample, over 3 seeds); 95% bootstrap interval over seeds × 100 test episodes");
    const one = { mean: 3.53, std: null, count: 1, ci_low: null, ci_high: null };
    expect(fmtInterval(one)).toBe("3.53 (1 seed: no spread)");
    expect(fmtInterval(one)).not.toContain("±");
    expect(intervalNote(one)).toContain("no spread");
    expect(fmtInterval({ mean: 0.95, std: 0.02, count: 2, ci_low: 0.93, ci_high: 0.97 }, 0, 100)).toBe("95% [93, 97]");
    expect(fmtInterval(undefined)).toBe("–");
  });
});
