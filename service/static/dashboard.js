// sncm-serve dashboard: polls /monitor once a second and draws on canvases. No libraries, no network
// beyond this server.
"use strict";
const POLL_MS = 1000;
const COLORS = { bar: "#58a6ff", prior: "#f0b429", grid: "#2d333b", text: "#8a93a0", db: "#a5d6ff", thr: "#f85149", p99: "#f0b429", p50: "#3fb950" };
const panels = {};

function el(tag, attrs, ...kids) {
  const e = document.createElement(tag);
  Object.entries(attrs || {}).forEach(([k, v]) => (k === "class" ? (e.className = v) : e.setAttribute(k, v)));
  kids.forEach((k) => e.append(k));
  return e;
}

function fmt(x, digits = 3) { return x === null || x === undefined || Number.isNaN(x) ? "–" : Number(x).toFixed(digits); }

function panel(name) {
  if (panels[name]) return panels[name];
  const badge = el("span", { class: "badge" }, "…");
  const meta = el("div", { class: "meta" });
  const hist = el("canvas", { width: 560, height: 170 });
  const db = el("canvas", { width: 560, height: 110 });
  const box = el("div", { class: "panel", id: "cmd-" + name }, el("h2", {}, name, badge), meta, hist, db);
  document.getElementById("commands").append(box);
  return (panels[name] = { badge, meta, hist, db });
}

function frame(ctx, w, h, pad) {
  ctx.clearRect(0, 0, w, h);
  ctx.strokeStyle = COLORS.grid;
  ctx.lineWidth = 1;
  ctx.strokeRect(pad.l, pad.t, w - pad.l - pad.r, h - pad.t - pad.b);
}

function drawHistogram(canvas, histogram, priorDist) {
  // sqrt scale: the Bhattacharyya coefficient is the dot product of the two curves as drawn, and a
  // peaked window no longer flattens a broad prior
  const hist = histogram.map(Math.sqrt), prior = priorDist.map(Math.sqrt);
  const ctx = canvas.getContext("2d");
  const w = canvas.width, h = canvas.height, pad = { l: 8, r: 8, t: 8, b: 18 };
  frame(ctx, w, h, pad);
  const pw = w - pad.l - pad.r, ph = h - pad.t - pad.b, n = prior.length;
  const top = Math.max(1e-9, ...hist, ...prior);
  const bw = pw / n;
  ctx.fillStyle = COLORS.bar;
  hist.forEach((v, i) => { const bh = (v / top) * ph; ctx.fillRect(pad.l + i * bw, pad.t + ph - bh, Math.max(bw - 0.5, 0.5), bh); });
  ctx.strokeStyle = COLORS.prior;
  ctx.lineWidth = 1.5;
  ctx.beginPath();
  prior.forEach((v, i) => { const x = pad.l + (i + 0.5) * bw, y = pad.t + ph - (v / top) * ph; i ? ctx.lineTo(x, y) : ctx.moveTo(x, y); });
  ctx.stroke();
  ctx.fillStyle = COLORS.text;
  ctx.font = "11px system-ui";
  [["−1 (left)", pad.l, "left"], ["0", pad.l + pw / 2, "center"], ["+1 (right)", pad.l + pw, "right"]].forEach(([t, x, a]) => {
    ctx.textAlign = a; ctx.fillText(t, x, h - 4);
  });
  ctx.strokeStyle = COLORS.grid;
  ctx.beginPath(); ctx.moveTo(pad.l + pw / 2, pad.t); ctx.lineTo(pad.l + pw / 2, pad.t + ph); ctx.stroke();
}

function drawSeries(canvas, series, opts) {
  // series: [{points: [[t, y], ...], color, dash}], y from 0 to a max that fits every series and line
  const ctx = canvas.getContext("2d");
  const w = canvas.width, h = canvas.height, pad = { l: 40, r: 8, t: 8, b: 16 };
  frame(ctx, w, h, pad);
  const all = series.flatMap((s) => s.points.filter((p) => p[1] !== null));
  const ts = all.map((p) => p[0]);
  const t1 = ts.length ? Math.max(...ts) : Date.now() / 1000, t0 = Math.min(t1 - 10, ...ts);
  const ymax = Math.max(opts.minMax || 1e-9, ...all.map((p) => p[1])) * 1.1;
  const pw = w - pad.l - pad.r, ph = h - pad.t - pad.b;
  const X = (t) => pad.l + ((t - t0) / Math.max(t1 - t0, 1e-9)) * pw, Y = (y) => pad.t + ph - (y / ymax) * ph;
  ctx.fillStyle = COLORS.text;
  ctx.font = "11px system-ui";
  ctx.textAlign = "right";
  ctx.fillText(fmt(ymax, opts.digits ?? 2), pad.l - 4, pad.t + 9);
  ctx.fillText("0", pad.l - 4, pad.t + ph);
  ctx.textAlign = "left";
  ctx.fillText(opts.label || "", pad.l + 4, h - 3);
  series.forEach((s) => {
    ctx.strokeStyle = s.color;
    ctx.lineWidth = 1.5;
    ctx.setLineDash(s.dash ? [5, 4] : []);
    ctx.beginPath();
    let pen = false;
    s.points.forEach(([t, y]) => {
      if (y === null) { pen = false; return; }
      pen ? ctx.lineTo(X(t), Y(y)) : ctx.moveTo(X(t), Y(y));
      pen = true;
    });
    ctx.stroke();
  });
  ctx.setLineDash([]);
}

function render(data) {
  document.getElementById("model").textContent = `${data.model.model_name} ${data.model.model_version}${data.model.int8 ? " (int8)" : ""}`;
  const t = data.traffic;
  document.getElementById("rate").textContent = fmt(t.requests_per_s, 1);
  document.getElementById("p50").textContent = t.latency_ms_p50 === null ? "–" : fmt(t.latency_ms_p50, 2) + " ms";
  document.getElementById("p99").textContent = t.latency_ms_p99 === null ? "–" : fmt(t.latency_ms_p99, 2) + " ms";
  document.getElementById("queue").textContent = t.queue_frames;
  document.getElementById("served").textContent = t.frames_served_total;
  document.getElementById("window").textContent = data.window;
  const now = Date.now() / 1000;
  const th = t.history; // [t, requests/s, p50 ms, p99 ms]
  drawSeries(document.getElementById("traffic-rate"), [{ points: th.map((p) => [p[0], p[1]]), color: COLORS.db }],
    { label: "requests/s", minMax: 1, digits: 0 });
  drawSeries(document.getElementById("traffic-latency"), [
    { points: th.map((p) => [p[0], p[2]]), color: COLORS.p50 },
    { points: th.map((p) => [p[0], p[3]]), color: COLORS.p99 },
  ], { label: "latency p50 (green), p99 (amber) [ms]", minMax: 1, digits: 1 });
  let drifting = [], waiting = [];
  const LABEL = { not_followed: "NOT FOLLOWED", following: "following", no_verdict: "no verdict yet", uncalibrated: "uncalibrated" };
  Object.entries(data.commands).forEach(([name, c]) => {
    const p = panel(name);
    const s = c.steering, i = c.interrupted, e = c.combined || {};
    if (c.verdict === "not_followed") drifting.push(name);
    else if (c.verdict === "no_verdict") waiting.push(`${name} ${s.passages} of ${s.needed}`);
    p.badge.textContent = LABEL[c.verdict] || c.verdict;
    p.badge.className = "badge " + (c.verdict === "not_followed" ? "bad" : c.verdict === "following" ? "ok" : "");
    p.meta.textContent = `passages ${s.passages}/${s.window}: unlike the demonstrations ${s.flagged} (alarm at ${s.alarm ?? "–"}) · ` +
      `interrupted ${i.flagged} (alarm at ${i.alarm ?? "–"}) · either ${e.alarm == null ? "–" : `${e.flagged} (alarm at ${e.alarm})`} · frames ${c.samples}/${c.capacity} · D_B ${fmt(c.distance)} · mean steer ${fmt(c.mean_steer)}`;
    drawHistogram(p.hist, c.histogram, c.prior);
    const hist = c.history.map(([t, d]) => [t, d]);
    const span = hist.length ? [hist[0][0], hist[hist.length - 1][0]] : [now - 10, now];
    drawSeries(p.db, [
      { points: hist, color: COLORS.db },
      { points: [[span[0], c.threshold], [span[1], c.threshold]], color: COLORS.thr, dash: true },
    ], { label: "frame window D_B over time (shown only; exporter's threshold dashed)", minMax: c.threshold });
  });
  const status = document.getElementById("status");
  if (!data.passages || !data.passages.calibrated) status.textContent = "monitor uncalibrated: re-export the bundle with sncm-export";
  else if (drifting.length) status.textContent = "not followed: " + drifting.join(", ");
  else if (waiting.length) status.textContent = "no verdict yet: " + waiting.join(", ");
  else status.textContent = "every command followed";
  status.className = "badge " + (drifting.length ? "bad" : waiting.length || !(data.passages && data.passages.calibrated) ? "" : "ok");
}

async function poll() {
  try {
    const r = await fetch("/monitor", { cache: "no-store" });
    const data = await r.json();
    if (!r.ok) throw new Error(data.error || r.status);
    render(data);
  } catch (e) {
    const status = document.getElementById("status");
    status.textContent = "not serving: " + e.message;
    status.className = "badge bad";
  }
  setTimeout(poll, POLL_MS);
}
poll();
