// Drives: every drive alive on Zenoh (liveliness), its state, set and last event.
"use strict";
(() => {
  const main = document.getElementById("main");
  const card = ST.el("section", {class: "card"}, ST.el("h2", {}, "Drives"));
  const count = ST.el("p", {class: "dim", id: "drive-count"}, "waiting for drives…");
  const table = ST.el("table", {id: "drives"});
  table.innerHTML = "<thead><tr><th>drive</th><th>bus</th><th>node</th><th>plant</th>" +
    "<th>NMT</th><th>CiA 402</th><th>mode</th><th>set id</th><th>set CRC</th>" +
    "<th>verified</th><th>heartbeat</th><th>last event</th><th>user may</th><th></th></tr></thead>";
  const body = ST.el("tbody");
  table.append(body);
  card.append(count, table);
  main.append(card);
  const cls = (s) => s === "OPERATION ENABLED" || s === "OPERATIONAL" ? "ok" :
    (s === "FAULT" || s === "UNKNOWN" || s === "STOPPED" ? "bad" : "warn");
  ST.on("drives", (m) => {
    body.replaceChildren();
    for (const r of m.rows) {
      const ev = r.last_event;
      const d = encodeURIComponent(r.drive);
      const links = ST.el("td", {});
      links.innerHTML = `<a href="/scope/${d}">scope</a> · <a href="/tune/${d}">tune</a> · ` +
        `<a href="/ident/${d}">ident</a>`;
      const tr = ST.el("tr", {"data-drive": r.drive},
        ST.el("td", {}, ST.el("b", {}, r.drive)), ST.el("td", {}, r.bus),
        ST.el("td", {}, String(r.node)), ST.el("td", {}, r.plant || "…"),
        ST.el("td", {class: cls(r.nmt)}, r.nmt || "…"),
        ST.el("td", {class: cls(r.cia402)}, r.cia402 || "…"),
        ST.el("td", {}, ST.fmt(r.mode)),
        ST.el("td", {class: "set-id"}, r.set_id === null || r.set_id === undefined ? "?" : String(r.set_id)),
        ST.el("td", {}, r.set_crc || "?"),
        ST.el("td", {class: r.set_verified === false ? "bad" : ""},
              r.set_verified === null || r.set_verified === undefined ? "—" : (r.set_verified ? "yes" : "NO")),
        ST.el("td", {class: r.heartbeat === "ok" ? "ok" : "bad"},
              r.heartbeat + (r.heartbeat_ms ? ` (${r.heartbeat_ms} ms)` : "")),
        ST.el("td", {class: "dim"}, ev ? `${ev.kind}: ${ev.message}`.substring(0, 60) : "—"),
        ST.el("td", {}, r.may_tune === "tune" ? "tune" : (r.may_tune === "disabled" ?
              "watch (tuning off)" : (r.may_tune === "denied" ? "watch" : "…"))),
        links);
      body.append(tr);
    }
    count.textContent = `${m.rows.length} drive${m.rows.length === 1 ? "" : "s"} alive`;
  });
  ST.connect();
})();
