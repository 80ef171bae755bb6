// Events: EMCY, boot-ups, heartbeat loss, commits, rollbacks, stores, job ends.
"use strict";
(() => {
  const main = document.getElementById("main");
  const card = ST.el("section", {class: "card"}, ST.el("h2", {}, "Events"));
  const filter = ST.el("select", {id: "kind"});
  for (const k of ["all", "emcy", "bootup", "heartbeat_lost", "heartbeat_back", "commit",
                   "rollback", "store", "job", "fault", "unverified", "nmt"])
    filter.append(ST.el("option", {value: k}, k));
  const table = ST.el("table", {id: "events"});
  table.innerHTML = "<thead><tr><th>time (UTC)</th><th>drive</th><th>kind</th>" +
    "<th>outcome</th><th>message</th></tr></thead>";
  const body = ST.el("tbody");
  table.append(body);
  card.append(ST.el("div", {class: "toolbar"}, ST.el("label", {}, "kind "), filter), table);
  main.append(card);
  const rows = [];
  const cls = {emcy: "bad", fault: "bad", heartbeat_lost: "bad", rollback: "warn",
               unverified: "bad", commit: "ok", store: "ok", bootup: "warn"};
  function draw() {
    body.replaceChildren();
    const k = filter.value;
    for (const e of rows.slice().reverse()) {
      if (k !== "all" && e.kind !== k) continue;
      const oc = e.outcome ? ST.el("span", {class: "pill " + (e.outcome === "accepted" ? "ok" : "bad")},
                                   e.outcome) : "";
      body.append(ST.el("tr", {}, ST.el("td", {}, ST.time(e.time)), ST.el("td", {}, e.drive),
        ST.el("td", {class: cls[e.kind] || ""}, e.kind), ST.el("td", {}, oc),
        ST.el("td", {class: "dim"}, e.message)));
    }
  }
  filter.onchange = draw;
  ST.on("snapshot", (m) => { rows.length = 0; rows.push(...m.events); draw(); });
  ST.on("event", (m) => { rows.push(m.event); if (rows.length > 500) rows.shift(); draw(); });
  ST.connect();
})();
