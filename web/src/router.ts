/** Hash routes: `#/runs?…`, `#/launch`, `#/runs/{id}`, `#/compare?…`. */

export type Cleanup = () => void;

export interface Route {
  page: "runs" | "launch" | "run" | "compare";
  id?: number;
  query: URLSearchParams;
}

export function parseHash(hash: string): Route {
  const [path, qs] = hash.replace(/^#/, "").split("?", 2);
  const parts = path.split("/").filter(Boolean);
  const query = new URLSearchParams(qs ?? "");
  if (parts[0] === "runs" && parts[1] && /^\d+$/.test(parts[1])) return { page: "run", id: Number(parts[1]), query };
  if (parts[0] === "launch") return { page: "launch", query };
  if (parts[0] === "compare") return { page: "compare", query };
  return { page: "runs", query };
}

/** Replace the hash query without adding a history entry per keystroke. */
export function setQuery(page: string, qs: string): void {
  const next = `#/${page}${qs ? `?${qs}` : ""}`;
  if (location.hash !== next) history.replaceState(null, "", next);
}
