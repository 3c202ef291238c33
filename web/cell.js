// @ts-check
// The pick-and-place cell's panel: mode, phase and piece, Start / Pause / Resume / Step /
// Stop, the cell's prompt with its answers, metrics, racks, MES jobs and the latest pieces.

import { act } from "./act.js";
import { call } from "./rest.js";

/** @typedef {import("./api").components["schemas"]} Schemas */
/** @typedef {Schemas["CellState"]} CellState */
/** @typedef {Schemas["PieceRecord"]} PieceRecord */
/** @typedef {Schemas["Job"]} Job */

const byId = (id) => /** @type {HTMLElement} */ (document.getElementById(id));
/** @param {number | null | undefined} v @param {number} digits */
const fixed = (v, digits) => (v === null || v === undefined ? "-" : v.toFixed(digits));

/** @param {CellState} c */
export function showCell(c) {
  byId("cell-mode").textContent = c.mode;
  byId("cell-phase").textContent = c.phase;
  byId("cell-piece").textContent = c.piece ? `${c.piece.id} (${c.piece.sorted_as || "?"})`
    : "-";
  const m = c.metrics;
  for (const k of ["placed", "scrapped", "failed"]) byId(`cell-${k}`).textContent =
    String(m.counts[k]);
  byId("cell-cycle").textContent = `${fixed(m.cycle_time_median_s, 2)} s`;
  byId("cell-ppm").textContent = fixed(m.picks_per_minute, 1);
  byId("cell-first").textContent = m.first_try_rate === null ? "-"
    : `${(100 * m.first_try_rate).toFixed(0)} %`;
  byId("cell-racks").textContent = c.racks.map((r) => `${r.rack}:${r.slot} ${r.pieces}/` +
    `${r.capacity}`).join(", ");
  byId("cell-message").textContent = c.message;
  const prompt = byId("cell-prompt");
  prompt.hidden = !c.prompt;
  if (c.prompt && prompt.dataset.code !== `${c.prompt.code}:${c.prompt.piece_id}`) {
    prompt.dataset.code = `${c.prompt.code}:${c.prompt.piece_id}`;
    byId("cell-prompt-text").textContent = `${c.prompt.code}: ${c.prompt.message}`;
    const actions = byId("cell-actions");
    actions.innerHTML = "";
    for (const action of c.prompt.actions) {
      const button = document.createElement("button");
      button.id = `cell-action-${action}`;
      button.textContent = action;
      button.addEventListener("click", () => act(`cell ${action}`, () =>
        call("POST", "/cell/resolve", { action })));
      actions.appendChild(button);
    }
  }
  if (!c.prompt) prompt.dataset.code = "";
  refreshPieces();
}

async function refreshJobs() {
  /** @type {string[]} */
  const ids = await call("GET", "/cell/jobs").catch(() => []);
  /** @type {(Job | null)[]} */
  const latest = await Promise.all(ids.slice(-3).map((id) =>
    call("GET", `/cell/jobs/${encodeURIComponent(id)}`).catch(() => null)));
  byId("cell-jobs").textContent = latest.filter((job) => job !== null).map((job) =>
    `${job.id} ${job.done}/${job.pieces.length}${job.complete ? " complete" : ""}`)
    .join(", ") || "none";
}

async function refreshPieces() {
  refreshJobs();
  /** @type {PieceRecord[]} */
  const pieces = await call("GET", "/cell/parts?limit=8").catch(() => []);
  const body = /** @type {HTMLElement} */ (document.querySelector("#pieces tbody"));
  body.innerHTML = "";
  for (const p of pieces) {
    const row = document.createElement("tr");
    row.className = p.status;
    row.title = [p.flags, p.reason].filter(Boolean).join("; ");
    for (const text of [String(p.id), p.status, p.sorted_as || "-", p.destination || "-",
      p.thickness === null ? "-" : (1000 * p.thickness).toFixed(1), fixed(p.peak_force, 1)]) {
      const cell = document.createElement("td");
      cell.textContent = text;
      row.appendChild(cell);
    }
    body.appendChild(row);
  }
}

export function setupCell() {
  for (const name of ["start", "pause", "resume", "step", "stop"]) {
    byId(`cell-${name}`).addEventListener("click", () => act(`cell ${name}`, () =>
      call("POST", `/cell/${name}`)));
  }
}
