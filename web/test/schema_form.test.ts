// @vitest-environment jsdom
import { readFileSync } from "node:fs";
import { describe, expect, it } from "vitest";
import { clearErrors, formHtml, readValues, showErrors, writeValues } from "../src/form";
import { changedPaths, type JsonSchema, nestConfig, parseList, parseValue, schemaToSections } from "../src/schema";

// the shapes pydantic v2 emits: $ref with default, enums in $defs, Optional as anyOf, tuples
const SCHEMA: JsonSchema = {
  title: "RunConfig",
  $defs: {
    EnvName: { enum: ["reach", "reach_obstacle"], type: "string", title: "EnvName" },
    EnvConfig: {
      title: "EnvConfig",
      description: "The envs.",
      properties: {
        name: { $ref: "#/$defs/EnvName", default: "reach", description: "Environment." },
        camera: { $ref: "#/$defs/Camera", default: { lookat: [1.3, 0.75, 0.55] } },
      },
    },
    Camera: {
      title: "Camera",
      properties: {
        lookat: { type: "array", prefixItems: [{ type: "number" }, { type: "number" }, { type: "number" }], minItems: 3, maxItems: 3, default: [1.3, 0.75, 0.55] },
        extra_azimuths: { type: "array", items: { type: "number", minimum: -360, maximum: 360 }, maxItems: 3, default: [] },
        channels: { type: "array", items: { type: "integer" }, minItems: 1, default: [16, 32] },
      },
    },
    PerceptionConfig: {
      title: "PerceptionConfig",
      properties: {
        n: { type: "integer", minimum: 1, maximum: 256, default: 6, description: "Latent size n." },
        m: { type: "integer", minimum: 0, maximum: 6, default: 6, description: "Semantic dims." },
        omega: { type: "number", minimum: 0, default: 1.0, description: "Weight ω." },
        max_std: { anyOf: [{ type: "number", exclusiveMinimum: 0 }, { type: "null" }], default: 0.02 },
        finetune: { type: "boolean", default: false },
      },
    },
  },
  properties: {
    name: { type: "string", minLength: 1, maxLength: 200, default: "run", description: "Run name." },
    seed: { type: "integer", minimum: 0, default: 0 },
    env: { $ref: "#/$defs/EnvConfig", default: {} },
    perception: { $ref: "#/$defs/PerceptionConfig", default: {} },
  },
};

describe("schemaToSections", () => {
  const secs = schemaToSections(SCHEMA);
  const fields = secs.flatMap((s) => s.fields);
  const f = (p: string) => fields.find((x) => x.path === p)!;
  it("walks nested models into dotted leaf fields, in order", () => {
    expect(secs.map((s) => s.name)).toEqual(["", "env", "env.camera", "perception"]);
    expect(fields.map((x) => x.path)).toEqual([
      "name", "seed", "env.name", "env.camera.lookat", "env.camera.extra_azimuths", "env.camera.channels", "perception.n", "perception.m", "perception.omega",
      "perception.max_std", "perception.finetune",
    ]);
  });
  it("reads widgets, bounds, defaults and nullability", () => {
    expect(f("env.name")).toMatchObject({ kind: "enum", options: ["reach", "reach_obstacle"], default: "reach" });
    expect(f("perception.m")).toMatchObject({ kind: "integer", min: 0, max: 6, default: 6 });
    expect(f("perception.max_std")).toMatchObject({ kind: "number", nullable: true, exclusiveMin: 0 });
    expect(f("env.camera.lookat")).toMatchObject({ kind: "list", itemKind: "number", length: 3 });
    expect(f("perception.finetune").kind).toBe("boolean");
  });
  it("parses typed text back into JSON values", () => {
    expect(parseValue(f("perception.m"), "4")).toEqual({ value: 4 });
    expect(parseValue(f("perception.m"), "4.5")).toHaveProperty("error");
    expect(parseValue(f("perception.max_std"), "")).toEqual({ value: null });
    expect(parseValue(f("perception.omega"), "")).toHaveProperty("error");
    expect(parseValue(f("env.camera.lookat"), "1, 2,3")).toEqual({ value: [1, 2, 3] });
    expect(parseValue(f("env.camera.extra_azimuths"), "")).toEqual({ value: [] }); // an empty list is a value
    expect(parseValue(f("env.camera.extra_azimuths"), "240, 330")).toEqual({ value: [240, 330] });
    expect(parseValue(f("env.camera.channels"), "")).toHaveProperty("error"); // minItems 1
    expect(parseValue(f("env.camera.lookat"), "")).toHaveProperty("error"); // a fixed-length tuple
    expect(parseList("0-2, 5", true)).toEqual([0, 1, 2, 5]);
    expect(parseList("0, 0.5, 1", false)).toEqual([0, 0.5, 1]);
    expect(parseList("a", false)).toHaveProperty("error");
  });
  it("nests every value (defaults too) and knows which differ from the defaults", () => {
    const vals = { name: "run", seed: 3, "env.name": "reach", "perception.omega": 0.5, "env.camera.lookat": [1.3, 0.75, 0.55] };
    expect(nestConfig(fields, vals)).toEqual({
      name: "run", seed: 3, env: { name: "reach", camera: { lookat: [1.3, 0.75, 0.55] } }, perception: { omega: 0.5 },
    });
    expect(changedPaths(fields, vals)).toEqual(["seed", "perception.omega"]);
  });
});

describe("the form", () => {
  const secs = schemaToSections(SCHEMA);
  const fields = secs.flatMap((s) => s.fields);
  function makeForm(): HTMLFormElement {
    const form = document.createElement("form");
    form.innerHTML = formHtml(secs);
    document.body.replaceChildren(form);
    return form;
  }
  it("gives every field a label bound to its input", () => {
    const form = makeForm();
    for (const fl of fields) {
      const input = form.querySelector(`[name="${fl.path}"]`) as HTMLElement;
      expect(input, fl.path).not.toBeNull();
      expect(form.querySelector(`label[for="${input.id}"]`), fl.path).not.toBeNull();
    }
  });
  it("round-trips values and reads unparsable text as typed (for the server to reject)", () => {
    const form = makeForm();
    writeValues(form, fields, { "perception.n": 8, "perception.finetune": true, "env.name": "reach_obstacle" });
    (form.elements.namedItem("name") as HTMLInputElement).value = "my run";
    (form.elements.namedItem("env.camera.lookat") as HTMLInputElement).value = "1, x";
    const v = readValues(form, fields);
    expect(v).toMatchObject({ "perception.n": 8, "perception.finetune": true, "env.name": "reach_obstacle", name: "my run" });
    expect(v["env.camera.lookat"]).toBe("1, x");
  });
  it("puts a field error under its field and a section error under the fields it names", () => {
    const form = makeForm();
    const rest = showErrors(form, {
      "perception.omega": ["Input should be greater than or equal to 0"],
      perception: ["m (8) must not exceed n (6)"],
      bogus: ["unknown"],
    });
    expect(rest).toEqual({ bogus: ["unknown"] });
    const err = (p: string) => form.querySelector(`[data-path="${p}"] .field-error`)!.textContent;
    expect(err("perception.omega")).toBe("Input should be greater than or equal to 0");
    expect(err("perception.m")).toBe("m (8) must not exceed n (6)");
    expect(err("perception.n")).toBe("m (8) must not exceed n (6)");
    expect(err("perception.finetune")).toBe("");
    expect(form.querySelector("#f-perception-omega")!.getAttribute("aria-invalid")).toBe("true");
    clearErrors(form);
    expect(err("perception.omega")).toBe("");
    expect(form.querySelector("[aria-invalid]")).toBeNull();
  });
});

// The server's real RunConfig schema, when the pytest wrapper passes it (tests/web/test_unit.py).
const real = process.env.APRIL_SCHEMA_JSON;
describe.skipIf(!real)("the real RunConfig schema", () => {
  it("yields a field for every leaf with a default, and the paper's knobs", () => {
    const schema = JSON.parse(readFileSync(real as string, "utf8")) as JsonSchema;
    const fields = schemaToSections(schema).flatMap((s) => s.fields);
    const paths = fields.map((f) => f.path);
    for (const p of ["env.name", "input", "perception.n", "perception.m", "perception.omega", "seed", "budget.iterations"])
      expect(paths).toContain(p);
    expect(fields.find((f) => f.path === "input")?.options).toContain("perceived");
    expect(fields.length).toBeGreaterThan(40);
    const form = document.createElement("form");
    form.innerHTML = formHtml(schemaToSections(schema));
    expect(changedPaths(fields, readValues(form, fields))).toEqual([]); // untouched form = defaults
  });
});
