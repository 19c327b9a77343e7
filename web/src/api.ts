/**
 * The typed HTTP client of the server's REST API under /api (its OpenAPI schema is the contract).
 *
 * Every failure becomes an {@link ApiError} carrying the HTTP status, a readable message and, for a
 * 422, the field errors keyed by dotted config path (`perception.m`), so the page can show each
 * message where it belongs instead of swallowing it.
 */

export class ApiError extends Error {
  constructor(
    public status: number,
    message: string,
    /** dotted field path (`perception.m`, or `""` for the whole body) → messages */
    public fields: Record<string, string[]> = {},
  ) {
    super(message);
    this.name = "ApiError";
  }
}

interface FastApiIssue {
  loc?: (string | number)[];
  msg?: string;
  message?: string;
  field?: string;
}

/** The dotted field path of a FastAPI/pydantic error location: ["body","perception","m"] → "perception.m". */
export function locToPath(loc: (string | number)[] | string | undefined): string {
  if (loc === undefined) return "";
  if (typeof loc === "string") return loc;
  const parts = loc.map(String);
  if (parts[0] === "body" || parts[0] === "query" || parts[0] === "path") parts.shift();
  return parts.filter((p) => p !== "__root__").join(".");
}

/** Strip pydantic's "Value error, " prefix. */
function cleanMsg(m: string): string {
  return m.replace(/^Value error, /, "");
}

/** Turn an error response body into (message, field errors). Accepts FastAPI's shapes and plain text. */
export function parseErrorBody(status: number, body: unknown, fallback: string): ApiError {
  const fields: Record<string, string[]> = {};
  let message = fallback;
  const add = (path: string, msg: string) => (fields[path] ??= []).push(cleanMsg(msg));
  if (body && typeof body === "object") {
    const detail = (body as { detail?: unknown }).detail ?? (body as { errors?: unknown }).errors;
    if (Array.isArray(detail)) {
      for (const d of detail as FastApiIssue[]) {
        const path = d.field ?? locToPath(d.loc);
        add(path === "body" ? "" : path, d.msg ?? d.message ?? "invalid");
      }
      message = Object.entries(fields)
        .map(([p, ms]) => `${p || "config"}: ${ms.join("; ")}`)
        .join("\n");
    } else if (typeof detail === "string") {
      message = detail;
    } else if (detail && typeof detail === "object") {
      const d = detail as { message?: string; errors?: FastApiIssue[] };
      if (Array.isArray(d.errors)) for (const e of d.errors) add(e.field ?? locToPath(e.loc), e.msg ?? "invalid");
      message = d.message ?? JSON.stringify(detail);
    }
  } else if (typeof body === "string" && body.trim()) {
    message = body.trim().slice(0, 500);
  }
  return new ApiError(status, message, fields);
}

/** JSON headers. No token here: a page opened with `?token=` gets the server's cookie, which
 * same-origin fetches and EventSource send by themselves (server/auth.py). */
function headers(json: boolean): HeadersInit {
  const hd: Record<string, string> = { Accept: "application/json" };
  if (json) hd["Content-Type"] = "application/json";
  return hd;
}

/** One request; JSON in and out. Throws ApiError on a non-2xx answer or a network failure. */
export async function request<T>(method: string, path: string, body?: unknown, signal?: AbortSignal): Promise<T> {
  const pre = method === "GET" ? takePrefetch(path) : null;
  let res: Response;
  try {
    res = await (pre ??
      fetch(path, {
        method,
        headers: headers(body !== undefined),
        body: body === undefined ? undefined : JSON.stringify(body),
        signal,
      }));
  } catch (e) {
    if ((e as Error).name === "AbortError") throw e;
    throw new ApiError(0, `${method} ${path}: the server did not answer (${(e as Error).message})`);
  }
  return readResponse<T>(method, path, res);
}

/** A GET that index.html started before the app loaded, taken once if its URL matches. */
function takePrefetch(path: string): Promise<Response> | null {
  const w = window as unknown as { __aprilPrefetch?: { url: string; response: Promise<Response> } };
  const pre = typeof window === "undefined" ? undefined : w.__aprilPrefetch;
  if (!pre || pre.url !== path) return null;
  delete w.__aprilPrefetch;
  return pre.response;
}

async function readResponse<T>(method: string, path: string, res: Response): Promise<T> {
  const text = await res.text();
  let data: unknown = text;
  if (text && (res.headers.get("content-type") ?? "").includes("json")) {
    try {
      data = JSON.parse(text);
    } catch {
      /* keep the text */
    }
  }
  if (!res.ok) throw parseErrorBody(res.status, data, `${method} ${path}: HTTP ${res.status} ${res.statusText}`);
  return data as T;
}

export const get = <T>(path: string, signal?: AbortSignal) => request<T>("GET", path, undefined, signal);
export const post = <T>(path: string, body?: unknown) => request<T>("POST", path, body ?? {});
export const del = <T>(path: string) => request<T>("DELETE", path);

/** Build `path?k=v&…`, skipping empty values; arrays become comma lists. */
export function withQuery(path: string, q: Record<string, unknown>): string {
  const sp = new URLSearchParams();
  for (const [k, v] of Object.entries(q)) {
    if (v === undefined || v === null || v === "") continue;
    sp.set(k, Array.isArray(v) ? v.join(",") : String(v));
  }
  const s = sp.toString();
  return s ? `${path}?${s}` : path;
}
