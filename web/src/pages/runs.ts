/**
 * Runs page: every run in a table, live through SSE (/api/events): filter by status, env, group and
 * config fields (applied by the server), sort by any column, select several to compare, and cancel,
 * retry or delete (with confirmation). A failed action's error shows in that run's row.
 */

import { ApiError, del, get, post, withQuery } from "../api";
import { esc, rafBatch, throttle } from "../dom";
import { fmtDuration, fmtNum, fmtPct, fmtTime } from "../format";
import { type Route, setQuery } from "../router";
import {
  duration,
  filterQuery,
  finalLen,
  finalSuccess,
  matches,
  mergeEvent,
  parseRunsQuery,
  type RunFilter,
  runsQueryString,
  type SortKey,
  sortRuns,
} from "../runs_model";
import { configSchema, confirmDialog, enumOf, errorBox, progressBar, quickRunTime, statusBadge } from "../shared";
import { subscribe } from "../sse";
import { ACTIVE, type Run, type RunsPage, STATUSES } from "../types";

const PAGE = 500;
/** Rows drawn beyond the visible ones, above and below (the table is virtualised: only rows near
 * the viewport are in the DOM, so layout costs the same for 50 or 5,000 runs). */
const OVERSCAN = 12;
const ROW_H = 44; // px; CSS fixes each row's height (table.runs tr.run), measured after the first draw

/** [sort key, header]; OPTIONAL columns give way on narrow windows (status and progress stay). */
const OPTIONAL = new Set<SortKey>(["env", "input", "n", "m", "omega", "seed", "started", "duration"]);
const COLUMNS: [SortKey | null, string][] = [
  [null, ""],
  ["id", "#"],
  ["name", "name / group"],
  ["env", "env"],
  ["input", "RL input"],
  ["n", "n"],
  ["m", "m"],
  ["omega", "ω"],
  ["seed", "seed"],
  ["status", "status"],
  ["progress", "progress"],
  ["final_len", "avg ep. length"],
  ["final_success", "success"],
  ["started", "started"],
  ["duration", "duration"],
  [null, "actions"],
];

/** server sort field (crud.SORTABLE) for each column the API sorts by; the rest sort here only */
const SERVER_SORT: Partial<Record<SortKey, string>> = {
  id: "id",
  name: "name",
  n: "n",
  m: "m",
  omega: "omega",
  seed: "seed",
  status: "status",
  started: "started_at",
};

function actionButtons(r: Run): string {
  const b: string[] = [];
  if (r.status === "queued" || r.status === "running")
    b.push(`<button type="button" data-act="cancel" aria-label="cancel run ${r.id}">cancel</button>`);
  if (r.status === "failed" || r.status === "cancelled" || r.status === "interrupted")
    b.push(`<button type="button" data-act="retry" aria-label="retry run ${r.id}">retry</button>`);
  b.push(`<button type="button" data-act="delete" class="danger" aria-label="delete run ${r.id}">delete</button>`);
  return b.join("");
}

function rowHtml(r: Run, index: number, selected: boolean, actionError: string | undefined): string {
  const err = actionError ?? (r.status === "failed" && r.error ? r.error.split("\n")[0] : "");
  return (
    `<tr class="run" data-id="${r.id}" data-status="${esc(r.status)}" aria-rowindex="${index + 2}">` +
    `<td class="pick"><input type="checkbox" aria-label="select run ${r.id}" ${selected ? "checked" : ""}></td>` +
    `<td class="num id">${r.id}</td>` +
    `<td class="name"><a href="#/runs/${r.id}">${esc(r.name)}</a><div class="sub">${esc(r.group)}</div></td>` +
    `<td class="opt">${esc(r.env)}</td><td class="opt">${esc(r.input)}</td>` +
    `<td class="num opt">${fmtNum(r.n)}</td><td class="num opt">${fmtNum(r.m)}</td><td class="num opt">${fmtNum(r.omega)}</td>` +
    `<td class="num opt">${r.seed}</td>` +
    `<td class="status">${statusBadge(r.status)}${err ? `<div class="run-error" role="alert" title="${esc(r.error ?? err)}">${esc(err)}</div>` : ""}</td>` +
    `<td class="prog">${progressBar(r)}</td>` +
    `<td class="num final">${fmtNum(finalLen(r))}</td><td class="num final">${fmtPct(finalSuccess(r))}</td>` +
    `<td class="opt">${fmtTime(r.started_at)}</td><td class="num dur opt">${fmtDuration(duration(r))}</td>` +
    `<td class="actions">${actionButtons(r)}</td></tr>`
  );
}

export function mountRuns(root: HTMLElement, route: Route): () => void {
  let { filter, sort } = parseRunsQuery(route.query);
  let runs = new Map<number, Run>();
  let order: number[] = [];
  let total = 0;
  const selected = new Set<number>();
  const actionErrors = new Map<number, string>();
  const dirty = new Set<number>();
  let loadError = "";
  let abort: AbortController | null = null;
  let loadedOnce = false;
  let readyOnce = false;
  let staleWhileLoading = false;

  root.innerHTML = `
    <section class="page runs-page">
      <div class="page-head">
        <h1>Runs <span class="count" aria-live="polite"></span></h1>
        <div class="head-actions">
          <a class="button" href="#/launch">Launch…</a>
          <button type="button" class="compare-btn" disabled>Compare selected</button>
          <button type="button" class="cancel-selected" disabled>Cancel selected</button>
          <button type="button" class="cancel-group" hidden>Cancel group</button>
        </div>
      </div>
      <form class="filters" aria-label="Filter runs">
        <label>status <select name="status"><option value="">any</option>${STATUSES.map((s) => `<option>${s}</option>`).join("")}</select></label>
        <label>env <select name="env"><option value="">any</option></select></label>
        <label>RL input <select name="input"><option value="">any</option></select></label>
        <label>group <input name="group" list="groups" size="14" autocomplete="off"></label>
        <label>n <input name="n" type="number" min="1" step="1" inputmode="numeric"></label>
        <label>m <input name="m" type="number" min="0" step="1" inputmode="numeric"></label>
        <label>ω <input name="omega" type="number" min="0" step="any" inputmode="decimal"></label>
        <label>config field <input name="param" placeholder="a2c.lr=0.001" size="14" spellcheck="false" autocomplete="off"></label>
        <button type="reset">clear</button>
        <datalist id="groups"></datalist>
      </form>
      <div class="load-error"></div>
      <section class="empty-state" hidden aria-labelledby="h-empty">
        <h2 id="h-empty">No runs yet</h2>
        <p>Launch a first run: the quick recipe trains a perceived reach run, smaller but still
          learning (<span class="quick-time">timing it…</span>); a paper table queues each of its rows over seeds.</p>
        <p class="empty-actions">
          <a class="button primary" href="#/launch?preset=quick">Quick run…</a>
          <a class="button" href="#/launch?reproduce=table2">Reproduce Table 2…</a>
          <a class="button" href="#/launch?reproduce=table3">Reproduce Table 3…</a>
          <a href="#/launch">or configure a run from scratch</a>
        </p>
      </section>
      <div class="table-wrap">
        <table class="runs" aria-rowcount="1">
          <thead><tr>${COLUMNS.map(([k, label]) =>
            k
              ? `<th scope="col" data-sort="${k}"${OPTIONAL.has(k) ? ' class="opt"' : ""}><button type="button">${esc(label)}</button></th>`
              : `<th scope="col">${esc(label)}</th>`,
          ).join("")}</tr></thead>
          <tbody></tbody>
        </table>
      </div>
      <p class="more" hidden><button type="button" class="load-more">Load more</button></p>
    </section>`;

  const $ = <T extends Element>(sel: string) => root.querySelector(sel) as T;
  const tbody = $<HTMLTableSectionElement>("tbody");
  const form = $<HTMLFormElement>("form.filters");
  const compareBtn = $<HTMLButtonElement>(".compare-btn");
  const cancelSelBtn = $<HTMLButtonElement>(".cancel-selected");
  const cancelGroupBtn = $<HTMLButtonElement>(".cancel-group");

  for (const [k, v] of Object.entries(filter)) {
    const el = form.elements.namedItem(k) as HTMLInputElement | null;
    if (el) el.value = v;
  }
  // the filter's env / RL-input choices come from the config schema, read after the runs (the list
  // is what the page waits for; the schema request must not compete with it)
  const fillChoices = () =>
    configSchema()
    .then((schema) => {
      const fill = (name: string, values: string[]) => {
        const sel = form.elements.namedItem(name) as HTMLSelectElement;
        sel.insertAdjacentHTML("beforeend", values.map((v) => `<option>${esc(v)}</option>`).join(""));
        sel.value = filter[name as keyof RunFilter] ?? "";
      };
      fill("env", enumOf(schema, "EnvName"));
      fill("input", enumOf(schema, "RLInput"));
    })
    .catch((e: ApiError) => {
      loadError = `config schema: ${e.message}`;
      drawHead();
    });

  function drawHead(): void {
    // an empty database (not an empty filter): say how to start instead of showing an empty table
    const empty = loadedOnce && !loadError && order.length === 0 && Object.keys(filterQuery(filter)).length === 0;
    const emptyState = $<HTMLElement>(".empty-state");
    if (empty && emptyState.hidden && !emptyState.dataset.timed) {
      emptyState.dataset.timed = "1";
      void quickRunTime().then((t) => {
        $(".quick-time").textContent = t;
      });
    }
    emptyState.hidden = !empty;
    $<HTMLElement>(".table-wrap").hidden = empty;
    $(".count").textContent = `(${order.length}${total > order.length ? ` of ${total}` : ""})`;
    $(".load-error").innerHTML = loadError ? errorBox(loadError) : "";
    ($(".more") as HTMLElement).hidden = total <= order.length;
    compareBtn.disabled = selected.size < 1;
    compareBtn.textContent = `Compare selected${selected.size ? ` (${selected.size})` : ""}`;
    const cancellable = [...selected].filter((id) => ACTIVE.has(runs.get(id)?.status ?? ""));
    cancelSelBtn.disabled = cancellable.length < 1;
    cancelSelBtn.textContent = `Cancel selected${cancellable.length ? ` (${cancellable.length})` : ""}`;
    const group = filter.group ?? "";
    const groupLive = [...runs.values()].filter((r) => r.group === group && ACTIVE.has(r.status)).length;
    cancelGroupBtn.hidden = !group || groupLive === 0;
    cancelGroupBtn.textContent = `Cancel group ${group}${groupLive ? ` (${groupLive})` : ""}`;
    for (const th of root.querySelectorAll<HTMLElement>("th[data-sort]")) {
      const on = th.dataset.sort === sort.key;
      th.setAttribute("aria-sort", on ? (sort.desc ? "descending" : "ascending") : "none");
    }
    const groups = new Set([...runs.values()].map((r) => r.group).filter(Boolean));
    $("#groups").innerHTML = [...groups].map((g) => `<option value="${esc(g)}">`).join("");
  }

  const wrap = $<HTMLElement>(".table-wrap");
  const table = $<HTMLTableElement>("table.runs");
  let rowH = ROW_H;
  let range: [number, number] = [-1, -1];

  function visibleRange(): [number, number] {
    const headH = table.tHead?.offsetHeight ?? 0;
    const top = Math.max(0, wrap.scrollTop - headH);
    const h = wrap.clientHeight || window.innerHeight;
    const first = Math.max(0, Math.floor(top / rowH) - OVERSCAN);
    return [first, Math.min(order.length, Math.ceil((top + h) / rowH) + OVERSCAN)];
  }

  /** Draw the rows near the viewport between two spacer rows that keep the scroll height. */
  function drawRows(force = false): void {
    const [a, b] = visibleRange();
    if (!force && a === range[0] && b === range[1]) return;
    range = [a, b];
    const spacer = (n: number) => (n > 0 ? `<tr class="spacer" aria-hidden="true"><td colspan="${COLUMNS.length}" style="height:${n * rowH}px"></td></tr>` : "");
    let html = spacer(a);
    for (let i = a; i < b; i++) html += rowHtml(runs.get(order[i]) as Run, i, selected.has(order[i]), actionErrors.get(order[i]));
    tbody.innerHTML = html + spacer(order.length - b);
    dirty.clear();
    const first = tbody.querySelector<HTMLElement>("tr.run");
    const measured = first?.getBoundingClientRect().height ?? rowH;
    if (measured > 0 && Math.abs(measured - rowH) > 0.5) {
      rowH = measured; // the CSS row height differs at this zoom/font: redraw with the real one
      drawRows(true);
    }
  }

  function drawAll(): void {
    order = sortRuns([...runs.values()], sort).map((r) => r.id);
    table.setAttribute("aria-rowcount", String(order.length + 1));
    drawRows(true);
    drawHead();
  }

  wrap.addEventListener("scroll", rafBatch(() => drawRows()), { passive: true });
  const onResize = rafBatch(() => drawRows());
  window.addEventListener("resize", onResize);

  const drawDirty = rafBatch(() => {
    for (const id of dirty) {
      const tr = tbody.querySelector(`tr[data-id="${id}"]`);
      const r = runs.get(id);
      if (!tr || !r) continue; // off-screen rows are drawn from the data when scrolled to
      tr.outerHTML = rowHtml(r, order.indexOf(id), selected.has(id), actionErrors.get(id));
    }
    dirty.clear();
  });

  async function load(append = false): Promise<void> {
    abort?.abort();
    abort = new AbortController();
    const serverSort = SERVER_SORT[sort.key];
    const url = withQuery("/api/runs", {
      ...filterQuery(filter),
      sort: serverSort ?? "id",
      order: serverSort && !sort.desc ? "asc" : "desc",
      limit: PAGE,
      offset: append ? runs.size : 0,
      config: "false", // the table never shows configs: most of a 500-run list's bytes
    });
    try {
      const t0 = performance.now();
      const page = await get<RunsPage>(url, abort.signal);
      if (!append) runs = new Map();
      for (const r of page.data) runs.set(r.id, r);
      total = page.count;
      if (!loadedOnce) void fillChoices();
      loadedOnce = true;
      if (staleWhileLoading) {
        staleWhileLoading = false;
        reload();
      }
      loadError = "";
      drawAll();
      root.dataset.loadedMs = String(Math.round(performance.now() - t0));
      root.dataset.ready = "1";
      // a mark once the drawn table has been laid out (the frame after the DOM change): the figure
      // `april bench web` reads as the page's load time
      requestAnimationFrame(() => setTimeout(() => performance.mark("april:runs-drawn", { detail: { rows: order.length } }), 0));
    } catch (e) {
      if ((e as Error).name === "AbortError") return;
      loadError = `Could not load runs: ${(e as Error).message}`;
      drawHead();
    }
  }

  const reload = throttle(() => void load(), 1000);

  function onFilter(): void {
    const fd = new FormData(form);
    filter = {};
    for (const [k, v] of fd.entries()) if (String(v).trim()) filter[k as keyof RunFilter] = String(v).trim();
    setQuery("runs", runsQueryString(filter, sort));
    void load();
  }
  let debounce: ReturnType<typeof setTimeout> | undefined;
  form.addEventListener("input", () => {
    clearTimeout(debounce);
    debounce = setTimeout(onFilter, 250);
  });
  form.addEventListener("reset", () => setTimeout(onFilter, 0));
  form.addEventListener("submit", (e) => {
    e.preventDefault();
    onFilter();
  });

  $("thead").addEventListener("click", (e) => {
    const th = (e.target as HTMLElement).closest<HTMLElement>("th[data-sort]");
    if (!th) return;
    const key = th.dataset.sort as SortKey;
    sort = { key, desc: sort.key === key ? !sort.desc : key === "id" || key === "started" };
    setQuery("runs", runsQueryString(filter, sort));
    if (total > runs.size && SERVER_SORT[key]) void load();
    else drawAll();
  });

  $(".load-more").addEventListener("click", () => void load(true));
  compareBtn.addEventListener("click", () => {
    location.hash = `#/compare?ids=${[...selected].sort((a, b) => a - b).join(",")}`;
  });

  /** One request for many runs (POST /api/runs/cancel): queued ones first, so stopping a running one
   * does not start the next run of the group. */
  async function cancelMany(body: { ids?: number[]; group?: string }, what: string): Promise<void> {
    if (!(await confirmDialog(`Cancel ${what}? Queued runs are cancelled now, running ones stop within seconds.`, "Cancel runs")))
      return;
    try {
      await post("/api/runs/cancel", body);
      loadError = "";
    } catch (err) {
      loadError = `cancel: ${err instanceof Error ? err.message : String(err)}`;
    }
    void load();
  }
  cancelSelBtn.addEventListener("click", () => {
    const ids = [...selected].filter((id) => ACTIVE.has(runs.get(id)?.status ?? ""));
    void cancelMany({ ids }, `${ids.length} selected run${ids.length === 1 ? "" : "s"}`);
  });
  cancelGroupBtn.addEventListener("click", () => {
    const group = filter.group ?? "";
    if (group) void cancelMany({ group }, `every queued or running run of group ${group}`);
  });

  async function act(id: number, action: string): Promise<void> {
    const r = runs.get(id);
    if (!r) return;
    if (action === "delete" && !(await confirmDialog(`Delete run ${id} "${r.name}" with its metrics and artifacts?`, "Delete")))
      return;
    if (action === "cancel" && r.status === "running" && !(await confirmDialog(`Stop run ${id} "${r.name}" now? It can be retried later from its last checkpoint.`, "Stop run")))
      return;
    actionErrors.delete(id);
    try {
      if (action === "delete") {
        await del(`/api/runs/${id}`);
        runs.delete(id);
        selected.delete(id);
        total = Math.max(0, total - 1);
        drawAll();
        return;
      }
      const updated = await post<Run>(`/api/runs/${id}/${action}`);
      if (updated && typeof updated === "object" && "id" in updated) {
        if (updated.id === id) runs.set(id, updated);
        else runs.set(updated.id, updated); // a retry may make a new run
      }
      drawAll();
    } catch (e) {
      actionErrors.set(id, `${action} failed: ${(e as Error).message}`);
      dirty.add(id);
      drawDirty();
    }
  }

  tbody.addEventListener("click", (e) => {
    const t = e.target as HTMLElement;
    const tr = t.closest<HTMLElement>("tr[data-id]");
    if (!tr) return;
    const id = Number(tr.dataset.id);
    if (t instanceof HTMLInputElement && t.type === "checkbox") {
      if (t.checked) selected.add(id);
      else selected.delete(id);
      drawHead();
      return;
    }
    const btn = t.closest<HTMLButtonElement>("button[data-act]");
    if (btn) void act(id, btn.dataset.act as string);
  });

  const unsubscribe = subscribe("/api/events?kinds=status,progress,deleted", (ev) => {
    if (ev.kind === "ready") {
      // the stream is live from here; a list read before this moment may have missed a change
      if (loadedOnce && !readyOnce) reload();
      readyOnce = true;
      return;
    }
    if (!loadedOnce) {
      staleWhileLoading = true; // the list in flight may predate this event: read it again after
      return;
    }
    const id = Number(ev.data.run_id ?? (ev.data.run as Run | undefined)?.id);
    if (!Number.isFinite(id)) return;
    if (ev.kind === "deleted") {
      if (runs.delete(id)) drawAll();
      return;
    }
    if (ev.kind !== "status" && ev.kind !== "progress" && ev.kind !== "created") return;
    const r = runs.get(id);
    if (!r) {
      reload(); // a new run (or one outside what was loaded): let the server filter and sort it
      return;
    }
    const next = mergeEvent(r, ev.data);
    if (!next) return;
    runs.set(id, next);
    if (!matches(next, filter)) {
      runs.delete(id);
      drawAll();
    } else if (ev.kind === "status") {
      // a status change can end a run: fetch it whole (final metrics, error) and re-sort
      get<Run>(`/api/runs/${id}`)
        .then((full) => {
          runs.set(id, full);
          drawAll();
        })
        .catch((e: ApiError) => {
          if (e.status === 404) runs.delete(id); // deleted meanwhile
          else actionErrors.set(id, `could not refresh: ${e.message}`);
          drawAll();
        });
    } else {
      dirty.add(id);
      drawDirty();
    }
  });

  // running rows' durations tick once a second
  const ticker = setInterval(() => {
    for (const r of runs.values()) {
      if (!ACTIVE.has(r.status) || !r.started_at) continue;
      const cell = tbody.querySelector(`tr[data-id="${r.id}"] td.dur`);
      if (cell) cell.textContent = fmtDuration(duration(r));
    }
  }, 1000);

  // list and stream start together; a change seen before the list arrived triggers one re-read
  void load();

  return () => {
    window.removeEventListener("resize", onResize);
    unsubscribe();
    clearInterval(ticker);
    abort?.abort();
  };
}
