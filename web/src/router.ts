/** Hash routes: `#/runs?…`, `#/launch`, `#/runs/{id}`, `#/compare?…`; anything else is not found. */

export type Cleanup = () => void;

export interface Route {
  page: "runs" | "launch" | "run" | "compare" | "notfound";
  id?: number;
  query: URLSearchParams;
  /** what was asked for, for the not-found page: `#/nonexistent` or `/nonexistent/page` */
  asked?: string;
}

/** The page a location shows. The app lives at `/` (or `/index.html`): another path the server
 * answered with the app (`/nonexistent/page`) is not found, as is an unknown hash. */
export function parseHash(hash: string, pathname = "/"): Route {
  const [path, qs] = hash.replace(/^#/, "").split("?", 2);
  const parts = path.split("/").filter(Boolean);
  const query = new URLSearchParams(qs ?? "");
  if (pathname !== "/" && pathname !== "/index.html") return { page: "notfound", query, asked: pathname };
  if (parts.length === 0 || (parts.length === 1 && parts[0] === "runs")) return { page: "runs", query };
  if (parts.length === 2 && parts[0] === "runs" && /^\d+$/.test(parts[1])) return { page: "run", id: Number(parts[1]), query };
  if (parts.length === 1 && parts[0] === "launch") return { page: "launch", query };
  if (parts.length === 1 && parts[0] === "compare") return { page: "compare", query };
  return { page: "notfound", query, asked: `#${path}` };
}

/** Replace the hash query without adding a history entry per keystroke. */
export function setQuery(page: string, qs: string): void {
  const next = `#/${page}${qs ? `?${qs}` : ""}`;
  if (location.hash !== next) history.replaceState(null, "", next);
}
