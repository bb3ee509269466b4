// uPlot, wrapped for Preact: one component for every chart of the dashboard.
import { useEffect, useRef } from "preact/hooks";
import uPlot from "uplot";
import "uplot/dist/uPlot.min.css";
import { REGION_COLOURS } from "./regions";

/** A band from..to on one axis; ``span`` limits a y band to x values span[0]..span[1] (a
 * band whose limits changed during the time shown: one band per interval). */
export type Band = { from: number; to: number; colour: string; label?: string; span?: [number, number] };
export type Mark = { at: number; label: string; colour?: string };

export interface ChartProps {
  title: string;
  /** Columns: x first, then one per series. */
  data: uPlot.AlignedData;
  series: uPlot.Series[];
  xLabel: string;
  yLabel: string;
  height?: number;
  /** Horizontal bands drawn under the curves (y from..to). */
  yBands?: Band[];
  /** Vertical bands (x from..to), e.g. region shading along r. */
  xBands?: Band[];
  /** Vertical marks at x values, labelled. */
  marks?: Mark[];
  xRange?: [number, number];
  yRange?: [number, number];
  /** Keep the plot object (benchmarks, tests). */
  onReady?: (u: uPlot) => void;
  testId?: string;
  /** A second y axis on the right for series with `scale: "y2"`. */
  y2Label?: string;
  /** Labels of the x ticks (e.g. region names for a bar chart). */
  xTicks?: { splits: number[]; labels: string[] };
}

/** ``draw`` on the plot's canvas, clipped to the plot area. */
function clipped(u: uPlot, draw: (ctx: CanvasRenderingContext2D, box: uPlot.BBox) => void): void {
  const ctx = u.ctx;
  const { left, top, width, height } = u.bbox;
  ctx.save();
  ctx.beginPath();
  ctx.rect(left, top, width, height);
  ctx.clip();
  draw(ctx, u.bbox);
  ctx.restore();
}

/** The bands, drawn first (under the grid and the curves). */
const drawBands = (u: uPlot, props: () => ChartProps) => clipped(u, (ctx, { left, top, width, height }) => {
  const { yBands, xBands } = props();
  for (const b of yBands ?? []) {
    const y0 = u.valToPos(b.from, "y", true);
    const y1 = u.valToPos(b.to, "y", true);
    const x0 = b.span ? u.valToPos(b.span[0], "x", true) : left;
    const x1 = b.span ? u.valToPos(b.span[1], "x", true) : left + width;
    ctx.fillStyle = b.colour;
    ctx.fillRect(Math.min(x0, x1), Math.min(y0, y1), Math.abs(x1 - x0), Math.abs(y1 - y0));
  }
  for (const b of xBands ?? []) {
    const x0 = u.valToPos(b.from, "x", true);
    const x1 = u.valToPos(b.to, "x", true);
    ctx.fillStyle = b.colour;
    ctx.fillRect(Math.min(x0, x1), top, Math.abs(x1 - x0), height);
  }
});

/** The marks, drawn over the grid and the curves (a mark on a grid line or under a curve's
 * jump stays visible). */
const drawMarks = (u: uPlot, props: () => ChartProps) => clipped(u, (ctx, { top, height }) => {
  const { marks } = props();
  const px = devicePixelRatio || 1;
  for (const m of marks ?? []) {
    const x = u.valToPos(m.at, "x", true);
    ctx.strokeStyle = m.colour ?? "#1f3a93";
    ctx.lineWidth = 2 * px;
    ctx.setLineDash([6 * px, 4 * px]);
    ctx.beginPath();
    ctx.moveTo(x, top);
    ctx.lineTo(x, top + height);
    ctx.stroke();
    ctx.setLineDash([]);
    ctx.fillStyle = m.colour ?? "#1f3a93";
    ctx.font = `${12 * px}px system-ui, sans-serif`;
    ctx.textAlign = "left"; // uPlot leaves the axes' alignment on the context
    ctx.textBaseline = "alphabetic";
    ctx.fillText(m.label, x + 4 * px, top + 14 * px);
  }
});

export function Chart(props: ChartProps) {
  const host = useRef<HTMLDivElement>(null);
  const plot = useRef<uPlot | null>(null);
  const latest = useRef(props);
  latest.current = props;

  useEffect(() => {
    const el = host.current;
    if (!el) return;
    const { xTicks, xRange, yRange } = props;
    const opts: uPlot.Options = {
      width: Math.max(280, el.clientWidth),
      height: props.height ?? 220,
      series: [{ label: props.xLabel }, ...props.series],
      axes: [
        xTicks
          ? { label: props.xLabel, stroke: "#222", grid: { show: false }, splits: () => xTicks.splits, values: () => xTicks.labels }
          : { label: props.xLabel, stroke: "#222", grid: { stroke: "#e5e7eb" } },
        { label: props.yLabel, stroke: "#222", grid: { stroke: "#e5e7eb" }, size: 60 },
        ...(props.y2Label ? [{ label: props.y2Label, scale: "y2", side: 1, stroke: REGION_COLOURS[0], grid: { show: false }, size: 60 }] : []),
      ],
      scales: {
        x: xRange ? { time: false, range: () => latest.current.xRange ?? xRange } : { time: false },
        y: yRange ? { range: () => latest.current.yRange ?? yRange } : {},
        ...(props.y2Label ? { y2: { range: (_u: uPlot, _min: number, max: number) => [0, Math.max(1, max * 1.2)] as uPlot.Range.MinMax } } : {}),
      },
      legend: { live: false },
      cursor: { drag: { x: true, y: false } },
      hooks: { drawClear: [(u) => drawBands(u, () => latest.current)], draw: [(u) => drawMarks(u, () => latest.current)] },
    };
    const u = new uPlot(opts, props.data, el);
    plot.current = u;
    props.onReady?.(u);
    const ro = new ResizeObserver(() => u.setSize({ width: Math.max(280, el.clientWidth), height: latest.current.height ?? 220 }));
    ro.observe(el);
    return () => {
      ro.disconnect();
      u.destroy();
      plot.current = null;
    };
  }, [props.series.length]);

  useEffect(() => {
    plot.current?.setData(props.data, true);
  }, [props.data]);
  const decor = JSON.stringify([props.yBands, props.xBands, props.marks, props.xRange, props.yRange]);
  useEffect(() => {
    const u = plot.current;
    if (!u) return;
    if (props.xRange || props.yRange) u.setData(u.data, true);
    else u.redraw(false);
  }, [decor]);

  return (
    <figure class="chart" data-testid={props.testId} aria-label={props.title}>
      <figcaption>{props.title}</figcaption>
      <div ref={host} class="chart-host" />
    </figure>
  );
}
