/**
 * RunConfig JSON schema (pydantic's, from GET /api/config/schema) → a flat list of form fields.
 *
 * The launch form is built from the server's schema, never a hand-copied list: each leaf property
 * becomes a {@link Field} with its dotted path, widget kind, default, bounds and description;
 * nested models become sections. Values typed into the form are parsed back into JSON values
 * ({@link parseValue}) and sent whole ({@link nestConfig}).
 */

export type JsonSchema = {
  $ref?: string;
  $defs?: Record<string, JsonSchema>;
  type?: string | string[];
  properties?: Record<string, JsonSchema>;
  anyOf?: JsonSchema[];
  allOf?: JsonSchema[];
  enum?: unknown[];
  const?: unknown;
  items?: JsonSchema;
  prefixItems?: JsonSchema[];
  default?: unknown;
  description?: string;
  title?: string;
  minimum?: number;
  maximum?: number;
  exclusiveMinimum?: number;
  exclusiveMaximum?: number;
  minLength?: number;
  maxLength?: number;
  minItems?: number;
  maxItems?: number;
};

export type FieldKind = "text" | "integer" | "number" | "boolean" | "enum" | "list";

export interface Field {
  path: string; // dotted, e.g. "perception.omega"
  section: string; // "" for top-level fields, else the first path part
  label: string;
  kind: FieldKind;
  nullable: boolean;
  default: unknown;
  description: string;
  options?: string[]; // enum values
  itemKind?: "integer" | "number" | "text"; // list items
  length?: number; // fixed tuple length
  min?: number;
  max?: number;
  exclusiveMin?: number;
  exclusiveMax?: number;
  minLength?: number;
  maxLength?: number;
  minItems?: number; // lists
}

export interface Section {
  name: string; // "" top level, else e.g. "perception" or "env.camera"
  title: string;
  description: string;
  fields: Field[];
}

function resolve(s: JsonSchema, root: JsonSchema): JsonSchema {
  let cur = s;
  for (let i = 0; i < 16 && cur.$ref; i++) {
    const name = cur.$ref.split("/").pop() ?? "";
    const target = root.$defs?.[name];
    if (!target) throw new Error(`config schema: unresolved $ref ${cur.$ref}`);
    const { $ref: _r, ...rest } = cur;
    void _r;
    cur = { ...target, ...rest };
  }
  if (cur.allOf && cur.allOf.length === 1) {
    const { allOf, ...rest } = cur;
    cur = { ...resolve(allOf[0], root), ...rest };
  }
  return cur;
}

function scalarKind(s: JsonSchema): FieldKind | null {
  if (s.enum || s.const !== undefined) return "enum";
  const t = Array.isArray(s.type) ? s.type.find((x) => x !== "null") : s.type;
  if (t === "integer") return "integer";
  if (t === "number") return "number";
  if (t === "boolean") return "boolean";
  if (t === "string") return "text";
  if (t === "array") return "list";
  return null;
}

function humanize(key: string): string {
  return key.replace(/_/g, " ");
}

/** Walk the schema into sections of leaf fields, in the schema's own property order. */
export function schemaToSections(root: JsonSchema): Section[] {
  const sections: Section[] = [];
  const walk = (obj: JsonSchema, prefix: string, title: string, description: string) => {
    const sec: Section = { name: prefix, title, description, fields: [] };
    sections.push(sec);
    for (const [key, raw] of Object.entries(obj.properties ?? {})) {
      const path = prefix ? `${prefix}.${key}` : key;
      let s = resolve(raw, root);
      let nullable = false;
      if (s.anyOf) {
        const nonNull = s.anyOf.filter((a) => a.type !== "null");
        nullable = nonNull.length < s.anyOf.length;
        if (nonNull.length === 1) s = { ...resolve(nonNull[0], root), ...withoutAnyOf(s) };
      }
      if (s.properties) {
        walk(s, path, s.title ?? humanize(key), raw.description ?? s.description ?? "");
        continue;
      }
      const kind = scalarKind(s);
      if (!kind) continue; // a shape the form cannot edit; the server default applies
      const f: Field = {
        path,
        section: prefix,
        label: humanize(key),
        kind,
        nullable,
        default: raw.default ?? s.default ?? null,
        description: raw.description ?? s.description ?? "",
        min: s.minimum,
        max: s.maximum,
        exclusiveMin: s.exclusiveMinimum,
        exclusiveMax: s.exclusiveMaximum,
        minLength: s.minLength,
        maxLength: s.maxLength,
        minItems: s.minItems,
      };
      if (kind === "enum") f.options = (s.enum ?? [s.const]).map(String);
      if (kind === "list") {
        const item = s.prefixItems?.[0] ?? s.items ?? {};
        const ik = scalarKind(resolve(item, root));
        f.itemKind = ik === "integer" || ik === "number" ? ik : "text";
        if (s.prefixItems) f.length = s.prefixItems.length;
      }
      sec.fields.push(f);
    }
  };
  walk(root, "", "Run", root.description ?? "");
  return sections.filter((s) => s.fields.length > 0);
}

function withoutAnyOf(s: JsonSchema): JsonSchema {
  const { anyOf: _a, ...rest } = s;
  void _a;
  return rest;
}

/** A JSON value → the text shown in its input. */
export function formatValue(_f: Field, v: unknown): string {
  if (v === null || v === undefined) return "";
  if (Array.isArray(v)) return v.join(", ");
  return String(v);
}

/** Parse the text of an input into the JSON value to send; `{error}` when it cannot be parsed. */
export function parseValue(f: Field, text: string | boolean): { value: unknown } | { error: string } {
  if (f.kind === "boolean") return { value: Boolean(text) };
  const t = String(text).trim();
  if (t === "") {
    if (f.nullable) return { value: null };
    if (f.kind === "text") return { value: "" };
    if (f.kind === "list" && !f.length && !f.minItems) return { value: [] }; // an empty list is a value
    return { error: "a value is required" };
  }
  switch (f.kind) {
    case "integer": {
      const n = Number(t);
      return Number.isInteger(n) ? { value: n } : { error: `'${t}' is not a whole number` };
    }
    case "number": {
      const n = Number(t);
      return Number.isFinite(n) ? { value: n } : { error: `'${t}' is not a number` };
    }
    case "list": {
      const parts = t.split(/[\s,]+/).filter(Boolean);
      if (f.itemKind === "text") return { value: parts };
      const nums = parts.map(Number);
      const bad = parts.find((_p, i) => !Number.isFinite(nums[i]) || (f.itemKind === "integer" && !Number.isInteger(nums[i])));
      if (bad !== undefined) return { error: `'${bad}' is not ${f.itemKind === "integer" ? "a whole number" : "a number"}` };
      return { value: nums };
    }
    default:
      return { value: t };
  }
}

/** Parse a comma list of numbers for sweep axes: "0, 0.5, 1" → [0, 0.5, 1]; "0-2" (integers) → [0, 1, 2]. */
export function parseList(text: string, integer: boolean): number[] | { error: string } {
  const out: number[] = [];
  for (const part of text.split(/[\s,]+/).filter(Boolean)) {
    const range = integer ? /^(\d+)\s*(?:-|\.\.)\s*(\d+)$/.exec(part) : null;
    if (range) {
      const [a, b] = [Number(range[1]), Number(range[2])];
      if (b < a || b - a > 1000) return { error: `range '${part}' must go up and span at most 1000` };
      for (let i = a; i <= b; i++) out.push(i);
      continue;
    }
    const n = Number(part);
    if (!Number.isFinite(n) || (integer && !Number.isInteger(n)))
      return { error: `'${part}' is not ${integer ? "a whole number" : "a number"}` };
    out.push(n);
  }
  return out;
}

export function getPath(obj: unknown, path: string): unknown {
  let cur: unknown = obj;
  for (const k of path.split(".")) {
    if (cur === null || typeof cur !== "object") return undefined;
    cur = (cur as Record<string, unknown>)[k];
  }
  return cur;
}

export function setPath(obj: Record<string, unknown>, path: string, value: unknown): void {
  const keys = path.split(".");
  let cur = obj;
  for (const k of keys.slice(0, -1)) {
    if (typeof cur[k] !== "object" || cur[k] === null) cur[k] = {};
    cur = cur[k] as Record<string, unknown>;
  }
  cur[keys[keys.length - 1]] = value;
}

function same(a: unknown, b: unknown): boolean {
  return JSON.stringify(a) === JSON.stringify(b);
}

/**
 * Every value the form shows, as a nested RunConfig body. All of them are sent, defaults included,
 * so the server validates exactly what the user sees (a cross-field check such as m ≤ n must not
 * depend on which side was left at its default).
 */
export function nestConfig(fields: Field[], values: Record<string, unknown>): Record<string, unknown> {
  const out: Record<string, unknown> = {};
  for (const f of fields) if (f.path in values) setPath(out, f.path, values[f.path]);
  return out;
}

/** The dotted paths whose value differs from the schema's default (marked in the form). */
export function changedPaths(fields: Field[], values: Record<string, unknown>): string[] {
  return fields.filter((f) => f.path in values && !same(values[f.path], f.default)).map((f) => f.path);
}

/** A nested config (a preset, a run's config) → dotted values for the known fields. */
export function flattenConfig(fields: Field[], config: unknown): Record<string, unknown> {
  const out: Record<string, unknown> = {};
  for (const f of fields) {
    const v = getPath(config, f.path);
    if (v !== undefined) out[f.path] = v;
  }
  return out;
}
