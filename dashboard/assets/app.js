// dha dashboard: one page, a view per location hash (#/sweeps, #/sweep/ID, #/job/ID,
// #/compare?jobs=1,2, #/workers), each polling the JSON API under /api/.
(() => {
"use strict";

const { Chart, fmt } = window.DhaChart;
const STATUSES = ["queued", "running", "paused", "done", "pruned", "failed", "cancelled"];

// ---- helpers ---------------------------------------------------------------------------

function el(tag, attrs, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === null || v === undefined || v === false) continue;
    if (k.startsWith("on")) e.addEventListener(k.slice(2), v);
    else if (k === "class") e.className = v;
    else e.setAttribute(k, v === true ? "" : v);
  }
  for (const c of children.flat()) if (c !== null && c !== undefined) e.append(c instanceof Node ? c : String(c));
  return e;
}

// Replaces a node's children, leaving out the absent ones (null, undefined).
function fill(node, ...children) {
  node.replaceChildren(...children.flat().filter((c) => c !== null && c !== undefined));
}

async function api(path) {
  const response = await fetch(path, { credentials: "same-origin" });
  const body = await response.json().catch(() => ({}));
  if (!response.ok) throw new Error(body.error || response.status + " " + response.statusText);
  return body;
}

function duration(seconds) {
  if (seconds === null || seconds === undefined) return "-";
  if (seconds < 60) return seconds.toFixed(seconds < 10 ? 1 : 0) + " s";
  const m = Math.floor(seconds / 60), h = Math.floor(m / 60);
  if (h > 0) return h + " h " + String(m % 60).padStart(2, "0") + " min";
  return m + " min " + String(Math.floor(seconds % 60)).padStart(2, "0") + " s";
}

function time(ms) { return ms ? new Date(ms).toLocaleString() : "-"; }

function ago(ms, now) { return ms ? duration(Math.max(0, (now - ms) / 1000)) + " ago" : "-"; }

function statusBadge(s) { return el("span", { class: "badge " + s }, s); }

function progressBar(counts) {
  const total = counts.total || 0;
  const bar = el("div", { class: "progress", title: STATUSES.map((s) => s + " " + counts[s]).join(", ") });
  for (const s of STATUSES) {
    if (!counts[s]) continue;
    const seg = el("div", { class: "seg " + s });
    seg.style.width = ((100 * counts[s]) / Math.max(1, total)).toFixed(2) + "%";
    bar.append(seg);
  }
  return bar;
}

// ---- the view machinery ----------------------------------------------------------------

let timers = [];
let charts = [];
let generation = 0;

function every(ms, fn) {
  const mine = generation;
  const tick = async () => {
    if (mine !== generation) return;
    try { await fn(); showError(null); } catch (e) { showError(e.message); }
    if (mine === generation) timers.push(setTimeout(tick, ms));
  };
  tick();
}

function showError(message) {
  const box = document.getElementById("error");
  box.textContent = message || "";
  box.style.display = message ? "block" : "none";
}

function chart(container, opts) { const c = new Chart(container, opts); charts.push(c); return c; }

function route() {
  generation += 1;
  timers.forEach(clearTimeout); timers = [];
  charts.forEach((c) => c.destroy()); charts = [];
  showError(null);
  const hash = location.hash.replace(/^#\/?/, "") || "sweeps";
  const [path, query] = hash.split("?");
  const params = new URLSearchParams(query || "");
  const parts = path.split("/");
  const main = document.getElementById("main");
  main.replaceChildren();
  for (const a of document.querySelectorAll("nav a")) a.classList.toggle("active", a.dataset.view === parts[0]);
  if (parts[0] === "sweep" && parts[1]) sweepView(main, parts[1]);
  else if (parts[0] === "job" && parts[1]) jobView(main, parts[1]);
  else if (parts[0] === "compare") compareView(main, params);
  else if (parts[0] === "workers") workersView(main);
  else sweepsView(main);
}

window.addEventListener("hashchange", route);
window.addEventListener("DOMContentLoaded", route);

// ---- sweeps ----------------------------------------------------------------------------

function sweepsView(main) {
  document.title = "dha: sweeps";
  const summary = el("p", { class: "summary", id: "sweeps-summary" });
  const body = el("tbody");
  main.append(
    el("h1", {}, "Sweeps"),
    summary,
    el("table", { class: "grid", id: "sweeps" },
      el("thead", {}, el("tr", {}, ["sweep", "progress", "done", "running", "queued", "failed", "cancelled", "jobs/s", "elapsed", "time left", "workers"].map((h) => el("th", {}, h)))),
      body),
  );
  every(1000, async () => {
    const data = await api("/api/sweeps");
    const done = data.sweeps.reduce((n, s) => n + s.counts.done, 0);
    const total = data.sweeps.reduce((n, s) => n + s.counts.total, 0);
    fill(summary, 
      el("span", {}, data.sweeps.length + " sweeps, "),
      el("span", { id: "total-done" }, String(done)), " of ", String(total), " jobs done, ",
      el("a", { href: "#/workers" }, data.workers_alive + " workers alive"));
    body.replaceChildren(...data.sweeps.map((s) => el("tr", { "data-sweep": s.name },
      el("td", {}, el("a", { href: "#/sweep/" + s.id }, s.name), s.description ? el("div", { class: "muted" }, s.description) : null),
      el("td", { class: "wide" }, progressBar(s.counts)),
      el("td", { class: "num done-count" }, s.counts.done + " / " + s.counts.total),
      el("td", { class: "num running-count" }, s.counts.running),
      el("td", { class: "num" }, s.counts.queued),
      el("td", { class: "num" }, s.counts.failed),
      el("td", { class: "num" }, s.counts.cancelled),
      el("td", { class: "num" }, fmt(s.jobs_per_second)),
      el("td", { class: "num" }, duration(s.elapsed_seconds)),
      el("td", { class: "num" }, s.counts.queued + s.counts.running === 0 ? "finished" : duration(s.eta_seconds)),
      el("td", { class: "num" }, s.workers))));
    if (!data.sweeps.length) body.append(el("tr", {}, el("td", { colspan: 11, class: "muted" }, "No sweeps yet: launch one with dha run or dha launch.")));
  });
}

// ---- one sweep: progress, figures, jobs ---------------------------------------------------

// A figure's JSON (as `dha figures` writes it) as chart data.
function figureChart(box, fig, previous) {
  const c = fig.chart;
  let data = null, mode = "lines";
  if (c.kind === "lines") {
    data = {
      xLabel: c.x_label, yLabel: c.y_label, logX: c.log_x, logY: c.log_y, xCategories: c.x_categories,
      series: c.series.map((s) => ({
        label: s.label,
        // The paper's published runs: drawn dashed, in the colour of the series they stand beside.
        of: s.paper && s.label.startsWith("paper: ") ? s.label.slice("paper: ".length) : undefined,
        dashed: !!s.paper,
        points: s.points.map((p) => [p.x, p.mean]),
        band: s.points.map((p) => [p.x, p.lo, p.hi]),
        n: s.points.map((p) => p.n),
      })),
    };
  } else if (c.kind === "energy") {
    data = {
      xLabel: "time [s]", yLabel: "share of " + c.energy, logX: false, logY: false,
      series: c.subspaces.map((s) => ({ label: s.name, points: s.share.map((v, i) => [i * c.dt, v]) })),
    };
  } else if (c.kind === "eigenvalues") {
    mode = "points";
    data = {
      xLabel: "Re", yLabel: "Im", logX: false, logY: false,
      series: c.subspaces.map((name) => ({ label: name, points: c.values.filter((v) => v.subspace === name).map((v) => [v.re, v.im]) })),
    };
  }
  if (!data) {
    // Per-observable bars: a table of mean [lo, hi] per row, column and series.
    const table = el("table", { class: "grid small" },
      el("thead", {}, el("tr", {}, el("th", {}, ""), el("th", {}, "series"), c.columns.map((col) => el("th", {}, col.name + (col.unit ? " [" + col.unit + "]" : ""))))),
      el("tbody", {}, c.rows.flatMap((row, r) => c.series.map((label, s) => el("tr", {}, el("td", {}, row), el("td", {}, label),
        c.columns.map((_, k) => { const v = c.values[r][k][s]; return el("td", { class: "num" }, v ? fmt(v.mean) + " [" + fmt(v.lo) + ", " + fmt(v.hi) + "]" : "-"); }))))));
    box.replaceChildren(table);
    return null;
  }
  const ch = previous || chart(box, { mode, height: 340 });
  ch.setData(data);
  return ch;
}

function sweepView(main, id) {
  const head = el("div", { class: "sweep-head" });
  const figs = el("div", { class: "figures", id: "figures" });
  const notes = el("ul", { class: "notes" });
  const filters = el("div", { class: "filters" });
  const table = el("table", { class: "grid", id: "jobs" });
  const pager = el("div", { class: "pager" });
  main.append(head, el("h2", {}, "Figure"), figs, notes, el("h2", {}, "Jobs"), filters, table, pager);
  const state = { sort: null, order: "asc", offset: 0, limit: 100, status: "", where: {}, selected: new Set(), columns: null, pageIds: [] };
  const figureCharts = new Map();

  const compare = el("button", { type: "button", id: "compare-selected", onclick: () => { location.hash = "#/compare?jobs=" + [...state.selected].join(","); } }, "Compare selected");
  const statusSelect = el("select", { onchange: (e) => { state.status = e.target.value; state.offset = 0; refreshJobs(); } },
    el("option", { value: "" }, "any status"), STATUSES.map((s) => el("option", { value: s }, s)));
  // Every job of the page on one chart (a search's trials with the rungs they stopped at).
  const curvesOfPage = el("button", { type: "button", id: "compare-page", onclick: () => { location.hash = "#/compare?jobs=" + state.pageIds.join(","); } }, "Curves of this page");
  filters.append(el("label", {}, "status ", statusSelect), compare, curvesOfPage);

  async function refreshHead() {
    const s = await api("/api/sweeps/" + id);
    document.title = "dha: " + s.name;
    fill(head, 
      el("h1", {}, s.name), s.description ? el("p", { class: "muted" }, s.description) : null,
      progressBar(s.counts),
      el("p", { class: "summary" },
        el("span", { class: "done-count" }, s.counts.done + " / " + s.counts.total), " done, ",
        s.counts.running + " running, " + s.counts.queued + " queued, " + s.counts.failed + " failed, " + s.counts.cancelled + " cancelled" + (s.counts.pruned || s.counts.paused ? ", " + s.counts.pruned + " pruned, " + s.counts.paused + " paused at a rung" : "") + "; ",
        fmt(s.jobs_per_second) + " jobs/s, elapsed " + duration(s.elapsed_seconds) + ", time left " + (s.counts.queued + s.counts.running ? duration(s.eta_seconds) + (s.eta_from === "estimate" ? " (from the jobs' estimates)" : s.eta_from === "rate" ? " (at the rate of the last minute)" : "") : "none") + "; " + s.workers + " workers"),
      (s.waiting || []).length ? el("ul", { class: "waiting" }, s.waiting.map((w) =>
        el("li", {}, (w.jobs === 1 ? "job " + w.first_job : w.jobs + " jobs (from job " + w.first_job + ")") + " waiting: " + w.reason))) : null,
      el("details", {}, el("summary", {}, "sweep file " + s.file_name), el("pre", {}, s.source)));
    if (!state.columns) {
      state.columns = s.varied;
      state.metric = s.metric;
      for (const c of s.varied) {
        filters.insertBefore(el("label", {}, c + " ", el("input", { size: 8, "data-column": c, onchange: (e) => {
          if (e.target.value.trim()) state.where[c] = e.target.value.trim(); else delete state.where[c];
          state.offset = 0; refreshJobs();
        } })), compare);
      }
    }
  }

  async function refreshFigures() {
    const f = await api("/api/sweeps/" + id + "/figures");
    notes.replaceChildren(...f.notes.map((n) => el("li", {}, n)));
    if (!f.figures.length) { figs.replaceChildren(el("p", { class: "muted" }, f.skipped || "no figure yet")); figureCharts.clear(); return; }
    if (figs.querySelector(".muted")) figs.replaceChildren();
    for (const fig of f.figures) {
      let entry = figureCharts.get(fig.stem);
      if (!entry) {
        const box = el("div", { class: "figure-body" });
        const card = el("div", { class: "figure", "data-stem": fig.stem }, el("h3", {}, fig.title), el("p", { class: "caption" }, fig.caption), box, el("ul", { class: "notes" }));
        figs.append(card);
        entry = { card, box, chart: null };
        figureCharts.set(fig.stem, entry);
      }
      entry.chart = figureChart(entry.box, fig, entry.chart);
      entry.card.querySelector("ul").replaceChildren(...fig.notes.map((n) => el("li", {}, n)));
    }
  }

  async function refreshJobs() {
    if (!state.columns) return;
    const q = new URLSearchParams({ offset: state.offset, limit: state.limit, order: state.order });
    if (state.sort) q.set("sort", state.sort);
    if (state.status) q.set("status", state.status);
    for (const [k, v] of Object.entries(state.where)) q.set(k, v);
    const page = await api("/api/sweeps/" + id + "/jobs?" + q);
    state.pageIds = page.jobs.map((j) => j.id);
    const sortable = (key, label) => el("th", { class: "sortable" + (state.sort === key ? " sorted " + state.order : ""), onclick: () => {
      if (state.sort === key) state.order = state.order === "asc" ? "desc" : "asc"; else { state.sort = key; state.order = "asc"; }
      refreshJobs();
    } }, label);
    table.replaceChildren(
      el("thead", {}, el("tr", {}, el("th", {}, ""), sortable("id", "job"), sortable("status", "status"), sortable("seed", "seed"),
        page.columns.map((c) => sortable(c, c)), sortable("metric", page.metric), sortable("attempts", "attempts"), el("th", {}, "worker"))),
      el("tbody", {}, page.jobs.map((j) => el("tr", { "data-job": j.id },
        el("td", {}, el("input", { type: "checkbox", checked: state.selected.has(j.id), onchange: (e) => { if (e.target.checked) state.selected.add(j.id); else state.selected.delete(j.id); } })),
        el("td", {}, el("a", { href: "#/job/" + j.id }, j.id)),
        el("td", {}, statusBadge(j.status)),
        el("td", { class: "num" }, j.seed),
        page.columns.map((c) => el("td", { class: "num" }, j.params[c] === null ? "-" : j.params[c])),
        el("td", { class: "num" }, j.metric === null ? (j.error ? el("span", { class: "muted", title: j.error }, "error") : "-") : fmt(j.metric)),
        el("td", { class: "num" }, j.attempts),
        el("td", {}, j.worker_id || "")))));
    const last = Math.min(page.matching, state.offset + page.jobs.length);
    pager.replaceChildren(
      el("button", { type: "button", disabled: state.offset === 0, onclick: () => { state.offset = Math.max(0, state.offset - state.limit); refreshJobs(); } }, "previous"),
      el("span", { class: "matching" }, " " + (page.matching ? state.offset + 1 : 0) + "-" + last + " of " + page.matching + " matching jobs "),
      el("button", { type: "button", disabled: last >= page.matching, onclick: () => { state.offset += state.limit; refreshJobs(); } }, "next"));
  }

  every(2000, async () => { await refreshHead(); await refreshJobs(); });
  every(5000, refreshFigures);
}

// ---- one job ---------------------------------------------------------------------------

// Which chart a metric goes to: the total losses, their parts, or anything else.
function metricGroup(name) {
  if (name === "train_loss" || name === "val_loss") return "loss";
  if (/^(train|val)_/.test(name)) return "parts";
  return "other";
}

function curveData(series, names, yLabel) {
  const list = names.map((n) => ({ label: n, points: series[n].map(([step, v]) => [step, v === null ? NaN : v]) }));
  const positive = list.every((s) => s.points.every(([, v]) => !Number.isFinite(v) || v > 0));
  return { xLabel: "epoch (step)", yLabel, logX: false, logY: positive && list.some((s) => s.points.length > 1) && names.some((n) => metricGroup(n) !== "other"), series: list };
}

function jobView(main, id) {
  const head = el("div");
  const curves = el("div", { class: "curves", id: "curves" });
  const after = el("div", { class: "after" });
  main.append(head, el("h2", {}, "Learning curves"), curves, after);
  const groups = new Map();
  const state = { attempt: null, series: {}, from: 0, resultShown: false, status: null, rungs: [] };

  function mergeMetrics(m) {
    if (m.attempt !== state.attempt) { state.attempt = m.attempt; state.series = {}; }
    for (const [name, points] of Object.entries(m.series)) {
      const kept = (state.series[name] || []).filter(([step]) => step < m.from);
      state.series[name] = kept.concat(points);
    }
    // Points of the last step may still be arriving: ask for it again next time.
    if (m.last_step !== null) state.from = m.last_step;
  }

  function drawCurves() {
    const names = Object.keys(state.series).sort();
    if (!names.length) { if (!curves.querySelector(".chart")) curves.replaceChildren(el("p", { class: "muted" }, "no metric points yet")); return; }
    if (curves.querySelector(".muted")) curves.replaceChildren();
    for (const g of ["loss", "parts", "other"]) {
      const mine = names.filter((n) => metricGroup(n) === g);
      if (!mine.length) continue;
      if (!groups.has(g)) {
        const box = el("div", { class: "curve", "data-group": g }, el("h3", {}, { loss: "loss", parts: "loss parts (before weighting)", other: "other metrics" }[g]));
        curves.append(box);
        groups.set(g, chart(box, { height: 280 }));
      }
      const data = curveData(state.series, mine, g === "other" ? "value" : "loss");
      // A search's trial: its rungs on the validation loss, promoted and pruned apart.
      if (g === "loss" && state.rungs.length) {
        for (const [verdict, label] of [["promote", "rung: promoted"], ["prune", "rung: pruned"], [null, "rung: waiting"]]) {
          const at = state.rungs.filter((r) => r.decision === verdict && r.value !== null && (!r.basis || r.basis.metric === "val_loss"));
          if (at.length) data.series.push({ label, markers: true, points: at.map((r) => [r.epoch, r.value]) });
        }
      }
      groups.get(g).setData(data);
    }
  }

  function drawResult(job) {
    const r = job.result;
    after.replaceChildren();
    if (!r) return;
    after.append(el("h2", {}, "Result"),
      el("table", { class: "grid small kv" }, el("tbody", {}, [
        ["state_pred_loss", fmt(r.state_pred_loss)], ["mse", fmt(r.mse)], ["epochs", r.epochs], ["best epoch", r.best_epoch],
        ["best val loss", fmt(r.best_val_loss)], ["train seconds", fmt(r.train_seconds)], ["parameters", r.params],
        ["|X|, |Z|, hidden", r.state_dim + ", " + r.latent_dim + ", " + r.hidden],
        ["spectral radius", r.spectral_radius === undefined || r.spectral_radius === null ? "-" :
          job.unstable ? el("span", { class: "unstable", title: "an eigenvalue of K lies outside the unit circle: forecasts grow without bound" }, fmt(r.spectral_radius) + " unstable") : fmt(r.spectral_radius)],
        ["ran on", job.provenance ? el("span", { id: "provenance" }, job.provenance.host + ", dha " + job.provenance.release + ", " + job.provenance.isa + ", " + job.provenance.threads + (job.provenance.threads === 1 ? " thread" : " threads")) : "-"],
        ["model", job.model ? el("a", { href: "/api/jobs/" + job.id + "/model", download: "dha-job-" + job.id + ".safetensors", id: "model-download" },
          "download (" + Math.round(job.model.size / 1024) + " KiB, safetensors)") : "none"]].map(([k, v]) => el("tr", {}, el("th", {}, k), el("td", { class: "num" }, v))))));
    if (r.pred_loss_per_step && r.pred_loss_per_step.length) {
      const box = el("div", { class: "curve", id: "per-step" }, el("h3", {}, "prediction error per step (test)"));
      after.append(box);
      const dt = r.dt || 1;
      const pts = r.pred_loss_per_step.map((v, t) => [t * dt, v === null ? NaN : v]);
      chart(box, { height: 260 }).setData({ xLabel: "prediction time [s]", yLabel: "||x_t - x_hat_t||", logX: false, logY: pts.every(([, v]) => !Number.isFinite(v) || v > 0), series: [{ label: "error", points: pts }] });
    }
    if (r.eigenvalues && r.eigenvalues.length) {
      const box = el("div", { class: "curve", id: "eigenvalues" }, el("h3", {}, "Koopman eigenvalues per isotypic subspace"));
      after.append(box);
      const names = [...new Set(r.eigenvalues.map((e) => e.isotypic))];
      chart(box, { height: 320, mode: "points" }).setData({ xLabel: "Re", yLabel: "Im", logX: false, logY: false,
        series: names.map((n) => ({ label: n, points: r.eigenvalues.filter((e) => e.isotypic === n).map((e) => [e.re, e.im]) })) });
    }
    if (r.energy) {
      const box = el("div", { class: "curve", id: "energy" }, el("h3", {}, "energy share per isotypic subspace (" + r.energy.energy + ")"));
      after.append(box);
      chart(box, { height: 260 }).setData({ xLabel: "time [s]", yLabel: "share", logX: false, logY: false,
        series: r.energy.subspaces.map((s) => ({ label: s.isotypic, points: s.share.map((v, i) => [i * r.energy.dt, v]) })) });
    }
    if (r.observables && r.observables.length) {
      after.append(el("h3", {}, "errors per observable"), el("table", { class: "grid small" },
        el("thead", {}, el("tr", {}, el("th", {}, "observable"), el("th", {}, "mse"), el("th", {}, "mean error"))),
        el("tbody", {}, r.observables.map((o) => el("tr", {}, el("td", {}, o.name), el("td", { class: "num" }, fmt(o.mse)), el("td", { class: "num" }, fmt(o.mean_error)))))));
    }
  }

  async function refresh() {
    const job = await api("/api/jobs/" + id);
    state.rungs = job.rungs || [];
    document.title = "dha: job " + job.id;
    fill(head, 
      el("h1", {}, "Job " + job.id, " ", statusBadge(job.status)),
      el("p", { class: "summary" }, "sweep ", el("a", { href: "#/sweep/" + job.sweep.id }, job.sweep.name), ", seed " + job.seed + ", config " + job.config_hash.slice(0, 12) + ", curves of attempt " + job.metrics_attempt),
      job.error ? el("p", { class: "error-text" }, job.error) : null,
      el("h2", {}, "Attempts"),
      el("table", { class: "grid small", id: "attempts" },
        el("thead", {}, el("tr", {}, ["attempt", "worker", "host", "started", "ended", "outcome", "resumed", "error"].map((h) => el("th", {}, h)))),
        el("tbody", {}, job.attempts.map((a) => el("tr", {}, el("td", { class: "num" }, a.attempt), el("td", {}, a.worker_id), el("td", {}, a.host || "-"),
          el("td", {}, time(a.started_at)), el("td", {}, time(a.ended_at)), el("td", {}, a.outcome ? statusBadge(a.outcome) : statusBadge("running")),
          el("td", { class: "resumed" }, a.resumed ? "at epoch " + a.resumed.epoch + " from attempt " + a.resumed.from_attempt : (a.resume_note ? "from epoch 0: " + a.resume_note : "")),
          el("td", {}, a.error || ""))))),
      job.rungs && job.rungs.length ? [el("h2", {}, "Rungs (model search)"),
        el("table", { class: "grid small", id: "rungs" },
          el("thead", {}, el("tr", {}, ["rung", "check", "epoch", "value", "decision", "why"].map((h) => el("th", {}, h)))),
          el("tbody", {}, job.rungs.map((r) => el("tr", {}, el("td", { class: "num" }, r.rung), el("td", { class: "num" }, r.checks), el("td", { class: "num" }, r.epoch),
            el("td", { class: "num" }, r.value === null ? "NaN" : fmt(r.value)), el("td", {}, r.decision ? statusBadge(r.decision === "prune" ? "pruned" : "promoted") : "waiting"),
            el("td", {}, rungWhy(r))))))] : null,
      el("details", {}, el("summary", {}, "spec"), el("pre", {}, JSON.stringify(job.spec, null, 2))));
    if (job.metrics_attempt !== state.attempt || job.status === "running" || job.status === "queued" || job.status === "paused" || !state.fetchedFinal) {
      const attempt = job.metrics_attempt >= 1 ? "&attempt=" + job.metrics_attempt : "";
      const from = job.metrics_attempt === state.attempt ? state.from : 0;
      mergeMetrics(await api("/api/jobs/" + id + "/metrics?from=" + from + attempt));
      state.fetchedFinal = job.status !== "running" && job.status !== "queued" && job.status !== "paused";
      drawCurves();
    }
    if (job.result && !state.resultShown) { state.resultShown = true; drawResult(job); }
  }

  every(1000, refresh);
}

/** What a rung's decision compared: `rank 5 of 6 (keep 2), threshold 0.0274` or `median 0.0274 of 4`. */
function rungWhy(r) {
  const b = r.basis;
  if (!b) return "";
  const t = b.threshold === null || b.threshold === undefined ? "-" : fmt(b.threshold);
  const note = b.note ? " (" + b.note + ")" : "";
  if (b.rule === "asha") return "rank " + b.rank + " of " + b.of + " (keep " + b.keep + "), " + b.metric + " threshold " + t + note;
  return b.metric + " against the median " + t + " of " + (b.of || 0) + " earlier" + note;
}

// ---- compare ---------------------------------------------------------------------------

function compareView(main, params) {
  document.title = "dha: compare";
  const ids = (params.get("jobs") || "").split(",").map((s) => s.trim()).filter((s) => /^\d+$/.test(s));
  const input = el("input", { size: 30, value: ids.join(","), placeholder: "job ids, e.g. 3,7,12" });
  const metric = el("select", { onchange: () => draw() });
  const box = el("div", { class: "curve", id: "compare-chart" });
  main.append(el("h1", {}, "Compare jobs"),
    el("p", { class: "muted" }, "Tick jobs in a sweep's table and press Compare selected, or type their ids."),
    el("div", { class: "filters" }, el("label", {}, "jobs ", input), el("button", { type: "button", onclick: () => { location.hash = "#/compare?jobs=" + input.value.replace(/\s/g, ""); } }, "show"), el("label", {}, "metric ", metric)),
    box);
  const ch = chart(box, { height: 380 });
  let loaded = [];
  function draw() {
    const names = [...new Set(loaded.flatMap((l) => Object.keys(l.metrics.series)))].sort();
    const current = metric.value || (names.includes("val_loss") ? "val_loss" : names[0]);
    if (metric.options.length !== names.length) metric.replaceChildren(...names.map((n) => el("option", { value: n }, n)));
    if (current) metric.value = current;
    const series = loaded.filter((l) => l.metrics.series[current]).map((l) => ({
      label: "job " + l.job.id + " (" + l.job.sweep.name + ", seed " + l.job.seed + ")",
      points: l.metrics.series[current].map(([s, v]) => [s, v === null ? NaN : v]),
    }));
    // Trials of a model search: where each stopped for a decision, on the metric it was judged by.
    for (const l of loaded) {
      const rungs = (l.job.rungs || []).filter((r) => r.value !== null && r.basis && r.basis.metric === current);
      for (const [verdict, what] of [["promote", "promoted"], ["prune", "pruned"]]) {
        const at = rungs.filter((r) => r.decision === verdict);
        if (at.length) series.push({ label: "job " + l.job.id + " " + what, markers: true, points: at.map((r) => [r.epoch, r.value]) });
      }
    }
    const positive = series.every((s) => s.points.every(([, v]) => !Number.isFinite(v) || v > 0));
    ch.setData({ xLabel: "epoch (step)", yLabel: current || "", logX: false, logY: positive && metricGroup(current || "") !== "other", series });
  }
  if (!ids.length) return;
  every(2000, async () => {
    loaded = await Promise.all(ids.map(async (j) => ({ job: await api("/api/jobs/" + j), metrics: await api("/api/jobs/" + j + "/metrics") })));
    draw();
  });
}

// ---- workers ---------------------------------------------------------------------------

function workersView(main) {
  document.title = "dha: workers";
  const body = el("tbody");
  main.append(el("h1", {}, "Workers"), el("table", { class: "grid", id: "workers" },
    el("thead", {}, el("tr", {}, ["worker", "host", "pid", "slots", "running", "completed", "first seen", "last seen", "alive"].map((h) => el("th", {}, h)))), body));
  every(2000, async () => {
    const data = await api("/api/workers");
    body.replaceChildren(...data.workers.map((w) => el("tr", { "data-worker": w.id },
      el("td", {}, w.id), el("td", {}, w.host), el("td", { class: "num" }, w.pid), el("td", { class: "num" }, w.slots),
      el("td", { class: "num" }, w.running), el("td", { class: "num" }, w.completed), el("td", {}, time(w.first_seen)),
      el("td", {}, ago(w.last_seen, data.now)), el("td", {}, statusBadge(w.alive ? "alive" : "gone")))));
    if (!data.workers.length) body.append(el("tr", {}, el("td", { colspan: 9, class: "muted" }, "No worker has connected yet.")));
  });
}
})();
