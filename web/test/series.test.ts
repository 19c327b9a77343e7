import { describe, expect, it } from "vitest";
import { align, appendPoints, emptySeries, meanStd, smooth, spanOf } from "../src/series";

describe("appendPoints", () => {
  it("keeps steps sorted, replaces a repeated step and counts only new points", () => {
    const s = emptySeries();
    expect(appendPoints(s, [0, 1, 2], [10, 11, 12])).toBe(3);
    expect(appendPoints(s, [1, 5, 3], [99, 15, 13])).toBe(2);
    expect(s.step).toEqual([0, 1, 2, 3, 5]);
    expect(s.value).toEqual([10, 99, 12, 13, 15]);
    expect(s.t.every(Number.isNaN)).toBe(true);
  });
});

describe("smooth", () => {
  it("is the identity at weight 0 and leaves a constant series constant", () => {
    expect(smooth([1, 5, 2], 0)).toEqual([1, 5, 2]);
    for (const v of smooth([3, 3, 3, 3], 0.9)) expect(v).toBeCloseTo(3, 12);
  });
  it("is debiased (the first value is kept) and follows the EMA recurrence", () => {
    const out = smooth([0, 10], 0.5);
    expect(out[0]).toBe(0);
    // acc = 0.5*0 + 0.5*10 = 5 (after acc=0); norm = 0.75 → 5/0.75
    expect(out[1]).toBeCloseTo(5 / 0.75, 12);
  });
  it("passes non-finite values through without poisoning the average", () => {
    const out = smooth([1, Number.NaN, 1], 0.6);
    expect(Number.isNaN(out[1])).toBe(true);
    expect(out[2]).toBeCloseTo(1, 12);
  });
});

describe("meanStd", () => {
  it("averages runs at every step with the last value each had, counting only runs that started", () => {
    const a = { step: [0, 10], value: [2, 4], t: [] };
    const b = { step: [5, 10], value: [6, 8], t: [] };
    const band = meanStd([a, b]);
    expect(band.x).toEqual([0, 5, 10]);
    expect(band.count).toEqual([1, 2, 2]);
    expect(band.mean).toEqual([2, 4, 6]); // step 5: a still 2, b 6
    expect(band.std[0]).toBeNaN(); // one run: no spread
    expect(band.std[1]).toBeCloseTo(2 * Math.SQRT2, 12); // sample std (ddof = 1) of {2, 6}
    expect(band.std[2]).toBeCloseTo(2 * Math.SQRT2, 12); // of {4, 8}
  });
});

describe("align", () => {
  it("unions x and fills gaps with null", () => {
    expect(align([[1, 3], [2, 3]], [[10, 30], [20, Number.NaN]])).toEqual([
      [1, 2, 3],
      [10, null, 30],
      [null, 20, null],
    ]);
  });
});

describe("spanOf", () => {
  it("is the data's span, and widens a single value so the axis has room", () => {
    expect(spanOf(null, 0, 4)).toEqual([0, 4]);
    expect(spanOf(null, 0, 0)).toEqual([-0.5, 0.5]);
    expect(spanOf(null, 4, 4)).toEqual([2, 6]);
  });
});
