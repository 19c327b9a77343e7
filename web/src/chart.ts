/**
 * A uPlot line chart that fits its container and takes new data in place (no re-creation per
 * update, so live series stay cheap). Optional std bands fill between an upper and a lower series.
 */

import uPlot from "uplot";
import "uplot/dist/uPlot.min.css";
import { spanOf } from "./series";

export const PALETTE = ["#2563eb", "#dc2626", "#16a34a", "#9333ea", "#ea580c", "#0891b2", "#be185d", "#4d7c0f"];

export interface LineSpec {
  label: string;
  color: string;
  /** a band edge: drawn thin and dashed, hidden from the legend's values */
  edge?: boolean;
}

export interface ChartOptions {
  title: string;
  xLabel: string;
  lines: LineSpec[];
  /** pairs of series indices (1-based, as uPlot counts) to fill between: [upper, lower] */
  bands?: [number, number][];
  height?: number;
  /** x ticks only at whole numbers (training steps: no 2.25, 2.5) */
  integerX?: boolean;
  /** x ticks at exactly these values (a grid's settings, e.g. the ω swept), not uPlot's spacing */
  xTicks?: number[];
  /**
   * A symmetric-log x scale (uPlot's asinh distribution), linear within ± this value: for a grid
   * over decades that includes 0 (ω ∈ {0, 0.1, …, 4}), which a linear axis bunches at its left.
   */
  xAsinh?: number;
}

/** Tick spacings for a whole-number axis (1, 2, 5, 10, …). */
const INT_INCRS = [1, 2, 5].flatMap((b) => [1, 10, 100, 1e3, 1e4, 1e5, 1e6].map((p) => b * p)).sort((a, b) => a - b);

function alpha(hex: string, a: number): string {
  const n = parseInt(hex.slice(1), 16);
  return `rgba(${(n >> 16) & 255},${(n >> 8) & 255},${n & 255},${a})`;
}

export class Chart {
  readonly el: HTMLElement;
  private plot: uPlot | null = null;
  private observer: ResizeObserver;
  private data: uPlot.AlignedData = [[]];

  constructor(
    parent: HTMLElement,
    private opts: ChartOptions,
  ) {
    this.el = document.createElement("figure");
    this.el.className = "chart";
    this.el.setAttribute("aria-label", opts.title);
    parent.append(this.el);
    this.observer = new ResizeObserver(() => this.resize());
    this.observer.observe(this.el);
  }

  private width(): number {
    return Math.max(this.el.clientWidth, 200);
  }

  private build(): void {
    const { opts } = this;
    const series: uPlot.Series[] = [
      { label: opts.xLabel },
      ...opts.lines.map((l) => ({
        label: l.label,
        stroke: l.edge ? alpha(l.color, 0.35) : l.color,
        width: l.edge ? 1 : 1.5,
        dash: l.edge ? [4, 4] : undefined,
        spanGaps: true,
        points: { show: (u: uPlot) => (u.data[0]?.length ?? 0) < 40 },
        value: l.edge ? () => "" : undefined,
      })),
    ];
    const bands: uPlot.Band[] = (opts.bands ?? []).map(([hi, lo]) => ({
      series: [hi, lo],
      fill: alpha(opts.lines[hi - 1]?.color ?? "#888888", 0.15),
    }));
    this.plot = new uPlot(
      {
        title: opts.title,
        width: this.width(),
        height: opts.height ?? 170,
        series,
        bands,
        scales: {
          x: {
            time: false,
            // the data's own span: uPlot's asinh range would pad out to the next "nice" value (4 → 8);
            // one x value alone gets room either side (a zero span places nothing)
            ...(opts.xAsinh ? { distr: 4 as const, asinh: opts.xAsinh, range: spanOf } : {}),
          },
        },
        axes: [
          {
            label: opts.xLabel,
            size: 40,
            ...(opts.integerX ? { incrs: INT_INCRS } : {}),
            // every grid value labelled: uPlot's log filter would keep only 1-2-5 decades (0.5 hidden)
            ...(opts.xTicks
              ? {
                  splits: () => opts.xTicks ?? [],
                  filter: (_u: uPlot, splits: number[]) => splits,
                  values: (_u: uPlot, splits: number[]) => splits.map((v) => String(v)),
                }
              : {}),
          },
          { size: 56 },
        ],
        legend: { live: true },
        // the x ticks drawn, on the figure (data-x-ticks): the browser tests read what the canvas shows
        hooks: { draw: [(u: uPlot) => this.noteTicks(u)] },
        cursor: { drag: { x: true, y: false } },
      },
      this.data,
      this.el,
    );
    // band edges stay out of the legend (their values are the band; the mean's entry names the line)
    const items = this.plot.root.querySelectorAll<HTMLElement>(".u-legend .u-series");
    opts.lines.forEach((l, i) => {
      if (l.edge && opts.bands?.length) items[i + 1]?.style.setProperty("display", "none");
    });
  }

  /** Replace the data (x first, then one array per line); created on first data. */
  setData(data: uPlot.AlignedData): void {
    this.data = data;
    if (!this.plot) this.build();
    else this.plot.setData(data);
  }

  /** Change the lines (e.g. the x label or the set of groups): rebuilds the plot. */
  setLines(lines: LineSpec[], bands?: [number, number][], xLabel?: string): void {
    this.opts = { ...this.opts, lines, bands, xLabel: xLabel ?? this.opts.xLabel };
    this.plot?.destroy();
    this.plot = null;
  }

  private noteTicks(u: uPlot): void {
    const splits = (u.axes[0] as { _splits?: number[] })._splits; // uPlot's own, after it laid out the axis
    if (splits) this.el.dataset.xTicks = splits.join(",");
    // where each tick sits on the canvas (CSS px) and the labels drawn there (uPlot's own, null where
    // its filter hid one): the browser tests read the axis's spacing and what it says
    if (splits) this.el.dataset.xTickPos = splits.map((t) => Math.round(u.valToPos(t, "x"))).join(",");
    const labels = (u.axes[0] as { _values?: (string | number | null)[] })._values;
    if (labels) this.el.dataset.xTickLabels = labels.map((v) => (v === null ? "" : String(v))).join(",");
  }

  points(): number {
    return this.data[0]?.length ?? 0;
  }

  private resize(): void {
    if (this.plot && Math.abs(this.plot.width - this.width()) > 2)
      this.plot.setSize({ width: this.width(), height: this.opts.height ?? 170 });
  }

  destroy(): void {
    this.observer.disconnect();
    this.plot?.destroy();
    this.el.remove();
  }
}
