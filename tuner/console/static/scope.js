// Scope of one drive: position, position demand, following error, torque demand.
// Every telemetry sample is kept (a gap record or a lost record is a null point: a
// break in the line); the view scrolls with drive time and redraws every animation
// frame. Pause, zoom (drag; double click: back), time window, CSV of the visible window.
"use strict";
(() => {
  const main = document.getElementById("main");
  const drive = ST.drive;
  const KEEP_S = 65;                     // longest window + margin
  const cols = {t: [], position: [], position_demand: [], following_error: [], torque: []};
  const S = window.__scope = {redraws: 0, ticks: 0, renderMs: 0, samples: 0, frames: 0, nulls: 0, resets: 0,
                              holes: 0, server: null, base: null, dropped: 0, rate: 0,
                              lastT: null, paused: false};
  let windowS = 2, dt = 0.001, lastArrival = 0, zoomed = null, nextT = null;

  const bar = ST.el("div", {class: "toolbar"});
  const pause = ST.el("button", {id: "pause"}, "Pause");
  const win = ST.el("select", {id: "window"});
  for (const w of [0.5, 1, 2, 5, 10, 30, 60])
    win.append(ST.el("option", w === windowS ? {value: w, selected: ""} : {value: w}, `${w} s`));
  const csv = ST.el("button", {id: "csv"}, "CSV of the view");
  const unzoom = ST.el("button", {id: "unzoom", disabled: ""}, "Reset zoom");
  const stat = ST.el("span", {class: "stat", id: "scope-stats"}, "waiting for telemetry…");
  bar.append(pause, ST.el("label", {}, "window "), win, unzoom, csv, stat);
  const card = ST.el("section", {class: "card"}, ST.el("h2", {}, `Scope ${drive}`), bar);
  const p1 = ST.el("div", {id: "plot-pos"}), p2 = ST.el("div", {id: "plot-ferr"}),
        p3 = ST.el("div", {id: "plot-torque"});
  card.append(p1, p2, p3);
  main.append(card);

  const sync = uPlot.sync("scope");
  const common = (h) => ({height: h, extra: {cursor: {sync: {key: sync.key},
                          drag: {x: true, y: false, setScale: true}}}});
  const u1 = ST.plot(p1, "position [increments]", [
    {label: "position", stroke: ST.COLORS[0], width: 1.5, spanGaps: false},
    {label: "position demand", stroke: ST.COLORS[1], width: 1, dash: [4, 3], spanGaps: false}],
    common(240));
  const u2 = ST.plot(p2, "following error [increments]", [
    {label: "following error", stroke: ST.COLORS[2], width: 1.2, spanGaps: false}], common(170));
  const u3 = ST.plot(p3, "torque demand [‰ rated]", [
    {label: "torque demand", stroke: ST.COLORS[3], width: 1.2, spanGaps: false}], common(170));
  const plots = [u1, u2, u3];
  u1.hooks.draw = u1.hooks.draw || [];
  u1.hooks.draw.push(() => { S.redraws++; });
  for (const u of plots) {
    u.hooks.setSelect = [(uu) => {
      if (uu.select.width > 2) {
        zoomed = [uu.posToVal(uu.select.left, "x"), uu.posToVal(uu.select.left + uu.select.width, "x")];
        setPaused(true); unzoom.disabled = false; render(true);
      }
    }];
  }
  function lower(t, x) { let lo = 0, hi = t.length; while (lo < hi) { const m = (lo + hi) >> 1;
    if (t[m] < x) lo = m + 1; else hi = m; } return lo; }
  function trim() {
    const t = cols.t;
    if (!t.length) return;
    const cut = lower(t, t[t.length - 1] - KEEP_S);
    if (cut > 20000) for (const k in cols) cols[k].splice(0, cut);
  }
  function range() {
    if (zoomed) return zoomed;
    const t = cols.t;
    if (!t.length) return [0, windowS];
    let x1 = S.lastT;
    if (!S.paused) x1 = Math.min(S.lastT + (performance.now() - lastArrival) / 1000, S.lastT + 0.3);
    return [x1 - windowS, x1];
  }
  function render(force) {
    const start = performance.now();
    draw();
    S.renderMs += performance.now() - start;     // main-thread time of the redraws
  }
  function draw() {
    const [x0, x1] = range();
    const t = cols.t;
    const i0 = Math.max(0, lower(t, x0) - 1), i1 = Math.min(t.length, lower(t, x1) + 1);
    const sl = (a) => a.slice(i0, i1);
    const ts = sl(t);
    u1.batch(() => { u1.setData([ts, sl(cols.position), sl(cols.position_demand)], false);
                     u1.setScale("x", {min: x0, max: x1}); });
    u2.batch(() => { u2.setData([ts, sl(cols.following_error)], false);
                     u2.setScale("x", {min: x0, max: x1}); });
    u3.batch(() => { u3.setData([ts, sl(cols.torque)], false);
                     u3.setScale("x", {min: x0, max: x1}); });
  }
  let fpsT = performance.now(), fpsN = 0;
  function tick() {
    S.ticks++;
    if (!S.paused && cols.t.length) render();
    const now = performance.now();
    if (now - fpsT >= 1000) {
      S.rate = (S.redraws - fpsN) * 1000 / (now - fpsT); fpsT = now; fpsN = S.redraws;
      const m = S.server ? S.server.missing : {};
      stat.innerHTML = `<b>${S.rate.toFixed(0)}</b> redraws/s · samples <b>${S.samples}</b>` +
        ` · dropped <b>${S.dropped}</b> · missing no_tpdo <b>${m.no_tpdo || 0}</b>` +
        ` queue_full <b>${m.queue_full || 0}</b> · lost records <b>${S.server ? S.server.lost_records : 0}</b>` +
        ` · t <b>${S.lastT === null ? "—" : S.lastT.toFixed(3)}</b> s`;
    }
    requestAnimationFrame(tick);
  }
  function setPaused(p) { S.paused = p; pause.textContent = p ? "Run" : "Pause"; }
  pause.onclick = () => { setPaused(!S.paused); if (!S.paused) { zoomed = null; unzoom.disabled = true; } };
  unzoom.onclick = () => { zoomed = null; unzoom.disabled = true; render(true); };
  win.onchange = () => { windowS = Number(win.value); zoomed = null; render(true); };
  csv.onclick = () => {
    const [x0, x1] = range();
    location.href = `/api/drives/${encodeURIComponent(drive)}/scope.csv?t0=${x0}&t1=${x1}`;
  };
  ST.on("scope", (m) => {
    if (m.drive !== drive) return;
    const f = m.frame;
    if (f.reset) { for (const k in cols) cols[k].length = 0; S.resets++; nextT = null; }
    const n = f.t.length;
    let real = 0;
    for (let i = 0; i < n; i++) {
      if (f.position[i] === null) S.nulls++; else real++;
      for (const k in cols) cols[k].push(f[k][i]);
    }
    if (n && f.position[0] !== null && nextT !== null && Math.abs(f.t[0] - nextT) > dt / 2) S.holes++;
    if (n > 1 && f.position[1] !== null) dt = f.t[1] - f.t[0];
    if (n) S.lastT = f.t[n - 1];
    nextT = f.end;                       // where the next record starts (gaps included)
    S.samples += real; S.frames++;
    S.server = m.stats;
    if (S.base === null) S.base = m.stats.samples - real;
    S.dropped = (m.stats.samples - S.base) - S.samples;
    lastArrival = performance.now();
    trim();
  });
  ST.connect();
  requestAnimationFrame(tick);
})();
