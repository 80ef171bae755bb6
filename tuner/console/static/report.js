// The demo's HTML report: every figure of the report drawn again with uPlot from the
// data of the figure saved as PNG (FIGURES, inlined by tuner/console/html_report.py).
"use strict";
const DARK = {"#000000": "#d7dce3", "#808080": "#8a93a0", "#7f7f7f": "#8a93a0"};
const axis = {stroke: "#8a93a0", grid: {stroke: "#262c35", width: 1},
              ticks: {stroke: "#2b313b"}};
function monotone(x) {
  for (let i = 1; i < x.length; i++)
    if (x[i] !== null && x[i - 1] !== null && x[i] < x[i - 1]) return false;
  return true;
}
// uPlot plots y over one ascending x column (uPlot.join): a curve that is not a
// function of x (a locus, a circle, a pole map) is drawn as its points, split into
// tables without a repeated x, so that a conjugate pair stays two points
function tablesOf(s) {
  if (s.line && monotone(s.x)) return [[s.x, s.y]];
  const out = [];
  for (let i = 0; i < s.x.length; i++) {
    if (s.x[i] === null) continue;
    let t = out.find((t) => !t.seen.has(s.x[i]));
    if (!t) { t = {seen: new Set(), pts: []}; out.push(t); }
    t.seen.add(s.x[i]); t.pts.push([s.x[i], s.y[i]]);
  }
  return out.map((t) => { t.pts.sort((a, b) => a[0] - b[0]);
                          return [t.pts.map((p) => p[0]), t.pts.map((p) => p[1])]; });
}
function drawAxes(el, a, width) {
  const tables = [], series = [{label: a.xlabel || "x"}], legend = [];
  for (const s of a.series) {
    const color = DARK[s.color] || s.color;
    const ts = tablesOf(s);
    const path = ts.length === 1 && s.line && monotone(s.x);
    for (const t of ts) {
      tables.push(t);
      series.push({label: s.label || " ", stroke: color, width: 1.4,
                   dash: s.dash ? [5, 4] : undefined, spanGaps: false,
                   paths: path ? undefined : () => null,
                   points: {show: !path, size: 6, stroke: color, fill: color}});
    }
    if (s.label && !legend.some((l) => l[0] === s.label)) legend.push([s.label, color, s.dash]);
  }
  const data = uPlot.join(tables);
  const ok = (l) => l && l[0] !== null && l[1] !== null && l[0] < l[1];
  const scales = {x: {time: false, distr: a.xlog ? 3 : 1}, y: {distr: a.ylog ? 3 : 1}};
  if (ok(a.xlim)) scales.x.range = a.xlim;
  if (ok(a.ylim)) scales.y.range = a.ylim;
  const w = a.equal ? Math.min(width, 560) : width;
  new uPlot({title: a.title, width: w, height: a.equal ? Math.round(w * 0.85) : 300,
             series, scales, legend: {show: false},
             axes: [Object.assign({}, axis, {label: a.xlabel}),
                    Object.assign({}, axis, {label: a.ylabel})],
             cursor: {drag: {x: true, y: false}}}, data, el);
  const lg = document.createElement("div");
  lg.className = "legend";
  for (const [label, color, dash] of legend) {
    const i = document.createElement("span");
    i.innerHTML = `<i style="border-top:2px ${dash ? "dashed" : "solid"} ${color}"></i>`;
    i.append(label);
    lg.append(i);
  }
  el.append(lg);
}
for (const f of FIGURES) {
  const sec = document.createElement("section");
  const h = document.createElement("h2");
  h.textContent = f.title || f.png;
  const a = document.createElement("a");
  a.href = f.png; a.textContent = f.png + " (PNG)";
  h.append(a); sec.append(h);
  document.getElementById("main").append(sec);
  const single = f.axes.length === 1;
  for (const ax of f.axes) {
    const d = document.createElement("div");
    if (!single) d.className = "axes";
    sec.append(d);
    drawAxes(d, ax, single ? Math.min(sec.clientWidth - 24, 1100)
                           : Math.max(420, sec.clientWidth / 2 - 24));
  }
}
