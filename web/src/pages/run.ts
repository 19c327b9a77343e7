/**
 * Run page: one run's config, status, error and log tail; live charts of every metric it reports
 * (smoothing; x by step or wall time); final figures; the reconstructions grid; the episode list.
 * Live through /api/runs/{id}/events. The 3-D viewer (viser, `GET /api/viewer`) is embedded in
 * #viewer at this run; an episode row's "view" button switches the open viewer to that episode in
 * place (POST /api/viewer/show for the iframe's named tab, no reload; docs/viewer.md).
 */

import { ApiError, del, get, post, withQuery } from "../api";
import { Chart, PALETTE } from "../chart";
import { esc, throttle } from "../dom";
import { type Estimate, fmtBytes, fmtDuration, fmtNum, fmtPct, fmtTime } from "../format";
import { chartData, MetricStore, sections } from "../metrics_model";
import type { Cleanup, Route } from "../router";
import { duration, mergeEvent } from "../runs_model";
import { confirmDialog, errorBox, progressBar, runErrorBox, statusBadge } from "../shared";
import { subscribe } from "../sse";
import { ACTIVE, type ArtifactInfo, type EpisodeSummary, type MetricsPage, type Run, type ViewerInfo } from "../types";
import { newViewerTab, showInViewer, viewerSrc } from "../viewer_api";
import { showNotFound } from "./notfound";

const IMAGE = /\.(png|jpe?g|gif|webp)$/i;
/** New uPlot charts built per frame; the rest follow on the next frames. */
const NEW_CHARTS_PER_FRAME = 3;

/** The run is read first: a run that does not exist is one not-found page (no sections, no
 * stream, no viewer that could show another run); one that does gets the page. */
export function mountRun(root: HTMLElement, route: Route): Cleanup {
  const id = route.id as number;
  let inner: Cleanup | null = null;
  let left = false;
  root.innerHTML = `<section class="page run-page"><h1 class="run-title">Run #${id}</h1><p class="loading">loading…</p></section>`;
  get<Run>(`/api/runs/${id}`)
    .then((run) => {
      if (!left) inner = mountRunPage(root, id, run);
    })
    .catch((e: unknown) => {
      if (left) return;
      if (e instanceof ApiError && e.status === 404)
        showNotFound(root, `run ${id}`, "It may have been deleted, or the link has a mistyped id.");
      else inner = mountRunPage(root, id, null); // the server did not answer: the page retries as its stream reconnects
    });
  return () => {
    left = true;
    inner?.();
  };
}

function mountRunPage(root: HTMLElement, id: number, first: Run | null): Cleanup {
  const store = new MetricStore();
  const charts = new Map<string, Chart>();
  let run: Run | null = first;
  let expectedS: number | null = null; // earlier runs' time for this config (POST /api/estimate): the time left at the start
  let estimateAsked = false;
  let gone = false; // deleted elsewhere while this page was open (its `deleted` event): nothing redraws it
  let smoothing = Number(localStorage.getItem("april.smoothing") ?? "0");
  let xAxis: "step" | "wall" = (localStorage.getItem("april.xaxis") as "step" | "wall") ?? "step";
  let closed = false;
  let viewerUrl: string | null = null;
  let viewerEpisode: number | undefined;
  const viewerTab = newViewerTab(); // names this page's viewer tab, so "view" switches it in place

  root.innerHTML = `
    <section class="page run-page">
      <div class="page-head">
        <h1 class="run-title">Run #${id}</h1>
        <div class="head-actions run-actions"></div>
      </div>
      <div class="run-status"></div>
      <div class="action-error"></div>
      <section class="viewer-slot" id="viewer" aria-labelledby="h-viewer"><h2 id="h-viewer">3-D viewer</h2><div class="viewer-body"><p class="empty">loading…</p></div></section>
      <div class="run-grid">
        <section class="metrics" aria-labelledby="h-metrics">
          <div class="section-head">
            <h2 id="h-metrics">Metrics</h2>
            <div class="chart-controls">
              <label>smoothing <input type="range" class="smoothing" min="0" max="0.99" step="0.01" value="${smoothing}"> <output class="smoothing-v">${smoothing}</output></label>
              <label>x axis <select class="xaxis"><option value="step">step</option><option value="wall">wall time (s)</option></select></label>
              <label>keys <input type="search" class="key-filter" placeholder="filter, e.g. loss" size="12"></label>
            </div>
          </div>
          <div class="metrics-error"></div>
          <div class="finals"></div>
          <div class="chart-sections"><p class="empty">no metrics yet</p></div>
        </section>
        <aside class="side">
          <section aria-labelledby="h-recon"><h2 id="h-recon">Reconstructions</h2><div class="recon"><p class="empty">none yet</p></div></section>
          <section aria-labelledby="h-episodes"><h2 id="h-episodes">Episodes</h2><div class="episodes"><p class="empty">none yet</p></div></section>
          <section aria-labelledby="h-artifacts"><h2 id="h-artifacts">Artifacts</h2><div class="artifacts"><p class="empty">none yet</p></div></section>
          <details class="config-box"><summary>Config</summary><pre class="config"></pre></details>
          <details class="log-box"><summary>Log tail</summary><pre class="log"></pre></details>
        </aside>
      </div>
    </section>`;
  const $ = <T extends Element>(sel: string) => root.querySelector(sel) as T;
  ($(".xaxis") as HTMLSelectElement).value = xAxis;

  function drawRun(): void {
    if (!run) return;
    const r = run;
    $(".run-title").innerHTML = `Run #${r.id} ${esc(r.name)} ${statusBadge(r.status)}`;
    document.title = `#${r.id} ${r.name} · APRiL Lab`;
    $(".run-status").innerHTML =
      `<dl class="facts">` +
      `<div><dt>group</dt><dd>${r.group ? `<a href="#/runs?group=${encodeURIComponent(r.group)}">${esc(r.group)}</a>` : "–"}</dd></div>` +
      `<div><dt>env</dt><dd>${esc(r.env)}</dd></div><div><dt>RL input</dt><dd>${esc(r.input)}</dd></div>` +
      `<div><dt>n / m / ω</dt><dd>${fmtNum(r.n)} / ${fmtNum(r.m)} / ${fmtNum(r.omega)}</dd></div>` +
      `<div><dt>seed</dt><dd>${r.seed}</dd></div>` +
      `<div><dt>started</dt><dd>${fmtTime(r.started_at)}</dd></div>` +
      `<div><dt>duration</dt><dd class="dur">${fmtDuration(duration(r))}</dd></div>` +
      `<div><dt>attempts</dt><dd>${r.attempts}</dd></div>` +
      `</dl><div class="run-progress">${progressBar(r, Date.now(), expectedS)} <span class="message">${esc(r.message)}</span></div>` +
      (r.error ? runErrorBox(r.error) : "");
    const acts: string[] = [];
    if (r.status === "queued" || r.status === "running") acts.push(`<button type="button" data-act="cancel">Cancel</button>`);
    else if (r.status !== "succeeded") acts.push(`<button type="button" data-act="retry">Retry</button>`);
    acts.push(`<button type="button" data-act="delete" class="danger">Delete</button>`);
    if (r.group) acts.push(`<a class="button" href="#/compare?group=${encodeURIComponent(r.group)}">Compare group</a>`);
    $(".run-actions").innerHTML = acts.join("");
    $(".config").textContent = JSON.stringify(r.config, null, 2);
    drawFinals();
    if (!estimateAsked && ACTIVE.has(r.status) && r.config) {
      estimateAsked = true;
      post<Estimate>("/api/estimate", r.config)
        .then((e) => {
          expectedS = e.seconds;
          if (e.seconds !== null && !gone) drawRun();
        })
        .catch(() => {}); // no estimate: the time left comes from the pace alone
    }
  }

  function drawFinals(): void {
    const f = run?.final;
    if (!f || !Object.keys(f).length) {
      $(".finals").innerHTML = "";
      return;
    }
    $(".finals").innerHTML =
      `<table class="kv"><caption>Final evaluation</caption><tbody>` +
      Object.entries(f)
        .map(([k, v]) => `<tr><th scope="row">${esc(k)}</th><td class="num">${k.endsWith("success") ? fmtPct(v) : fmtNum(v, 4)}</td></tr>`)
        .join("") +
      `</tbody></table>`;
  }

  function chartFor(key: string, container: HTMLElement): Chart {
    let c = charts.get(key);
    if (!c) {
      c = new Chart(container, { title: key, xLabel: xAxis === "step" ? "step" : "wall time (s)", lines: lines() });
      c.el.dataset.key = key;
      charts.set(key, c);
    }
    return c;
  }

  const lines = () =>
    smoothing > 0
      ? [{ label: "raw", color: PALETTE[0], edge: true }, { label: `smoothed ${smoothing}`, color: PALETTE[0] }]
      : [{ label: "value", color: PALETTE[0] }];

  function updateChart(key: string): void {
    const s = store.series.get(key);
    const c = charts.get(key);
    if (!s || !c) return;
    const [x, y] = chartData(s, xAxis, store.t0(), smoothing);
    c.setData(smoothing > 0 ? [x, s.value.slice(), y] : [x, y]);
  }

  /** Lay out sections and charts for the keys present (new keys add charts; existing update). */
  function drawCharts(all = false): void {
    const filter = ($(".key-filter") as HTMLInputElement).value.trim().toLowerCase();
    const keys = [...store.series.keys()].filter((k) => !filter || k.toLowerCase().includes(filter));
    const box = $(".chart-sections");
    const secs = sections(keys);
    if (!secs.length) {
      box.innerHTML = `<p class="empty">${store.series.size ? "no metric matches the filter" : "no metrics yet"}</p>`;
      for (const c of charts.values()) c.destroy();
      charts.clear();
      return;
    }
    box.querySelector(".empty")?.remove();
    const wanted = new Set(secs.flatMap(([, ks]) => ks));
    for (const [k, c] of charts) if (!wanted.has(k)) (c.destroy(), charts.delete(k));
    const dirty = new Set(all ? wanted : store.takeDirty());
    let created = 0;
    let more = false;
    if (all) store.takeDirty();
    for (const [prefix, ks] of secs) {
      let sec = box.querySelector<HTMLElement>(`section[data-prefix="${CSS.escape(prefix)}"]`);
      if (!sec) {
        sec = document.createElement("section");
        sec.dataset.prefix = prefix;
        sec.className = "chart-section";
        sec.innerHTML = `<h3>${esc(prefix)}</h3><div class="charts"></div>`;
        box.append(sec);
      }
      const grid = sec.querySelector(".charts") as HTMLElement;
      for (const k of ks) {
        const isNew = !charts.has(k);
        if (isNew && created >= NEW_CHARTS_PER_FRAME) {
          more = true; // the rest next frame: a dozen new charts at once would block input
          continue;
        }
        chartFor(k, grid);
        if (isNew) created++;
        if (isNew || dirty.has(k)) updateChart(k);
      }
    }
    if (more) requestAnimationFrame(() => drawCharts());
    for (const sec of box.querySelectorAll<HTMLElement>("section[data-prefix]"))
      if (!secs.some(([p]) => p === sec.dataset.prefix)) sec.remove();
    root.dataset.points = String([...charts.values()].reduce((a, c) => a + c.points(), 0));
  }

  const redraw = throttle(() => drawCharts(), 300);

  function rebuildCharts(): void {
    for (const c of charts.values()) c.destroy();
    charts.clear();
    $(".chart-sections").replaceChildren();
    drawCharts(true);
  }

  $(".smoothing").addEventListener("input", (e) => {
    smoothing = Number((e.target as HTMLInputElement).value);
    $(".smoothing-v").textContent = String(smoothing);
    localStorage.setItem("april.smoothing", String(smoothing));
    rebuildCharts();
  });
  $(".xaxis").addEventListener("change", (e) => {
    xAxis = (e.target as HTMLSelectElement).value as "step" | "wall";
    localStorage.setItem("april.xaxis", xAxis);
    rebuildCharts();
  });
  $(".key-filter").addEventListener("input", () => drawCharts(true));

  async function loadRun(): Promise<void> {
    try {
      const got = await get<Run>(`/api/runs/${id}`);
      if (gone) return;
      run = got;
      drawRun();
    } catch (e) {
      if (!gone) $(".run-status").innerHTML = errorBox(`Run ${id}: ${(e as ApiError).message}`);
    }
  }

  async function loadMetrics(): Promise<void> {
    try {
      const page = await get<MetricsPage>(
        withQuery(`/api/runs/${id}/metrics`, { since_step: store.sinceStep() ?? undefined, max_points: 2000 }),
      );
      store.loadPage(page);
      $(".metrics-error").innerHTML = "";
      drawCharts();
    } catch (e) {
      $(".metrics-error").innerHTML = errorBox(`metrics: ${(e as ApiError).message}`);
    }
  }

  async function loadEpisodes(): Promise<void> {
    try {
      const eps = await get<EpisodeSummary[] | { data: EpisodeSummary[] }>(`/api/runs/${id}/episodes?limit=500`);
      const list = Array.isArray(eps) ? eps : eps.data;
      $(".episodes").innerHTML = list.length
        ? `<div class="table-wrap short"><table class="compact"><thead><tr><th scope="col">phase</th><th scope="col">#</th><th scope="col">length</th><th scope="col">success</th><th scope="col"><span class="sr-only">3-D viewer</span></th></tr></thead><tbody>` +
          list
            .map(
              (e) =>
                `<tr data-episode="${e.id}"${e.id === viewerEpisode ? ' class="selected"' : ""}><td>${esc(e.phase)}</td><td class="num">${e.index}</td><td class="num">${e.length}</td><td>${e.success ? "✓" : "✗"}</td>` +
                `<td><button type="button" class="small" data-view-episode="${e.id}" ${viewerUrl ? "" : "disabled"} title="open episode ${e.id} in the 3-D viewer">view</button></td></tr>`,
            )
            .join("") +
          `</tbody></table></div><p class="sub">${list.length} episode${list.length === 1 ? "" : "s"}</p>`
        : `<p class="empty">none yet</p>`;
    } catch (e) {
      $(".episodes").innerHTML = errorBox(`episodes: ${(e as ApiError).message}`);
    }
  }

  async function loadArtifacts(): Promise<void> {
    try {
      const arts = await get<ArtifactInfo[]>(`/api/runs/${id}/artifacts`);
      const href = (a: ArtifactInfo) => `/api/runs/${id}/artifacts/${encodeURIComponent(a.name)}`;
      $(".artifacts").innerHTML = arts.length
        ? `<ul class="files">${arts.map((a) => `<li><a href="${href(a)}" download>${esc(a.name)}</a> <span class="sub">${fmtBytes(a.size)}</span></li>`).join("")}</ul>`
        : `<p class="empty">none yet</p>`;
      const images = arts.filter((a) => IMAGE.test(a.name) && /recon/i.test(a.name));
      $(".recon").innerHTML = images.length
        ? images
            .map(
              (a) =>
                `<figure class="recon-grid"><div class="recon-cols" aria-hidden="true"><span>input o<sub>t</sub></span><span>reconstruction φ<sub>dec</sub>(φ<sub>enc</sub>(o<sub>t</sub>))</span></div>` +
                `<img src="${href(a)}" alt="${esc(a.name)}" loading="lazy">` +
                `<figcaption>${esc(a.name)}: each row is one held-out frame, input left, reconstruction right</figcaption></figure>`,
            )
            .join("")
        : `<p class="empty">none yet</p>`;
    } catch (e) {
      $(".artifacts").innerHTML = errorBox(`artifacts: ${(e as ApiError).message}`);
    }
  }

  /** Mark ``episode`` as the one the viewer shows (row highlight, the iframe's data and address). */
  function markViewerEpisode(frame: HTMLIFrameElement, episode?: number): void {
    viewerEpisode = episode;
    frame.dataset.episode = episode === undefined ? "" : String(episode);
    for (const tr of root.querySelectorAll<HTMLElement>("tr[data-episode]"))
      tr.classList.toggle("selected", tr.dataset.episode === String(episode));
  }

  /** The viewer's iframe at this run (and ``episode``): opened once; afterwards the open viewer is
   * switched in place (no reload), and only a viewer that cannot be asked is reloaded. */
  async function showViewer(episode?: number): Promise<void> {
    const body = $(".viewer-body");
    if (!viewerUrl) return;
    const src = viewerSrc(viewerUrl, viewerTab, id, episode);
    let frame = body.querySelector<HTMLIFrameElement>("iframe");
    if (!frame) {
      body.innerHTML = `<iframe class="viewer-frame" title="3-D viewer of run ${id}" allow="fullscreen"></iframe>`;
      frame = body.querySelector("iframe") as HTMLIFrameElement;
      frame.src = src;
      markViewerEpisode(frame, episode);
      return;
    }
    markViewerEpisode(frame, episode);
    try {
      await showInViewer(viewerTab, id, episode);
      // keep the tab's own address in step (same origin), so reloading it shows this episode too
      try {
        frame.contentWindow?.history.replaceState(null, "", src);
      } catch {
        /* not loaded yet, or another origin: the address only matters for a reload */
      }
    } catch (e) {
      $(".action-error").innerHTML = errorBox(`3-D viewer: ${(e as ApiError).message}; reloading it at the episode`);
      frame.src = src;
    }
  }

  async function loadViewer(): Promise<void> {
    const body = $(".viewer-body");
    try {
      const v = await get<ViewerInfo>("/api/viewer");
      if (!v.available || !v.url) {
        body.innerHTML = `<p class="empty viewer-unavailable">The 3-D viewer is unavailable: ${esc(v.reason ?? "the server did not say why")}.</p>`;
        return;
      }
      viewerUrl = v.url.replace(/\/+$/, "");
      void showViewer();
      for (const b of root.querySelectorAll<HTMLButtonElement>("button[data-view-episode]")) b.disabled = false;
    } catch (e) {
      body.innerHTML = errorBox(`3-D viewer: ${(e as ApiError).message}`);
    }
  }

  async function loadLog(): Promise<void> {
    try {
      const log = await get<{ lines: string[] } | string>(`/api/runs/${id}/log?tail=200`);
      $(".log").textContent = typeof log === "string" ? log : log.lines.join("\n");
    } catch (e) {
      $(".log").textContent = `(log: ${(e as ApiError).message})`;
    }
  }

  const refreshEpisodes = throttle(() => void loadEpisodes(), 1000);
  const refreshArtifacts = throttle(() => void loadArtifacts(), 1000);
  const refreshLog = throttle(() => void loadLog(), 2000);

  const unsubscribe = subscribe(`/api/runs/${id}/events`, (ev) => {
    if (closed) return;
    if (ev.kind === "ready") {
      void loadMetrics(); // whatever was written between the first load and the stream opening
      void loadRun();
    } else if (ev.kind === "metrics" && Array.isArray(ev.data.points)) {
      store.addPoints(ev.data.points as [string, number, number, number][]);
      redraw();
    } else if ((ev.kind === "progress" || ev.kind === "status") && run) {
      const next = mergeEvent(run, ev.data);
      if (next) {
        run = next;
        drawRun();
      }
      if (ev.kind === "status") {
        void loadRun();
        void loadArtifacts();
        refreshLog();
      }
    } else if (ev.kind === "episode") refreshEpisodes();
    else if (ev.kind === "artifact") refreshArtifacts();
    else if (ev.kind === "deleted") {
      // deleted elsewhere (another tab, the API): its stream has ended; say so instead of a stale page
      gone = true;
      unsubscribe();
      $(".run-actions").innerHTML = "";
      $(".run-status").innerHTML = errorBox(
        `Run ${id} was deleted (from another tab or client): its metrics, episodes and artifacts are gone.`,
      );
    }
  });

  root.addEventListener("click", (e) => {
    const b = (e.target as HTMLElement).closest<HTMLButtonElement>("button[data-view-episode]");
    if (!b) return;
    void showViewer(Number(b.dataset.viewEpisode));
    $("#viewer").scrollIntoView({ block: "nearest" });
  });

  root.addEventListener("click", async (e) => {
    const btn = (e.target as HTMLElement).closest<HTMLButtonElement>("button[data-act]");
    if (!btn || !run) return;
    const act = btn.dataset.act as string;
    $(".action-error").innerHTML = "";
    try {
      if (act === "delete") {
        if (!(await confirmDialog(`Delete run ${id} "${run.name}" with its metrics and artifacts?`, "Delete"))) return;
        await del(`/api/runs/${id}`);
        location.hash = "#/runs";
        return;
      }
      const r = await post<Run>(`/api/runs/${id}/${act}`);
      if (r.id !== id) location.hash = `#/runs/${r.id}`;
      else {
        run = r;
        drawRun();
      }
    } catch (err) {
      $(".action-error").innerHTML = errorBox(`${act} failed: ${(err as Error).message}`);
    }
  });

  const ticker = setInterval(() => {
    if (run && ACTIVE.has(run.status)) {
      const d = root.querySelector(".dur");
      if (d) d.textContent = fmtDuration(duration(run));
    }
  }, 1000);

  if (run) drawRun();
  else void loadRun();
  void loadMetrics();
  void loadEpisodes();
  void loadArtifacts();
  void loadLog();
  void loadViewer();
  return () => {
    closed = true;
    unsubscribe();
    clearInterval(ticker);
    for (const c of charts.values()) c.destroy();
  };
}
