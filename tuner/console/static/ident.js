// Identification of one drive: the last identification's FRF (magnitude, phase,
// coherence) with the fitted model on the same lines, and the sampled model's
// pole-zero map (the service's read-only ident query).
"use strict";
(() => {
  const main = document.getElementById("main");
  const drive = ST.drive;
  const card = ST.el("section", {class: "card"}, ST.el("h2", {}, `Identification ${drive}`));
  const info = ST.el("p", {id: "ident-info", class: "dim"}, "asking the service…");
  const grid = ST.el("div", {class: "grid2"});
  const bode = ST.el("div", {}), pz = ST.el("div", {id: "plot-pz"});
  const mag = ST.el("div", {id: "plot-mag"}), ph = ST.el("div", {id: "plot-phase"}),
        coh = ST.el("div", {id: "plot-coh"});
  bode.append(mag, ph, coh);
  grid.append(bode, pz);
  card.append(info, grid);
  main.append(card);
  const logx = {x: {time: false, distr: 3}};
  async function load() {
    let d;
    try { d = await ST.api(`/api/drives/${encodeURIComponent(drive)}/identification`); }
    catch (e) { info.textContent = `identification: ${e.message}`; info.className = "error"; return; }
    const id = d.identification;
    if (!id) {
      info.textContent = "no identification of this drive in this service run: tune it with " +
        "model 'identify' (Tune page) and the FRF shows here";
      return;
    }
    const res = (id.resonances_hz || []).map((f) => ST.fmt(f)).join(", ") || "none";
    const anti = (id.antiresonances_hz || []).map((f) => ST.fmt(f)).join(", ") || "none";
    info.textContent = `job ${id.job} · ${id.method} (${id.n_averages} averages) · model ` +
      `${id.model ? id.model.name : "?"} · fit error ${ST.fmt(id.fit_error)} · resonances ` +
      `${res} Hz · anti-resonances ${anti} Hz · max pole radius ${ST.fmt(id.pole_zero.max_pole_radius)}`;
    info.className = "";
    const f = id.frf;
    const opts = (ylabel, h) => ({height: h, scales: logx, xlabel: "f [Hz]", ylabel,
      axes: [{label: "f [Hz]"}, {label: ylabel}]});
    ST.plot(mag, "magnitude [dB]", [
      {label: "measured", stroke: ST.COLORS[0], width: 1.5},
      {label: "fitted model", stroke: ST.COLORS[2], dash: [4, 3]}],
      Object.assign(opts("dB", 220), {data: [f.f_hz, f.mag_db, f.model_mag_db || f.mag_db.map(() => null)]}));
    ST.plot(ph, "phase [deg]", [
      {label: "measured", stroke: ST.COLORS[0], width: 1.5},
      {label: "fitted model", stroke: ST.COLORS[2], dash: [4, 3]}],
      Object.assign(opts("deg", 200), {data: [f.f_hz, f.phase_deg, f.model_phase_deg || f.phase_deg.map(() => null)]}));
    ST.plot(coh, "coherence", [{label: "coherence", stroke: ST.COLORS[3], width: 1.2}],
      Object.assign(opts("γ²", 150), {data: [f.f_hz, f.coherence]}));
    // pole-zero map in the z plane: the unit circle, poles (filled) and zeros (hollow).
    // uPlot plots y over one ascending x column: each half plane is its own series, so
    // that a conjugate pair (same x) is two points, not one.
    const circle = [];
    for (let i = 0; i <= 360; i += 2) circle.push([Math.cos(i * Math.PI / 180), Math.sin(i * Math.PI / 180)]);
    const groups = [circle.filter((p) => p[1] >= 0), circle.filter((p) => p[1] <= 0),
      id.pole_zero.poles.filter((p) => p[1] >= 0), id.pole_zero.poles.filter((p) => p[1] < 0),
      id.pole_zero.zeros.filter((p) => p[1] >= 0), id.pole_zero.zeros.filter((p) => p[1] < 0)];
    const xs = [...new Set(groups.flat().map((p) => p[0]))].sort((a, b) => a - b);
    const at = new Map(xs.map((x, i) => [x, i]));
    const cols = groups.map((g) => { const y = xs.map(() => null);
      for (const [x, v] of g) y[at.get(x)] = v; return y; });
    const dot = (color, fill) => ({stroke: color, paths: () => null,
      points: {show: true, size: 9, width: 2, fill}});
    ST.plot(pz, "pole-zero map (z plane)", [
      {label: "unit circle", stroke: "#6b7585", spanGaps: true, points: {show: false}},
      {label: "", stroke: "#6b7585", spanGaps: true, points: {show: false}},
      Object.assign({label: "poles"}, dot(ST.COLORS[2], ST.COLORS[2])),
      Object.assign({label: ""}, dot(ST.COLORS[2], ST.COLORS[2])),
      Object.assign({label: "zeros"}, dot(ST.COLORS[0], "#1c2027")),
      Object.assign({label: ""}, dot(ST.COLORS[0], "#1c2027"))], {
      height: 440, xlabel: "Re z", ylabel: "Im z", data: [xs, ...cols],
      scales: {x: {time: false, range: [-1.15, 1.15]}, y: {range: [-1.15, 1.15]}},
      extra: {cursor: {drag: {x: false, y: false}}, legend: {show: false}}});
    pz.append(ST.el("p", {class: "dim"}, `${id.pole_zero.poles.length} poles (filled, red), ` +
      `${id.pole_zero.zeros.length} zeros (hollow, blue) of the sampled fitted model; the unit circle`));
  }
  ST.connect();
  load();
})();
