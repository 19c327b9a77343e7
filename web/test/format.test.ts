import { describe, expect, it } from "vitest";
import { fmtBytes, fmtDuration, fmtMeanStd, fmtNum, fmtPct, fmtTime, toDate } from "../src/format";

describe("format", () => {
  it("prints numbers without trailing zeros", () => {
    expect(fmtNum(0.5)).toBe("0.5");
    expect(fmtNum(12.42)).toBe("12.4");
    expect(fmtNum(3)).toBe("3");
    expect(fmtNum(100.0)).toBe("100");
    expect(fmtNum(123.456)).toBe("123");
    expect(fmtNum(1.5e-5)).toBe("1.50e-5");
    expect(fmtNum(null)).toBe("–");
    expect(fmtNum(Number.NaN)).toBe("–");
  });
  it("prints percentages, durations and mean ± std", () => {
    expect(fmtPct(0.875)).toBe("88%");
    expect(fmtDuration(42)).toBe("42 s");
    expect(fmtDuration(185)).toBe("3 m 05 s");
    expect(fmtDuration(7440)).toBe("2 h 04 m");
    expect(fmtDuration(null)).toBe("–");
    expect(fmtMeanStd(12.42, 1.234)).toBe("12.4 ± 1.2");
    expect(fmtMeanStd(12.42, 1.234, 4)).toBe("12.42 ± 1.2");
    expect(fmtBytes(812)).toBe("812 B");
    expect(fmtBytes(14438)).toBe("14.1 KiB");
    expect(fmtBytes(5.69e6)).toBe("5.4 MiB");
  });
  it("reads the server's naive UTC times as UTC", () => {
    expect(toDate("2026-12-12T10:00:00")?.toISOString()).toBe("2026-12-12T10:00:00.000Z");
    expect(toDate("2026-12-12T10:00:00Z")?.toISOString()).toBe("2026-12-12T10:00:00.000Z");
    expect(toDate(null)).toBeNull();
    const d = toDate("2026-12-12T10:00:00Z") as Date;
    expect(fmtTime("2026-12-12T10:00:00Z", d)).toMatch(/^\d\d:\d\d:\d\d$/);
    expect(fmtTime("2026-12-10T10:00:00Z", d)).toMatch(/^12-1\d \d\d:\d\d$/);
  });
});
