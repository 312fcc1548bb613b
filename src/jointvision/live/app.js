"use strict";
// The live view: angle events (server-sent), the pictures, a scrolling plot, the buttons.
// The picture, the big number, the status and the plot's last point are all of one frame: the picture's (each
// picture says its frame), or the newest row while no pictures come. Nothing new for STALE_MS: marked stale.
const WINDOW_S = 10;
const STALE_MS = 1500;
const ROWS_KEPT = 600;
const jv = (window.jv = { samples: [], rows: new Map(), events: 0, pictures: 0, state: {}, connected: false,
                          run: null, shown: null, lastEvent: 0, lastPicture: 0, stale: false });
const $ = (id) => document.getElementById(id);
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

function fmt(v, digits, unit) {
  return v === null || v === undefined ? "-" : v.toFixed(digits) + (unit ? " " + unit : "");
}

function showRow(r) {
  jv.shown = r;
  $("angle").textContent = r.angle_deg === null ? "- deg" : r.angle_deg.toFixed(2) + " deg";
  $("status").textContent =
    "frame " + r.frame + "   t " + fmt(r.t_s, 2, "s") + "\n" +
    "status " + r.status + (r.flags.length ? "   flags " + r.flags.join(" ") : "") + "\n" +
    "sigma " + fmt(r.sigma_deg, 3, "deg") + "   fps " + fmt(r.fps, 1) +
    "   latency " + fmt(r.latency_ms, 1, "ms") + (r.dropped_frames ? "   dropped " + r.dropped_frames : "");
  scheduleDraw();
}

function rowFor(frame) {
  // the row of a picture's frame (or the newest one before it)
  const r = jv.rows.get(frame);
  if (r) return r;
  let best = null;
  for (const s of jv.samples) if (s.frame <= frame && (!best || s.frame > best.frame)) best = s;
  return best;
}

function showState(s) {
  const rec = $("record");
  rec.textContent = s.recording ? "Stop recording" : "Start recording";
  rec.classList.toggle("on", !!s.recording);
  $("zero").disabled = !!s.zeroing;
  if (s.zero_max_spread_deg !== undefined) {
    $("zero").title = "Hold the joint still at 0 deg, then press (refused if the frames spread over " +
                      s.zero_max_spread_deg + " deg RMS: the joint moved)";
  }
  if (s.message) $("message").textContent = s.message;
}

let drawPending = false;
function scheduleDraw() {
  if (!drawPending) { drawPending = true; requestAnimationFrame(draw); }
}

function draw() {
  drawPending = false;
  const c = $("plot"), g = c.getContext("2d");
  const w = c.width, h = c.height, left = 46, bottom = 30, top = 8, right = 6;
  g.fillStyle = "#111"; g.fillRect(0, 0, w, h);
  g.fillStyle = "#888"; g.font = "11px sans-serif";
  g.save(); g.translate(11, (h - bottom) / 2); g.rotate(-Math.PI / 2); g.textAlign = "center";
  g.fillText("angle (deg)", 0, 0); g.restore();
  g.textAlign = "center"; g.fillText("t (s)", left + (w - left - right) / 2, h - 3); g.textAlign = "left";
  const upto = jv.shown ? jv.shown.t_s : -Infinity;
  const s = jv.samples.filter((r) => r.t_s <= upto);
  jv.axes = { y: "angle (deg)", x: "t (s)" };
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
  const x = (t) => left + (t - t0) / WINDOW_S * (w - left - right);
  const y = (v) => h - bottom - (v - lo) / (hi - lo) * (h - bottom - top);
  g.strokeStyle = "#333"; g.fillStyle = "#888"; g.lineWidth = 1;
  for (let k = 0; k <= 4; k++) {
    const v = lo + (hi - lo) * k / 4;
    g.beginPath(); g.moveTo(left, y(v)); g.lineTo(w - right, y(v)); g.stroke();
    g.textAlign = "right"; g.fillText(v.toFixed(1), left - 4, y(v) + 4); g.textAlign = "left";
  }
  g.textAlign = "center";
  for (let t = Math.ceil(t0 / 2) * 2; t <= t1; t += 2) {  // a tick every 2 s, labelled with the source's time
    g.beginPath(); g.moveTo(x(t), h - bottom); g.lineTo(x(t), h - bottom + 4); g.stroke();
    g.fillText(t.toFixed(0), x(t), h - bottom + 15);
  }
  g.textAlign = "left";
  // per-frame angle: dots (the raw one of a filtered track)
  g.fillStyle = "#9aa";
  let n = 0;
  for (const r of s) {
    const v = r.filtered ? r.angle_raw_deg : r.angle_deg;
    if (v !== null && v !== undefined) { g.fillRect(x(r.t_s) - 1, y(v) - 1, 2.5, 2.5); n++; }
  }
  jv.plotted = n;
  jv.plottedUpTo = s[s.length - 1].frame;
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

function newRun(run) {
  jv.run = run; jv.samples.length = 0; jv.rows.clear(); jv.shown = null; jv.pictureSeq = 0;
}

function connect() {
  const es = new EventSource("/events");
  es.onopen = () => { jv.connected = true; };
  es.onmessage = (e) => {
    const r = JSON.parse(e.data);
    jv.events++;
    jv.lastEvent = performance.now();
    if (r.run !== jv.run) newRun(r.run);  // the tracker was restarted: its own frames from now on
    const s = jv.samples;
    if (s.length && r.t_s < s[s.length - 1].t_s) { s.length = 0; jv.rows.clear(); }  // a new source
    s.push(r);
    jv.rows.set(r.frame, r);
    if (jv.rows.size > ROWS_KEPT) jv.rows.delete(jv.rows.keys().next().value);
    $("legend-filtered").hidden = !r.filtered;
    while (s.length && s[0].t_s < r.t_s - WINDOW_S) s.shift();
    jv.last = r;
    if (performance.now() - jv.lastPicture > 1000) showRow(r);  // no pictures coming: the rows themselves
  };
  es.addEventListener("state", (e) => { jv.state = JSON.parse(e.data); jv.states = (jv.states || 0) + 1;
                                        showState(jv.state); });
  es.onerror = () => { jv.connected = false; };
}

async function pictures() {
  // the newest picture, each one after the last (the server waits for a new one), and the row of its frame
  jv.pictureSeq = 0;
  for (;;) {
    try {
      const r = await fetch("/frame.jpg?after=" + jv.pictureSeq, { cache: "no-store" });
      if (r.status !== 200) { await sleep(200); continue; }
      const run = r.headers.get("X-Run");
      const frame = Number(r.headers.get("X-Frame"));
      const blob = await r.blob();
      if (run !== jv.run && jv.run !== null) { newRun(run); }
      jv.pictureSeq = Number(r.headers.get("X-Picture-Seq"));
      const img = $("view"), old = img.src;
      img.src = URL.createObjectURL(blob);
      if (old.startsWith("blob:")) URL.revokeObjectURL(old);
      jv.pictures++;
      jv.lastPicture = performance.now();
      jv.pictureFrame = frame;
      const row = rowFor(frame);
      if (row) showRow(row);
    } catch (err) {  // the tracker stopped or restarts: its pictures start over
      jv.pictureSeq = 0;
      await sleep(1000);
    }
  }
}

function watchStale() {
  const age = performance.now() - Math.max(jv.lastEvent, jv.lastPicture);
  const stale = jv.events > 0 && age > STALE_MS;
  jv.stale = stale;
  document.body.classList.toggle("stale", stale);
  const note = $("stale");
  note.hidden = !stale;
  if (stale) {
    note.textContent = "stale: nothing new for " + (age / 1000).toFixed(0) + " s" +
                       (jv.connected ? "" : " (the tracker stopped or cannot be reached; retrying)");
  }
}

async function post(path, body) {
  const states = jv.states || 0;
  try {
    const r = await fetch(path, { method: "POST", headers: { "Content-Type": "application/json" },
                                  body: JSON.stringify(body || {}) });
    const j = await r.json();
    // the reply's message, unless a state event came meanwhile: that one is newer
    if ((jv.states || 0) === states || j.error) $("message").textContent = j.message || j.error || "";
    // the buttons follow the state events only: the reply's state is from before the tracker acted, and it
    // may arrive after a newer event
  } catch (err) {
    $("message").textContent = "the tracker does not answer: " + err;
  }
}

$("zero").onclick = () => post("/api/zero");
$("record").onclick = () => post("/api/record", { on: !jv.state.recording });
setInterval(watchStale, 250);
connect();
pictures();
