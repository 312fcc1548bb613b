// The flashing screen of 'jointvision latency': flips the screen at the times /schedule gives and reports, for
// each flip, the time (ms since the epoch, this computer's clock) of the frame the change was presented in:
// the timestamp of the animation frame after the one that changed the colour.
"use strict";
const screen_ = document.getElementById("screen");
const state = document.getElementById("state");
const post = (path, body) => fetch(path, {method: "POST", headers: {"Content-Type": "application/json"},
                                          body: JSON.stringify(body)});
const epochMs = (ts) => performance.timeOrigin + ts;

async function run() {
  const schedule = await (await fetch("schedule")).json();
  document.getElementById("count").textContent = String(schedule.offsets_s.length);
  document.getElementById("start").addEventListener("click", async () => {
    try { await document.documentElement.requestFullscreen(); } catch (e) { /* a window works as well */ }
    document.body.classList.add("running");
    const t0 = performance.now() + 1000 * schedule.lead_s;
    await post("start", {t_ms: epochMs(performance.now())});
    for (let i = 0; i < schedule.offsets_s.length; i++) {
      const bright = i % 2 === 0;
      const due = t0 + 1000 * schedule.offsets_s[i];
      await new Promise((ok) => setTimeout(ok, Math.max(0, due - performance.now() - 20)));
      const shown = await new Promise((ok) => {
        const change = () => {
          if (performance.now() < due - 8) { requestAnimationFrame(change); return; }
          screen_.style.background = bright ? "#fff" : "#000";
          requestAnimationFrame((ts) => ok(ts));
        };
        requestAnimationFrame(change);
      });
      post("flip", {i: i, bright: bright, t_ms: epochMs(shown)});
    }
    await post("done", {});
    document.body.classList.remove("running");
    screen_.style.background = "#000";
    state.textContent = "done: the measurement is in the terminal.";
  });
}
run().catch((e) => { state.textContent = "error: " + e; });
