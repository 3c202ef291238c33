// @ts-check
// The event log: the newest first, at most MAX_EVENTS kept, filtered by kind; a run of
// lifecycle changes folds into one line (the latest, with how many it stands for).

/** @typedef {import("./api").components["schemas"]["RecordRow"]} RecordRow */

export const MAX_EVENTS = 200;
let newest = 0; // the newest row's id on show: the record's history and the topic overlap

/** @param {RecordRow} row */
const kindOf = (row) => String(row.kind ?? "");

/** Show the filter's choice: only that kind's lines stay visible. */
function applyFilter() {
  const chosen = /** @type {HTMLSelectElement} */ (document.getElementById("events-filter")).value;
  for (const item of document.querySelectorAll("#events li")) {
    const li = /** @type {HTMLElement} */ (item);
    li.hidden = chosen !== "all" && li.dataset.kind !== chosen;
  }
}

export function setupEvents() {
  /** @type {HTMLElement} */ (document.getElementById("events-filter"))
    .addEventListener("change", applyFilter);
}

/** New record rows (oldest first), added at the top; rows on show already are skipped.
 * @param {RecordRow[]} rows */
export function showEvents(rows) {
  const list = /** @type {HTMLElement} */ (document.getElementById("events"));
  const chosen = /** @type {HTMLSelectElement} */ (document.getElementById("events-filter")).value;
  for (const row of rows) {
    if (row.id <= newest) continue;
    newest = row.id;
    const kind = kindOf(row);
    const text = `${new Date(row.t * 1000).toLocaleTimeString()} ${kind} (${row.source}): ` +
      `${row.message}`;
    const top = /** @type {HTMLElement | null} */ (list.firstElementChild);
    if (kind === "lifecycle" && top !== null && top.dataset.kind === "lifecycle") {
      const folded = Number(top.dataset.folded || "1") + 1;
      top.dataset.folded = String(folded);
      top.textContent = `${text} (${folded} changes)`;
      continue;
    }
    const item = document.createElement("li");
    item.dataset.kind = kind;
    item.textContent = text;
    item.hidden = chosen !== "all" && kind !== chosen;
    list.prepend(item);
  }
  while (list.children.length > MAX_EVENTS) /** @type {Element} */ (list.lastChild).remove();
}
