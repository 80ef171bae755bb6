// Tune one drive: method, constraints, model source; "predict" designs on the model and
// shows the predicted step response and margins before anything is written; "tune"
// starts a job (the user's own Zenoh session: the router's ACL decides) and follows it
// on jobs/<id>, then shows predicted vs measured and the verdict.
"use strict";
(() => {
  const main = document.getElementById("main");
  const drive = ST.drive;
  const enc = encodeURIComponent(drive);
  const num = (id, label, attrs) => ST.el("label", {}, label + " ",
    ST.el("input", Object.assign({id, type: "number", step: "any"}, attrs || {})));
  const method = ST.el("select", {id: "method"});
  for (const [v, t] of [["", "auto (drive's structure)"], ["lpp-pzc", "lpp-pzc"],
                        ["pid-pzc", "pid-pzc"], ["pfc-sac", "pfc-sac"]])
    method.append(ST.el("option", {value: v}, t));
  const model = ST.el("select", {id: "model"});
  for (const v of ["declared", "identify"]) model.append(ST.el("option", {value: v}, v));
  const store = ST.el("input", {id: "store", type: "checkbox", checked: ""});
  const bPredict = ST.el("button", {id: "predict"}, "Predict");
  const bTune = ST.el("button", {id: "tune", class: "primary", disabled: ""}, "Tune");
  const bBack = ST.el("button", {id: "rollback", class: "danger", disabled: "",
    title: "the service offers no rollback query: a job whose set fails verification " +
           "re-commits the previous set itself"}, "Roll back");
  const may = ST.el("span", {id: "may", class: "dim"}, "checking what you may do…");
  const form = ST.el("section", {class: "card"}, ST.el("h2", {}, `Tune ${drive}`),
    ST.el("div", {class: "toolbar"}, ST.el("label", {}, "method "), method,
          ST.el("label", {}, "model "), model, num("tau", "tau [s]", {placeholder: "auto"}),
          ST.el("label", {}, "store ", store)),
    ST.el("div", {class: "toolbar"}, ST.el("span", {class: "dim"}, "constraints:"),
          num("min_gm_db", "GM ≥ [dB]", {placeholder: "10"}),
          num("min_pm_deg", "PM ≥ [deg]", {placeholder: "40"}),
          num("max_ms", "Ms ≤", {placeholder: "1.7"}),
          num("min_delay_margin", "delay margin ≥ [samples]", {placeholder: "3"})),
    ST.el("div", {class: "toolbar"}, bPredict, bTune, bBack, may));
  const msg = ST.el("p", {id: "tune-msg", class: "dim"}, "");
  const predCard = ST.el("section", {class: "card", id: "prediction"},
                         ST.el("h2", {}, "Prediction (nothing written)"));
  const predInfo = ST.el("div", {class: "grid2"});
  const predPlot = ST.el("div", {id: "plot-predicted"});
  predCard.append(predInfo, predPlot);
  const jobCard = ST.el("section", {class: "card", id: "job"}, ST.el("h2", {}, "Job"));
  const bar = ST.el("div", {class: "progress"}, ST.el("div", {id: "job-bar"}));
  const jobLine = ST.el("p", {id: "job-line", class: "stat"}, "no job started here");
  const verdict = ST.el("p", {id: "verdict", class: "verdict"}, "");
  const measPlot = ST.el("div", {id: "plot-measured"});
  const checks = ST.el("table", {id: "checks"});
  jobCard.append(bar, jobLine, verdict, checks, measPlot);
  main.append(form, msg, predCard, jobCard);

  let caps = null, job = null, uPred = null, uMeas = null;
  function setCaps(c) {
    caps = c;
    const v = c[drive];
    bTune.disabled = v !== "tune";
    may.textContent = v === "tune" ? `you may tune ${drive}` :
      v === "disabled" ? "remote tuning is disabled on the service (--enable-remote-tuning)" :
      v === "denied" ? "your Zenoh user may watch only: the router refuses tune" :
      "checking what you may do…";
    may.className = v === "tune" ? "ok" : (v ? "warn" : "dim");
  }
  function request() {
    const r = {model: model.value, store: store.checked};
    if (method.value) r.method = method.value;
    const tau = document.getElementById("tau").value;
    if (tau !== "") r.tau = Number(tau);
    const c = {};
    for (const k of ["min_gm_db", "min_pm_deg", "max_ms", "min_delay_margin"]) {
      const v = document.getElementById(k).value;
      if (v !== "") c[k] = Number(v);
    }
    if (Object.keys(c).length) r.constraints = c;
    return r;
  }
  const kv = (pairs) => {
    const t = ST.el("table", {class: "kv"});
    for (const [k, v] of pairs) t.append(ST.el("tr", {}, ST.el("td", {}, k), ST.el("td", {}, v)));
    return t;
  };
  function showPrediction(p) {
    const m = p.margins || {}, pr = p.predicted || {};
    predInfo.replaceChildren(
      kv([["method", p.method], ["model", `${p.model} — ${p.model_source}`],
          [p.pole !== undefined ? "pole [rad/s]" : "tau [s]", ST.fmt(p.pole ?? p.tau)],
          ["rule", p.rule || "—"],
          ["overshoot [%]", ST.fmt(pr.overshoot_pct)], ["settling [s]", ST.fmt(pr.settling_time)],
          ["violations", (p.violations || []).join("; ") || "none"]]),
      kv([["gain margin [dB]", ST.fmt(m.gain_margin_db)], ["phase margin [deg]", ST.fmt(m.phase_margin_deg)],
          ["Ms", ST.fmt(m.ms)], ["delay margin [samples]", ST.fmt(m.delay_margin_samples)],
          ["bandwidth [Hz]", ST.fmt(m.bandwidth_hz)],
          ["set", Object.entries(p.params).map(([k, v]) => `${k}=${ST.fmt(v, 4)}`).join(" ")]]));
    const r = p.response;
    const series = [{label: "reference", stroke: ST.COLORS[1], dash: [4, 3]},
                    {label: "predicted (new set)", stroke: ST.COLORS[0], width: 1.5}];
    const data = [r.t, r.r, r.y];
    if (r.before) { series.push({label: "predicted (active set)", stroke: ST.COLORS[4]}); data.push(r.before); }
    if (uPred) uPred.destroy();
    predPlot.replaceChildren();
    uPred = ST.plot(predPlot, "predicted step response", series, {height: 260, data,
                    ylabel: "position [unit]"});
  }
  bPredict.onclick = async () => {
    msg.textContent = "designing on the model…"; msg.className = "dim";
    try { showPrediction(await ST.api(`/api/drives/${enc}/predict`, request()));
          msg.textContent = "prediction ready: nothing was written to the drive"; }
    catch (e) { msg.textContent = `predict: ${e.message}`; msg.className = "error"; }
  };
  bTune.onclick = async () => {
    msg.textContent = "starting the job…"; msg.className = "dim";
    verdict.textContent = ""; checks.replaceChildren();
    try {
      const started = await ST.api(`/api/drives/${enc}/tune`, request());
      job = started.job; showJob(started);
      msg.textContent = `job ${job} started`;
    } catch (e) { msg.textContent = `tune refused: ${e.message}`; msg.className = "error"; }
  };
  async function finished(rec) {
    const ok = rec.state === "accepted";
    verdict.textContent = `${rec.state.toUpperCase()}${rec.reason ? ": " + rec.reason : ""}`;
    verdict.className = "verdict " + (ok ? "ok" : "bad");
    const res = rec.result || {};
    checks.innerHTML = "<thead><tr><th>check</th><th>value</th><th>limit</th><th>pass</th></tr></thead>";
    for (const c of res.checks || [])
      checks.append(ST.el("tr", {}, ST.el("td", {}, c.name), ST.el("td", {}, ST.fmt(c.value)),
        ST.el("td", {}, ST.fmt(c.limit)), ST.el("td", {class: c.passed ? "ok" : "bad"}, c.passed ? "yes" : "NO")));
    try {
      const d = await ST.api(`/api/drives/${enc}/identification`);
      const a = d.moves && d.moves.after;
      if (a) {
        if (uMeas) uMeas.destroy();
        measPlot.replaceChildren();
        uMeas = ST.plot(measPlot, "verification move: predicted vs measured", [
          {label: "reference", stroke: ST.COLORS[1], dash: [4, 3]},
          {label: "measured", stroke: ST.COLORS[0], width: 1.5},
          {label: "predicted", stroke: ST.COLORS[2], dash: [2, 2]}],
          {height: 260, data: [a.t, a.r, a.y, a.predicted], ylabel: "position [unit]"});
      }
    } catch (e) { /* the ident query may be refused: the verdict stands */ }
  }
  function showJob(rec) {
    document.getElementById("job-bar").style.width = `${Math.round(100 * (rec.fraction || 0))}%`;
    jobLine.textContent = `job ${rec.job} · ${rec.state} · step ${rec.step || "—"} · ` +
      `${rec.message || ""} · ${ST.fmt(rec.wall_s)} s wall, ${ST.fmt(rec.sim_s)} s simulated`;
    if (["accepted", "rejected", "failed", "interrupted"].includes(rec.state)) finished(rec);
  }
  ST.on("snapshot", (m) => setCaps(m.caps));
  ST.on("caps", (m) => setCaps(m.caps));
  ST.on("job", (m) => { if (m.drive === drive && (job === null || m.job.job === job)) {
    if (job === null && m.job.state !== "started" && m.job.state !== "running") return;
    job = m.job.job; showJob(m.job); } });
  ST.connect();
  ST.api(`/api/drives/${enc}/probe`).then((d) => setCaps(Object.assign({}, caps, {[drive]: d.may})))
    .catch(() => {});
})();
