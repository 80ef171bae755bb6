// servotwin console: what every page shares (WebSocket, JSON API, formatting, plots).
"use strict";
const ST = {
  drive: document.body.dataset.drive || null,
  handlers: {},
  ws: null,
  on(type, fn) { (this.handlers[type] = this.handlers[type] || []).push(fn); },
  emit(msg) { for (const fn of this.handlers[msg.type] || []) fn(msg); },
  connect() {
    const url = (location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws";
    const ws = new WebSocket(url);
    this.ws = ws;
    const conn = document.getElementById("conn");
    ws.onopen = () => {
      conn.textContent = "live"; conn.classList.add("up");
      if (document.body.dataset.page === "scope") ws.send(JSON.stringify({scope: ST.drive}));
    };
    ws.onmessage = (ev) => { this.emit(JSON.parse(ev.data)); };
    ws.onclose = () => {
      conn.textContent = "reconnecting"; conn.classList.remove("up");
      setTimeout(() => this.connect(), 1000);
    };
  },
  async api(path, body) {
    const opt = body === undefined ? {} : {method: "POST", body: JSON.stringify(body),
                                           headers: {"Content-Type": "application/json"}};
    const r = await fetch(path, opt);
    let d;
    try { d = await r.json(); } catch (e) { d = {error: `HTTP ${r.status}`}; }
    if (!r.ok) { const e = new Error(d.error || `HTTP ${r.status}`); e.status = r.status;
                 e.body = d; throw e; }
    return d;
  },
  el(tag, attrs, ...kids) {
    const e = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs || {})) {
      if (k === "class") e.className = v; else if (k.startsWith("on")) e[k] = v;
      else e.setAttribute(k, v);
    }
    for (const k of kids) e.append(k instanceof Node ? k : document.createTextNode(k ?? ""));
    return e;
  },
  fmt(v, d = 3) { return v === null || v === undefined ? "—" :
                  (typeof v === "number" ? Number(v.toPrecision(d + 1)).toString() : String(v)); },
  time(t) { return t ? new Date(t * 1000).toISOString().substring(11, 23) : "—"; },
  // a uPlot with the console's dark axes
  plot(target, title, series, opts = {}) {
    const axis = {stroke: "#8a93a0", grid: {stroke: "#262c35", width: 1},
                  ticks: {stroke: "#2b313b"}};
    const o = Object.assign({
      title, width: target.clientWidth || 800, height: opts.height || 260,
      series: [{label: opts.xlabel || "t [s]"}].concat(series),
      axes: [Object.assign({}, axis, {label: opts.xlabel || ""}),
             Object.assign({}, axis, {label: opts.ylabel || ""})],
      scales: opts.scales || {x: {time: false}},
      cursor: {drag: {x: true, y: false}},
    }, opts.extra || {});
    if (opts.axes) o.axes = opts.axes.map((a) => Object.assign({}, axis, a));
    const data = [[]].concat(series.map(() => []));
    const u = new uPlot(o, opts.data || data, target);
    new ResizeObserver(() => u.setSize({width: target.clientWidth, height: o.height}))
      .observe(target);
    return u;
  },
  COLORS: ["#4aa3ff", "#e0b341", "#e5534b", "#43c46b", "#b07cff", "#5fd4d4"],
};
window.ST = ST;
