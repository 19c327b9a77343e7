import { describe, expect, it } from "vitest";
import { duration, matches, mergeEvent, parseRunsQuery, runsQueryString, sortRuns } from "../src/runs_model";
import type { Run } from "../src/types";

function run(id: number, over: Partial<Run> = {}): Run {
  return {
    id, name: `r${id}`, group: "", env: "reach", input: "perceived", n: 6, m: 6, omega: 1, seed: 0,
    status: "queued", created_at: "2026-01-01T00:00:00", started_at: null, finished_at: null, error: null,
    phase: "", progress: 0, message: "", executor: "", worker: "", attempts: 0, cancel_requested: false, final: null,
    config: {}, ...over,
  };
}

describe("sortRuns", () => {
  const runs = [
    run(1, { final: { "final/avg_len": 12 } }),
    run(2, { final: { "final/avg_len": 3 } }),
    run(3),
    run(4, { final: { "final/avg_len": 30 } }),
  ];
  it("sorts by final length both ways with missing values last", () => {
    expect(sortRuns(runs, { key: "final_len", desc: false }).map((r) => r.id)).toEqual([2, 1, 4, 3]);
    expect(sortRuns(runs, { key: "final_len", desc: true }).map((r) => r.id)).toEqual([4, 1, 2, 3]);
  });
  it("breaks ties newest first and does not mutate its input", () => {
    expect(sortRuns(runs, { key: "env", desc: false }).map((r) => r.id)).toEqual([4, 3, 2, 1]);
    expect(runs.map((r) => r.id)).toEqual([1, 2, 3, 4]);
  });
});

describe("matches", () => {
  it("applies every filter field, ω with a tolerance", () => {
    const r = run(1, { status: "running", group: "g", omega: 0.5, n: 8 });
    expect(matches(r, {})).toBe(true);
    expect(matches(r, { status: "running", group: "g", omega: "0.5", n: "8" })).toBe(true);
    expect(matches(r, { status: "queued" })).toBe(false);
    expect(matches(r, { omega: "1" })).toBe(false);
    expect(matches(r, { n: "6" })).toBe(false);
    expect(matches(run(2, { omega: null }), { omega: "0" })).toBe(false);
    const lr = run(3, { config: { a2c: { lr: 0.001 }, env: { name: "reach" } } });
    expect(matches(lr, { param: "a2c.lr=0.001" })).toBe(true);
    expect(matches(lr, { param: "a2c.lr=0.01" })).toBe(false);
    expect(matches(lr, { param: "env.name=reach" })).toBe(true);
  });
});

describe("mergeEvent", () => {
  it("takes a progress event's fraction and phase", () => {
    const next = mergeEvent(run(1), { run_id: 1, phase: "fit_gp", fraction: 0.25, message: "GP on 100" });
    expect(next?.progress).toBe(0.25);
    expect(next?.phase).toBe("fit_gp");
    expect(next?.message).toBe("GP on 100");
  });
  it("returns null when nothing changes and only touches fields the event carries", () => {
    const r = run(1, { status: "running", error: null });
    expect(mergeEvent(r, { run_id: 1, status: "running" })).toBeNull();
    const failed = mergeEvent(r, { run_id: 1, status: "failed", error: "boom" });
    expect(failed?.status).toBe("failed");
    expect(failed?.error).toBe("boom");
    expect(failed?.name).toBe("r1");
    expect(r.status).toBe("running");
  });
});

describe("duration and the query string", () => {
  it("measures to now while running", () => {
    const r = run(1, { started_at: "2026-01-01T00:00:00" });
    expect(duration(r, Date.parse("2026-01-01T00:01:30Z"))).toBe(90);
    expect(duration(run(2))).toBeNull();
    expect(duration(run(3, { started_at: "2026-01-01T00:00:00Z", finished_at: "2026-01-01T00:00:05Z" }))).toBe(5);
  });
  it("round-trips filter and sort", () => {
    const qs = runsQueryString({ status: "running", omega: "0.5" }, { key: "final_len", desc: false });
    const back = parseRunsQuery(new URLSearchParams(qs));
    expect(back.filter).toEqual({ status: "running", omega: "0.5" });
    expect(back.sort).toEqual({ key: "final_len", desc: false });
    expect(parseRunsQuery(new URLSearchParams("sort=bogus")).sort.key).toBe("id");
  });
});
