// airdata dashboard: live air data per vehicle from the ground station's API.
// Data: /api/stream (server-sent events, 2 Hz) for the live values, /api/vehicles/{id}/history
// for the time series when a vehicle appears or the estimator changes, /api/alarms.
"use strict";

const WINDOW_S = 120;
const ALPHA_MIN_DEG = -5;
const cards = new Map(); // vehicle id -> {el, plot, data, lastT}
const $ = (sel, root = document) => root.querySelector(sel);
const estimatorSelect = $("#estimator");
const tokenInput = $("#token");
tokenInput.value = localStorage.getItem("airdata-token") || "";
tokenInput.addEventListener("change", () => localStorage.setItem("airdata-token", tokenInput.value));

function estimator() { return estimatorSelect.value; }
function fmt(x, digits = 1) { return x === null || x === undefined || !isFinite(x) ? "–" : x.toFixed(digits); }

function makeCompassTicks(svg) {
  const g = $(".ticks", svg);
  for (let d = 0; d < 360; d += 30) {
    const r = (d * Math.PI) / 180;
    const l = document.createElementNS("http://www.w3.org/2000/svg", "line");
    l.setAttribute("x1", 92 * Math.sin(r)); l.setAttribute("y1", -92 * Math.cos(r));
    l.setAttribute("x2", 100 * Math.sin(r)); l.setAttribute("y2", -100 * Math.cos(r));
    g.appendChild(l);
  }
}

function makeCard(id) {
  const el = $("#vehicle-template").content.firstElementChild.cloneNode(true);
  el.dataset.id = id;
  $(".name", el).textContent = id;
  makeCompassTicks($(".compass", el));
  for (const b of el.querySelectorAll(".restart")) {
    b.addEventListener("click", () => restart(id, b.dataset.target, el));
  }
  $("#empty")?.remove();
  $("#vehicles").appendChild(el);
  const data = [[], [], [], []];
  const plot = new uPlot({
    width: 530, height: 170,
    cursor: { show: true },
    scales: { x: { time: false }, deg: {}, mps: {} },
    axes: [
      { label: "flight time (s)" },
      { scale: "deg", label: "deg", stroke: "#1f6fd6" },
      { scale: "mps", label: "m/s", side: 1, grid: { show: false }, stroke: "#2a8a3a" },
    ],
    series: [
      { label: "flight time (s)" },
      { label: "AoA (deg)", scale: "deg", stroke: "#1f6fd6", width: 1.5, points: { show: false } },
      { label: "sideslip (deg)", scale: "deg", stroke: "#9b59b6", width: 1, points: { show: false } },
      { label: "airspeed (m/s)", scale: "mps", stroke: "#2a8a3a", width: 1.5, points: { show: false } },
    ],
  }, data, $(".chart", el));
  const card = { el, plot, data, lastT: -Infinity };
  cards.set(id, card);
  loadHistory(id);
  return card;
}

function pushSample(card, s) {
  if (!(s.t_s > card.lastT)) return;
  card.lastT = s.t_s;
  const [t, a, b, v] = card.data;
  t.push(s.t_s); a.push(s.alpha_deg); b.push(s.beta_deg); v.push(s.airspeed_mps);
  while (t.length && t[0] < s.t_s - WINDOW_S) { t.shift(); a.shift(); b.shift(); v.shift(); }
}

async function loadHistory(id) {
  const card = cards.get(id);
  const est = estimator();
  try {
    const r = await fetch(`/api/vehicles/${encodeURIComponent(id)}/history?estimator=${est}&max_points=1200`);
    if (!r.ok) return;
    const h = await r.json();
    const samples = h.estimators[est] || [];
    card.data.forEach((c) => (c.length = 0));
    card.lastT = -Infinity;
    const tEnd = samples.length ? samples[samples.length - 1].t_s : 0;
    for (const s of samples) if (s.t_s >= tEnd - WINDOW_S) pushSample(card, s);
    card.plot.setData(card.data);
  } catch (e) { console.warn("history", e); }
}

function drawCompass(svg, steady, gust) {
  // arrows point where the air goes (north up, east right); length scaled to the wind
  const total = Math.hypot(steady[0], steady[1]) + Math.hypot(gust[0], gust[1]);
  const fullScale = Math.max(5, Math.ceil(total / 5) * 5);
  const k = 85 / fullScale;
  const sx = steady[1] * k, sy = -steady[0] * k;
  const s = $(".steady", svg), g = $(".gustline", svg);
  s.setAttribute("x2", sx); s.setAttribute("y2", sy);
  g.setAttribute("x1", sx); g.setAttribute("y1", sy);
  g.setAttribute("x2", sx + gust[1] * k); g.setAttribute("y2", sy - gust[0] * k);
  $(".scale", svg).textContent = `rim = ${fullScale} m/s`;
}

function drawMargin(el, v, e) {
  const gauge = $(".gauge", el);
  const text = $(".margin-text", el);
  if (v.alpha_stall_deg === null || v.alpha_stall_deg === undefined) {
    text.textContent = "(stall angle unknown for this aircraft)";
    return;
  }
  const lo = ALPHA_MIN_DEG, hi = v.alpha_stall_deg;
  const x = (a) => Math.max(0, Math.min(300, ((a - lo) / (hi - lo)) * 300));
  const s3 = 3 * e.alpha_sigma_deg;
  $(".needle", gauge).setAttribute("x1", x(e.alpha_deg));
  $(".needle", gauge).setAttribute("x2", x(e.alpha_deg));
  $(".band", gauge).setAttribute("x", x(e.alpha_deg - s3));
  $(".band", gauge).setAttribute("width", Math.max(1, x(e.alpha_deg + s3) - x(e.alpha_deg - s3)));
  const m = e.stall_margin_deg;
  text.textContent = `${fmt(m)} deg (at least ${fmt(m - s3)} deg at 3 sigma; stall at ${fmt(hi)} deg)`;
  el.classList.toggle("near-stall", m - s3 < 2);
}

function update(v) {
  const card = cards.get(v.id) || makeCard(v.id);
  const el = card.el;
  const state = $(".state", el);
  state.textContent = v.alive ? "alive" : "lost";
  state.className = "badge state " + (v.alive ? "alive" : "lost");
  const cross = $(".cross", el);
  if (v.active_alarms > 0) { cross.textContent = `${v.active_alarms} alarm(s)`; cross.className = "badge cross alarm"; }
  else if (v.suspended) { cross.textContent = "cross-check suspended"; cross.className = "badge cross warn"; cross.title = v.suspended; }
  else { cross.textContent = "cross-check ok"; cross.className = "badge cross ok"; }
  const rec = $(".rec", el), r = v.recording;
  rec.hidden = !r;
  if (r) {
    rec.textContent = r.state === "failed" ? "recording failed" : r.state === "recording" ? "recording" : "recorded";
    rec.className = "badge rec " + (r.state === "failed" ? "alarm" : r.error ? "warn" : "ok");
    rec.title = [r.path, r.error].filter(Boolean).join(": ");
  }
  showPitot($(".pitot", el), v.pitot);
  $(".counters", el).textContent = `${v.frames} frames, ${v.missed} missed, ${v.onboard_estimates} onboard estimates (${v.estimates_missed ?? 0} missed), ${v.not_comparable} not comparable`;
  $(".est-name", el).textContent = estimator();
  const e = v.latest[estimator()];
  if (!e) return;
  $(".airspeed", el).textContent = `${fmt(e.airspeed_mps)} ± ${fmt(e.airspeed_sigma_mps, 2)}`;
  $(".alpha", el).textContent = `${fmt(e.alpha_deg, 2)} ± ${fmt(e.alpha_sigma_deg, 2)}`;
  $(".beta", el).textContent = `${fmt(e.beta_deg, 2)} ± ${fmt(e.beta_sigma_deg, 2)}`;
  const w = e.wind_steady_ned_mps, g = e.wind_turb_ned_mps;
  const speed = Math.hypot(w[0], w[1]);
  const from = (Math.atan2(-w[1], -w[0]) * 180 / Math.PI + 360) % 360;
  $(".wind", el).textContent = `${fmt(speed)} m/s from ${fmt(from, 0)}°, down ${fmt(w[2])}`;
  showSources(el, e.sources);
  $(".gust", el).textContent = fmt(Math.hypot(g[0], g[1], g[2]), 2);
  $(".time", el).textContent = fmt(e.t_s, 1);
  drawCompass($(".compass", el), w, g);
  drawMargin(el, v, e);
  pushSample(card, e);
  card.plot.setData(card.data);
}

// The recommended estimate's source per quantity, next to each readout (empty for the
// other estimators, which have one source each); the API's names in data-source.
const SOURCE_LABELS = {
  none: "initialising", kinematic: "wind triangle", lift_model: "lift model",
  side_force_model: "side-force model", pitot_calibrated: "calibrated pitot", pitot: "pitot",
  turbulence_filter: "turbulence EKF", pitot_gnss_filter: "pitot+GNSS EKF",
  frozen_wind: "frozen wind (pitot failed)",
};

// The pitot's health by the onboard airspeed monitor (the recommended estimate's), at a
// glance: green healthy, yellow learning or suspect, red failed with the check and time.
const PITOT_CLASS = { healthy: "ok", learning: "warn", suspect: "warn", failed: "alarm" };
function showPitot(badge, p) {
  badge.hidden = !p;
  if (!p) return;
  const why = p.reason ? ` (${p.reason})` : "";
  const at = p.state === "failed" && p.failed_at_s !== null ? ` at ${fmt(p.failed_at_s, 1)} s` : "";
  badge.textContent = `pitot ${p.state}${why}${at}`;
  badge.className = `badge pitot ${PITOT_CLASS[p.state] || "warn"}`;
  badge.dataset.state = p.state;
}
function showSources(el, sources) {
  for (const q of ["airspeed", "alpha", "beta", "wind"]) {
    const s = sources ? sources[q] : null;
    const span = $(`.src-${q}`, el);
    span.textContent = s ? `from ${SOURCE_LABELS[s] || s}` : "";
    span.dataset.source = s || "";
  }
}

async function restart(id, target, el) {
  const out = $(".restart-result", el);
  out.textContent = "…";
  try {
    const r = await fetch(`/api/vehicles/${encodeURIComponent(id)}/estimators/${estimator()}/restart?target=${target}`, {
      method: "POST", headers: { Authorization: `Bearer ${tokenInput.value}` },
    });
    const body = await r.json();
    if (!r.ok) { out.textContent = `error ${r.status}: ${body.error}`; return; }
    const parts = [];
    if (body.onboard_epochs) parts.push("onboard epoch " + Object.entries(body.onboard_epochs).map(([k, e]) => `${k} ${e}`).join(", "));
    if (body.ground_restarted) parts.push("ground restarted " + body.ground_restarted.join(", "));
    out.textContent = parts.join("; ");
  } catch (e) { out.textContent = `error: ${e}`; }
}

async function refreshAlarms() {
  try {
    const r = await fetch("/api/alarms");
    const { alarms } = await r.json();
    const tbody = $("#alarms tbody");
    tbody.replaceChildren(...alarms.map((a) => {
      const tr = document.createElement("tr");
      const what = a.kind === "pitot" ? `pitot failed: ${a.reason}` : fmt(a.max_difference, 3);
      for (const c of [a.vehicle, a.kind, a.estimator, a.quantity, fmt(a.since_t_s), what, a.threshold ?? "", a.active ? "active" : "cleared"]) {
        const td = document.createElement("td"); td.textContent = c; tr.appendChild(td);
      }
      return tr;
    }));
  } catch (e) { console.warn("alarms", e); }
}

function connect() {
  const link = $("#link");
  const es = new EventSource("/api/stream?interval_ms=500");
  es.addEventListener("open", () => { link.textContent = "live"; link.className = "badge ok"; });
  es.addEventListener("error", () => { link.textContent = "reconnecting…"; link.className = "badge lost"; });
  es.addEventListener("vehicles", (ev) => {
    const { vehicles } = JSON.parse(ev.data);
    for (const v of vehicles) update(v);
    link.textContent = `live, ${vehicles.length} vehicle(s)`;
  });
}

estimatorSelect.addEventListener("change", () => { for (const id of cards.keys()) loadHistory(id); });
connect();
refreshAlarms();
setInterval(refreshAlarms, 2000);
