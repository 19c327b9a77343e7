import { describe, expect, it } from "vitest";
import { locToPath, parseErrorBody, withQuery } from "../src/api";

describe("parseErrorBody", () => {
  it("maps the server's 422 (detail with field and loc) to dotted fields, without pydantic's prefix", () => {
    const body = {
      detail: [
        { type: "value_error", loc: ["body", "perception", "m"], msg: "Value error, m (6) must not exceed n (4)", field: "perception.m" },
        { type: "less_than_equal", loc: ["body", "a2c", "gamma"], msg: "Input should be less than or equal to 1" },
        { type: "missing", loc: ["body"], msg: "Field required", field: "body" },
      ],
    };
    const e = parseErrorBody(422, body, "fallback");
    expect(e.status).toBe(422);
    expect(e.fields["perception.m"]).toEqual(["m (6) must not exceed n (4)"]);
    expect(e.fields["a2c.gamma"]).toEqual(["Input should be less than or equal to 1"]);
    expect(e.fields[""]).toEqual(["Field required"]);
    expect(e.message).toContain("perception.m: m (6) must not exceed n (4)");
  });
  it("keeps a string detail (409, 404, sweep errors) as the message", () => {
    const e = parseErrorBody(409, { detail: "run 3 is succeeded; only failed runs can be retried" }, "x");
    expect(e.message).toBe("run 3 is succeeded; only failed runs can be retried");
    expect(e.fields).toEqual({});
  });
  it("falls back to text bodies and to the given message", () => {
    expect(parseErrorBody(500, "Internal Server Error", "fb").message).toBe("Internal Server Error");
    expect(parseErrorBody(502, "", "GET /api/x: HTTP 502").message).toBe("GET /api/x: HTTP 502");
  });
});

describe("locToPath / withQuery", () => {
  it("drops the body/query prefix", () => {
    expect(locToPath(["body", "env", "name"])).toBe("env.name");
    expect(locToPath(["query", "limit"])).toBe("limit");
  });
  it("skips empty values and joins arrays", () => {
    expect(withQuery("/api/runs", { status: "", env: "reach", ids: [1, 2], n: undefined, limit: 500 })).toBe(
      "/api/runs?env=reach&ids=1%2C2&limit=500",
    );
    expect(withQuery("/api/runs", {})).toBe("/api/runs");
  });
});
