// @ts-check
// Alarms: the list of active faults from the faults topic (first and last time, count, who
// acknowledged it and when), Acknowledge per alarm and Acknowledge all, and a banner for the
// most severe alarm not acknowledged yet (the newest of those). Rows are kept and updated in place, keyed by the
// fault's id, so a button never moves under the pointer while state frames stream.

import { call } from "./rest.js";
import { clockTime as clock } from "./clock.js";
import { live, unacknowledged } from "./live.js";

/** @typedef {import("./live.js").Fault} Fault */

/** @type {(what: string, fn: () => Promise<unknown>) => void} */
let act = () => {};

/** @param {(what: string, fn: () => Promise<unknown>) => void} runner how a click runs */
export function setupAlarms(runner) {
  act = runner;
  const all = /** @type {HTMLButtonElement} */ (document.getElementById("ack-all"));
  all.addEventListener("click", () => act("acknowledge all", () => call("POST", "/faults/ack")));
  const newest = /** @type {HTMLButtonElement} */ (document.getElementById("alarm-ack"));
  newest.addEventListener("click", () => {
    const id = newest.dataset.faultId;
    if (id) act("acknowledge", () => call("POST", `/faults/${id}/ack`));
  });
}

/** @param {Fault} f */
function row(f) {
  const tr = document.createElement("tr");
  tr.dataset.id = String(f.id);
  tr.innerHTML = "<td class=code></td><td class=message></td><td class=first></td>" +
    "<td class=last></td><td class=count></td><td class=ack></td>" +
    "<td><button type=button class=ack-one aria-label=\"Ack: acknowledge this alarm\">Ack</button></td>";
  // a long code may break after each underscore (<wbr>: its text stays the code), so the
  // table keeps its Ack buttons inside the panel at 1366x768
  const parts = f.code.split("_");
  /** @type {HTMLElement} */ (tr.querySelector(".code")).replaceChildren(...parts.flatMap(
    (part, i) => (i < parts.length - 1 ? [`${part}_`, document.createElement("wbr")] : [part])));
  const button = /** @type {HTMLButtonElement} */ (tr.querySelector("button"));
  button.addEventListener("click", () => act("acknowledge", () =>
    call("POST", `/faults/${f.id}/ack`)));
  return tr;
}

/** @param {HTMLElement} tr @param {string} cls @param {string} text */
function put(tr, cls, text) {
  const cell = /** @type {HTMLElement} */ (tr.querySelector(`.${cls}`));
  if (cell.textContent !== text) cell.textContent = text;
}

/** The faults topic's list: rows added, updated in place, removed (in the order raised). */
export function showAlarms() {
  const body = /** @type {HTMLElement} */ (document.querySelector("#faults tbody"));
  const keep = new Set(live.faults.map((f) => String(f.id)));
  for (const tr of [...body.querySelectorAll("tr[data-id]")]) {
    if (!keep.has(/** @type {HTMLElement} */ (tr).dataset.id || "")) tr.remove();
  }
  for (const f of [...live.faults].sort((a, b) => a.id - b.id)) {
    let tr = /** @type {HTMLElement | null} */ (body.querySelector(`tr[data-id="${f.id}"]`));
    if (tr === null) {
      tr = row(f);
      body.appendChild(tr);
    }
    tr.dataset.code = f.code;
    tr.className = `severity-${f.severity}${f.acknowledged ? " acknowledged" : ""}`;
    tr.title = `${f.severity}, from ${f.source}; clears when ${f.clears_when}`;
    put(tr, "message", f.message + (f.condition_active ? "" : " (cleared)"));
    put(tr, "first", clock(f.first_time));
    put(tr, "last", clock(f.last_time));
    put(tr, "count", String(f.count));
    put(tr, "ack", f.acknowledged ? `${f.acknowledged_by || "?"} ${f.acknowledged_time
      ? clock(f.acknowledged_time) : ""}`.trim() : "-");
    /** @type {HTMLButtonElement} */ (tr.querySelector("button")).hidden = f.acknowledged;
  }
  /** @type {HTMLElement} */ (document.getElementById("faults-none")).hidden =
    live.faults.length > 0;
  const newest = unacknowledged()[0];
  const banner = /** @type {HTMLElement} */ (document.getElementById("alarm-banner"));
  banner.hidden = newest === undefined;
  if (newest !== undefined) {
    banner.dataset.code = newest.code;
    /** @type {HTMLElement} */ (document.getElementById("alarm-text")).textContent =
      `${newest.code}: ${newest.message} (since ${clock(newest.first_time)}` +
      `${newest.count > 1 ? `, ${newest.count} times` : ""})` +
      `${unacknowledged().length > 1 ? `, and ${unacknowledged().length - 1} more` : ""}`;
    /** @type {HTMLElement} */ (document.getElementById("alarm-ack")).dataset.faultId =
      String(newest.id);
  }
}
