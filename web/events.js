// @ts-check
// The event log: the newest first, at most MAX_EVENTS kept, filtered by kind; a run of
// lifecycle changes folds into one line (the latest, with how many it stands for). During a
// replay a second list shows the record's events up to the replayed time; the live list
// keeps filling behind it.

import { clockTime } from "./clock.js";

/** @typedef {import("./api").components["schemas"]["RecordRow"]} RecordRow */

export const MAX_EVENTS = 200;
let newest = 0; // the newest row's id on show: the record's history and the topic overlap
let replayShown = -1; // how many of the replay's events are on show

/** @param {string} id */
const list = (id) => /** @type {HTMLElement} */ (document.getElementById(id));
/** @param {RecordRow} row */
const kindOf = (row) => String(row.kind ?? "");
const chosen = () =>
  /** @type {HTMLSelectElement} */ (document.getElementById("events-filter")).value;

/** Show the filter's choice: only that kind's lines stay visible. */
function applyFilter() {
  for (const item of document.querySelectorAll("#events li, #events-replay li")) {
    const li = /** @type {HTMLElement} */ (item);
    li.hidden = chosen() !== "all" && li.dataset.kind !== chosen();
  }
}

export function setupEvents() {
  list("events-filter").addEventListener("change", applyFilter);
}

/** Rows (oldest first) added at the top of `into`, folding lifecycle runs.
 * @param {HTMLElement} into @param {RecordRow[]} rows */
function prepend(into, rows) {
  for (const row of rows) {
    const kind = kindOf(row);
    const text = `${clockTime(row.t)} ${kind} (${row.source}): ` +
      `${row.message}`;
    const top = /** @type {HTMLElement | null} */ (into.firstElementChild);
    if (kind === "lifecycle" && top !== null && top.dataset.kind === "lifecycle") {
      const folded = Number(top.dataset.folded || "1") + 1;
      top.dataset.folded = String(folded);
      top.textContent = `${text} (${folded} changes)`;
      continue;
    }
    const item = document.createElement("li");
    item.dataset.kind = kind;
    item.textContent = text;
    item.hidden = chosen() !== "all" && kind !== chosen();
    into.prepend(item);
  }
  while (into.children.length > MAX_EVENTS) /** @type {Element} */ (into.lastChild).remove();
}

/** New record rows (oldest first), added at the top; rows on show already are skipped.
 * @param {RecordRow[]} rows */
export function showEvents(rows) {
  const fresh = rows.filter((row) => row.id > newest);
  if (fresh.length) newest = fresh[fresh.length - 1].id;
  prepend(list("events"), fresh);
}

/** The replay's events up to its cursor (`rows`: the replay's events up to the replayed
 * time, oldest first), in place of the live list; redrawn only when their number changes.
 * @param {RecordRow[]} rows */
export function replayEvents(rows) {
  list("events").hidden = true;
  const into = list("events-replay");
  into.hidden = false;
  into.dataset.shown = String(rows.length);
  if (rows.length === replayShown) return;
  replayShown = rows.length;
  into.replaceChildren();
  prepend(into, rows.slice(-MAX_EVENTS));
}

/** Live again: the live list, as it filled meanwhile. */
export function endReplayEvents() {
  replayShown = -1;
  list("events-replay").replaceChildren();
  list("events-replay").hidden = true;
  list("events").hidden = false;
}
