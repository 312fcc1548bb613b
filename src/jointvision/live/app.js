"use strict";
// The live view: angle events (server-sent), the MJPEG picture, a scrolling plot, the buttons.
const WINDOW_S = 10;
const jv = (window.jv = { samples: [], events: 0, state: {}, connected: false });
const $ = (id) => document.getElementById(id);

function fmt(v, digits, unit) {
  return v === null || v === undefined ? "-" : v.toFixed(digits) + (unit ? " " + unit : "");
}

function showRow(r) {
  $("angle").textContent = r.angle_deg === null ? "- deg" : r.angle_deg.toFixed(2) + " deg";
  $("status").textContent =
    "frame " + r.frame + "   t " + fmt(r.t_s, 2, "s") + "\n" +
    "status " + r.status + (r.flags.length ? "   flags " + r.flags.join(" ") : "") + "\n" +
    "sigma " + fmt(r.sigma_deg, 3, "deg") + "   fps " + fmt(r.fps, 1) +
    "   latency " + fmt(r.latency_ms, 1, "ms") + (r.dropped_frames ? "   dropped " + r.dropped_frames : "");
}

function showState(s) {
  const rec = $("record");
  rec.textContent = s.recording ? "Stop recording" : "Start recording";
  rec.classList.toggle("on", !!s.recording);
  $("zero").disabled = !!s.zeroing;
  if (s.message) $("message").textContent = s.message;
}

let drawPending = false;
function scheduleDraw() {
  if (!drawPending) { drawPending = true; requestAnimationFrame(draw); }
}

function draw() {
  drawPending = false;
  const c = $("plot"), g = c.getContext("2d");
  const w = c.width, h = c.height, pad = 34;
  g.fillStyle = "#111"; g.fillRect(0, 0, w, h);
  const s = jv.samples;
  if (!s.length) return;
  const t1 = s[s.length - 1].t_s, t0 = t1 - WINDOW_S;
  let lo = Infinity, hi = -Infinity;
  for (const r of s) {
    for (const v of [r.angle_deg, r.angle_raw_deg]) {
      if (v !== null && v !== undefined) { lo = Math.min(lo, v); hi = Math.max(hi, v); }
    }
  }
  if (!isFinite(lo)) { lo = -5; hi = 5; }
  const mid = (lo + hi) / 2, half = Math.max(5, (hi - lo) / 2 * 1.1);
  lo = mid - half; hi = mid + half;
  const x = (t) => pad + (t - t0) / WINDOW_S * (w - pad - 6);
  const y = (v) => h - 16 - (v - lo) / (hi - lo) * (h - 26);
  g.strokeStyle = "#333"; g.fillStyle = "#888"; g.font = "11px sans-serif"; g.lineWidth = 1;
  for (let k = 0; k <= 4; k++) {
    const v = lo + (hi - lo) * k / 4;
    g.beginPath(); g.moveTo(pad, y(v)); g.lineTo(w, y(v)); g.stroke();
    g.fillText(v.toFixed(1), 2, y(v) + 4);
  }
  // per-frame angle: dots (the raw one of a filtered track)
  g.fillStyle = "#9aa";
  let n = 0;
  for (const r of s) {
    const v = r.filtered ? r.angle_raw_deg : r.angle_deg;
    if (v !== null && v !== undefined) { g.fillRect(x(r.t_s) - 1, y(v) - 1, 2.5, 2.5); n++; }
  }
  jv.plotted = n;
  // filtered angle: a line
  if (s.some((r) => r.filtered)) {
    g.strokeStyle = "#5af"; g.lineWidth = 2; g.beginPath();
    let open = false;
    for (const r of s) {
      if (r.angle_deg === null) { open = false; continue; }
      if (open) g.lineTo(x(r.t_s), y(r.angle_deg)); else g.moveTo(x(r.t_s), y(r.angle_deg));
      open = true;
    }
    g.stroke();
  }
}

function connect() {
  const es = new EventSource("/events");
  es.onopen = () => { jv.connected = true; };
  es.onmessage = (e) => {
    const r = JSON.parse(e.data);
    jv.events++;
    const s = jv.samples;
    if (s.length && r.t_s < s[s.length - 1].t_s) s.length = 0;  // a new run
    s.push(r);
    $("legend-filtered").hidden = !r.filtered;
    while (s.length && s[0].t_s < r.t_s - WINDOW_S) s.shift();
    jv.last = r;
    showRow(r);
    scheduleDraw();
  };
  es.addEventListener("state", (e) => { jv.state = JSON.parse(e.data); showState(jv.state); });
  es.onerror = () => { jv.connected = false; $("status").textContent = "connection lost; retrying"; };
}

async function post(path, body) {
  try {
    const r = await fetch(path, { method: "POST", headers: { "Content-Type": "application/json" },
                                  body: JSON.stringify(body || {}) });
    const j = await r.json();
    $("message").textContent = j.message || j.error || "";
    // the buttons follow the state events only: the reply's state is from before the tracker acted, and it
    // may arrive after a newer event
  } catch (err) {
    $("message").textContent = "the tracker does not answer: " + err;
  }
}

$("zero").onclick = () => post("/api/zero");
$("record").onclick = () => post("/api/record", { on: !jv.state.recording });
$("view").onerror = () => setTimeout(() => { $("view").src = "/stream.mjpg?t=" + Date.now(); }, 1000);
connect();
