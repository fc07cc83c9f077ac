// dha dashboard charts: lines with bands, or points, on a canvas. Linear or log axes,
// hover for values, click a legend entry to hide or show its series, drag to zoom,
// double-click to zoom out. No dependencies.
(() => {
"use strict";

const PALETTE = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#7f7f7f", "#bcbd22"];
const MARGIN = { left: 58, right: 16, top: 10, bottom: 44 };

function fmt(v) {
  if (v === null || v === undefined || Number.isNaN(v)) return "-";
  const a = Math.abs(v);
  if (a !== 0 && (a < 1e-3 || a >= 1e5)) return v.toExponential(2);
  return Number(v.toPrecision(4)).toString();
}

// Tick positions for [lo, hi]: decades (and 2, 5 between when few) on a log axis, "nice"
// steps on a linear one.
function ticks(lo, hi, log, n) {
  if (!(hi > lo)) return [lo];
  if (log) {
    const out = [];
    const a = Math.floor(Math.log10(lo)), b = Math.ceil(Math.log10(hi));
    const mult = b - a <= 2 ? [1, 2, 5] : [1];
    const every = Math.max(1, Math.ceil((b - a) / n));
    for (let e = a; e <= b; e += every) for (const m of mult) {
      const v = m * Math.pow(10, e);
      if (v >= lo * 0.999 && v <= hi * 1.001) out.push(v);
    }
    return out.length ? out : [lo, hi];
  }
  const raw = (hi - lo) / n, mag = Math.pow(10, Math.floor(Math.log10(raw)));
  const step = [1, 2, 2.5, 5, 10].map((m) => m * mag).find((s) => s >= raw) || raw;
  const out = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step) out.push(Math.abs(v) < step * 1e-9 ? 0 : v);
  return out;
}

class Chart {
  // opts: { height, mode: "lines" | "points", xLabel, yLabel }
  constructor(container, opts) {
    this.opts = Object.assign({ height: 320, mode: "lines" }, opts || {});
    this.root = document.createElement("div");
    this.root.className = "chart";
    this.canvas = document.createElement("canvas");
    this.tip = document.createElement("div");
    this.tip.className = "chart-tip";
    this.ylabel = document.createElement("div");
    this.ylabel.className = "chart-ylabel";
    this.legend = document.createElement("div");
    this.legend.className = "chart-legend";
    const plot = document.createElement("div");
    plot.className = "chart-plot";
    plot.append(this.canvas, this.tip);
    this.root.append(this.ylabel, plot, this.legend);
    container.append(this.root);
    this.series = [];
    this.hidden = new Set();
    this.zoom = null;
    this.drag = null;
    this.canvas.addEventListener("mousemove", (e) => this.onMove(e));
    this.canvas.addEventListener("mouseleave", () => { this.tip.style.display = "none"; this.drag = null; this.draw(); });
    this.canvas.addEventListener("mousedown", (e) => { this.drag = { x0: this.pos(e).x, y0: this.pos(e).y, x1: this.pos(e).x, y1: this.pos(e).y }; });
    this.canvas.addEventListener("mouseup", () => this.onUp());
    this.canvas.addEventListener("dblclick", () => { this.zoom = null; this.draw(); });
    this.resize = () => this.draw();
    window.addEventListener("resize", this.resize);
  }

  destroy() { window.removeEventListener("resize", this.resize); this.root.remove(); }

  // data: { series: [{ label, points: [[x, y]], band: [[x, lo, hi]] | null, dashed?, markers?, of? }],
  //         xLabel, yLabel, logX, logY, xCategories }; `of` names the series whose colour a
  //         reference series (the paper's runs) takes
  setData(data) {
    this.data = data;
    this.series = data.series.map((s, i) => Object.assign({ color: PALETTE[i % PALETTE.length] }, s));
    // A reference series (`of`: the label of the series it stands beside) takes that colour.
    for (const s of this.series) {
      const mate = s.of && this.series.find((o) => o.label === s.of);
      if (mate) s.color = mate.color;
    }
    this.root.dataset.series = String(this.series.length);
    this.root.dataset.points = String(this.series.reduce((n, s) => n + s.points.length, 0));
    this.ylabel.textContent = (data.yLabel || "") + (data.logY ? " (log scale)" : "");
    this.renderLegend();
    this.draw();
  }

  renderLegend() {
    this.legend.replaceChildren();
    for (const s of this.series) {
      const item = document.createElement("button");
      item.type = "button";
      item.className = "legend-item" + (this.hidden.has(s.label) ? " off" : "");
      const swatch = document.createElement("span");
      swatch.className = "swatch";
      swatch.style.background = s.color;
      const text = document.createElement("span");
      text.className = "legend-label";
      text.textContent = s.label;
      item.append(swatch, text);
      item.title = "click to hide or show";
      item.addEventListener("click", () => {
        if (this.hidden.has(s.label)) this.hidden.delete(s.label); else this.hidden.add(s.label);
        item.classList.toggle("off");
        this.draw();
      });
      this.legend.append(item);
    }
  }

  visible() { return this.series.filter((s) => !this.hidden.has(s.label)); }

  usable(v, log) { return Number.isFinite(v) && (!log || v > 0); }

  // The data range of the visible series (bands included), or the zoom box.
  range() {
    if (this.zoom) return this.zoom;
    const d = this.data;
    let x0 = Infinity, x1 = -Infinity, y0 = Infinity, y1 = -Infinity;
    for (const s of this.visible()) {
      for (const [x, y] of s.points) {
        if (!this.usable(x, d.logX)) continue;
        x0 = Math.min(x0, x); x1 = Math.max(x1, x);
        if (this.usable(y, d.logY)) { y0 = Math.min(y0, y); y1 = Math.max(y1, y); }
      }
      for (const [, lo, hi] of s.band || []) {
        if (this.usable(lo, d.logY)) y0 = Math.min(y0, lo);
        if (this.usable(hi, d.logY)) y1 = Math.max(y1, hi);
      }
    }
    if (!Number.isFinite(x0)) return null;
    if (x0 === x1) { x0 = d.logX ? x0 / 2 : x0 - 1; x1 = d.logX ? x1 * 2 : x1 + 1; }
    if (!Number.isFinite(y0)) { y0 = d.logY ? 0.1 : 0; y1 = 1; }
    if (y0 === y1) { y0 = d.logY ? y0 / 2 : y0 - 1; y1 = d.logY ? y1 * 2 : y1 + 1; }
    if (d.logY) { y0 /= 1.15; y1 *= 1.15; } else { const p = (y1 - y0) * 0.06; y0 -= p; y1 += p; }
    if (d.xCategories) { x0 -= 0.3; x1 += 0.3; }
    else if (d.logX) { x0 /= 1.08; x1 *= 1.08; }
    else { const p = (x1 - x0) * 0.03; x0 -= p; x1 += p; }
    return { x0, x1, y0, y1 };
  }

  // Data to pixels and back.
  scale(r, w, h) {
    const d = this.data;
    const f = (v, log) => (log ? Math.log10(v) : v);
    const g = (v, log) => (log ? Math.pow(10, v) : v);
    const ax = f(r.x0, d.logX), bx = f(r.x1, d.logX), ay = f(r.y0, d.logY), by = f(r.y1, d.logY);
    return {
      x: (v) => MARGIN.left + ((f(v, d.logX) - ax) / (bx - ax)) * (w - MARGIN.left - MARGIN.right),
      y: (v) => h - MARGIN.bottom - ((f(v, d.logY) - ay) / (by - ay)) * (h - MARGIN.top - MARGIN.bottom),
      xi: (px) => g(ax + ((px - MARGIN.left) / (w - MARGIN.left - MARGIN.right)) * (bx - ax), d.logX),
      yi: (py) => g(ay + ((h - MARGIN.bottom - py) / (h - MARGIN.top - MARGIN.bottom)) * (by - ay), d.logY),
    };
  }

  pos(e) { const b = this.canvas.getBoundingClientRect(); return { x: e.clientX - b.left, y: e.clientY - b.top }; }

  draw() {
    if (!this.data) return;
    const w = Math.max(200, this.root.clientWidth), h = this.opts.height, dpr = window.devicePixelRatio || 1;
    this.canvas.width = w * dpr; this.canvas.height = h * dpr;
    this.canvas.style.width = w + "px"; this.canvas.style.height = h + "px";
    const c = this.canvas.getContext("2d");
    c.setTransform(dpr, 0, 0, dpr, 0, 0);
    c.clearRect(0, 0, w, h);
    c.font = "12px system-ui, sans-serif";
    const r = this.range();
    if (!r) { c.fillStyle = "#666"; c.fillText("no data yet", w / 2 - 30, h / 2); return; }
    const s = this.scale(r, w, h), d = this.data;
    this.current = { r, s, w, h };
    // Grid and ticks.
    c.strokeStyle = "#e5e5e5"; c.fillStyle = "#444"; c.lineWidth = 1;
    const xt = d.xCategories ? d.xCategories.map((_, i) => i).filter((i) => i >= r.x0 && i <= r.x1) : ticks(r.x0, r.x1, d.logX, Math.max(2, Math.floor(w / 90)));
    for (const v of xt) {
      const px = s.x(v);
      c.beginPath(); c.moveTo(px, MARGIN.top); c.lineTo(px, h - MARGIN.bottom); c.stroke();
      const label = d.xCategories ? d.xCategories[v] : fmt(v);
      c.textAlign = "center"; c.fillText(label, px, h - MARGIN.bottom + 15);
    }
    for (const v of ticks(r.y0, r.y1, d.logY, Math.max(2, Math.floor(h / 50)))) {
      const py = s.y(v);
      c.beginPath(); c.moveTo(MARGIN.left, py); c.lineTo(w - MARGIN.right, py); c.stroke();
      c.textAlign = "right"; c.fillText(fmt(v), MARGIN.left - 6, py + 4);
    }
    c.strokeStyle = "#888";
    c.strokeRect(MARGIN.left, MARGIN.top, w - MARGIN.left - MARGIN.right, h - MARGIN.top - MARGIN.bottom);
    c.fillStyle = "#222"; c.textAlign = "center";
    c.fillText((d.xLabel || "") + (d.logX ? " (log scale)" : ""), (MARGIN.left + w - MARGIN.right) / 2, h - 8);
    // Series, clipped to the plot area.
    c.save();
    c.beginPath(); c.rect(MARGIN.left, MARGIN.top, w - MARGIN.left - MARGIN.right, h - MARGIN.top - MARGIN.bottom); c.clip();
    const ok = (x, y) => this.usable(x, d.logX) && this.usable(y, d.logY);
    for (const ser of this.visible()) {
      const band = (ser.band || []).filter(([x, lo, hi]) => ok(x, lo) && ok(x, hi));
      if (band.length > 1) {
        c.globalAlpha = 0.18; c.fillStyle = ser.color; c.beginPath();
        band.forEach(([x, , hi], i) => (i ? c.lineTo(s.x(x), s.y(hi)) : c.moveTo(s.x(x), s.y(hi))));
        for (let i = band.length - 1; i >= 0; i--) c.lineTo(s.x(band[i][0]), s.y(band[i][1]));
        c.closePath(); c.fill(); c.globalAlpha = 1;
      } else if (band.length === 1) {
        const [x, lo, hi] = band[0];
        c.strokeStyle = ser.color; c.beginPath(); c.moveTo(s.x(x), s.y(lo)); c.lineTo(s.x(x), s.y(hi)); c.stroke();
      }
      c.strokeStyle = ser.color; c.fillStyle = ser.color; c.lineWidth = 2;
      if (this.opts.mode === "lines" && !ser.markers) {
        c.setLineDash(ser.dashed ? [9, 5] : []);
        c.beginPath();
        let pen = false;
        for (const [x, y] of ser.points) {
          if (!ok(x, y)) { pen = false; continue; }
          if (pen) c.lineTo(s.x(x), s.y(y)); else c.moveTo(s.x(x), s.y(y));
          pen = true;
        }
        c.stroke();
        c.setLineDash([]);
      }
      if (ser.markers) {
        // Marks (a search's rungs): a ring at each point, no line.
        for (const [x, y] of ser.points) if (ok(x, y)) { c.beginPath(); c.arc(s.x(x), s.y(y), 6, 0, 2 * Math.PI); c.stroke(); }
        continue;
      }
      const every = this.opts.mode === "points" || ser.points.length <= 40;
      if (every) for (const [x, y] of ser.points) if (ok(x, y)) { c.beginPath(); c.arc(s.x(x), s.y(y), 3, 0, 2 * Math.PI); c.fill(); }
    }
    c.restore();
    if (this.drag) {
      const b = this.drag;
      c.fillStyle = "rgba(30,100,200,0.12)";
      c.fillRect(Math.min(b.x0, b.x1), Math.min(b.y0, b.y1), Math.abs(b.x1 - b.x0), Math.abs(b.y1 - b.y0));
    }
    if (this.hover) {
      c.strokeStyle = "#999"; c.setLineDash([3, 3]);
      c.beginPath(); c.moveTo(this.hover, MARGIN.top); c.lineTo(this.hover, h - MARGIN.bottom); c.stroke(); c.setLineDash([]);
    }
  }

  onMove(e) {
    if (!this.current) return;
    const p = this.pos(e);
    if (this.drag) { this.drag.x1 = p.x; this.drag.y1 = p.y; this.hover = null; this.draw(); return; }
    const { s } = this.current, d = this.data;
    // The point of each visible series nearest to the cursor's x (within 30 px).
    const rows = [];
    let bestX = null, bestDist = 30;
    for (const ser of this.visible()) {
      for (const [x] of ser.points) {
        if (!this.usable(x, d.logX)) continue;
        const dist = Math.abs(s.x(x) - p.x);
        if (dist < bestDist) { bestDist = dist; bestX = x; }
      }
    }
    if (bestX === null) { this.tip.style.display = "none"; this.hover = null; this.draw(); return; }
    for (const ser of this.visible()) {
      const i = ser.points.findIndex(([x]) => x === bestX);
      if (i < 0) continue;
      const band = (ser.band || []).find(([x]) => x === bestX);
      rows.push({ ser, y: ser.points[i][1], band, n: ser.n ? ser.n[i] : null });
    }
    const head = document.createElement("div");
    head.className = "tip-head";
    head.textContent = (d.xLabel || "x") + " = " + (d.xCategories ? d.xCategories[bestX] : fmt(bestX));
    const list = rows.map(({ ser, y, band, n }) => {
      const row = document.createElement("div");
      const sw = document.createElement("span"); sw.className = "swatch"; sw.style.background = ser.color;
      let text = " " + ser.label + ": " + fmt(y);
      if (band) text += " [" + fmt(band[1]) + ", " + fmt(band[2]) + "]";
      if (n) text += " (" + n + " seeds)";
      row.append(sw, document.createTextNode(text));
      return row;
    });
    this.tip.replaceChildren(head, ...list);
    this.tip.style.display = "block";
    const left = s.x(bestX) + 12, width = this.tip.offsetWidth;
    this.tip.style.left = (left + width > this.current.w ? s.x(bestX) - width - 12 : left) + "px";
    this.tip.style.top = Math.max(0, p.y - 20) + "px";
    this.hover = s.x(bestX);
    this.draw();
  }

  onUp() {
    const b = this.drag;
    this.drag = null;
    if (b && this.current && Math.abs(b.x1 - b.x0) > 8 && Math.abs(b.y1 - b.y0) > 8) {
      const { s } = this.current;
      const xs = [s.xi(b.x0), s.xi(b.x1)].sort((p, q) => p - q), ys = [s.yi(b.y0), s.yi(b.y1)].sort((p, q) => p - q);
      this.zoom = { x0: xs[0], x1: xs[1], y0: ys[0], y1: ys[1] };
    }
    this.draw();
  }
}

window.DhaChart = { Chart, fmt, PALETTE };
})();
