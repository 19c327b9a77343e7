/**
 * A uPlot line chart that fits its container and takes new data in place (no re-creation per
 * update, so live series stay cheap). Optional std bands fill between an upper and a lower series.
 */

import uPlot from "uplot";
import "uplot/dist/uPlot.min.css";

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
        scales: { x: { time: false } },
        axes: [{ label: opts.xLabel, size: 40, ...(opts.integerX ? { incrs: INT_INCRS } : {}) }, { size: 56 }],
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
