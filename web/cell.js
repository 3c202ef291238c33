// @ts-check
// The pick-and-place cell's panel: mode, phase and piece, Start / Pause / Resume / Step /
// Stop, the cell's prompt with its answers, metrics, racks, the MES jobs' queue (with a
// notice when one completes) and the latest pieces.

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
  byId("cell-mode").textContent = c.run_state;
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
  refreshSoon();
}

const REFRESH_MS = 1000; // the pieces and jobs are read at most once a second
let refreshAt = 0;
/** @type {ReturnType<typeof setTimeout> | null} */
let refreshTimer = null;

/** Read the pieces and the jobs again, at most once a REFRESH_MS (the cell's state comes
 * at every phase, and each read is a handful of requests). */
function refreshSoon() {
  if (refreshTimer !== null) return;
  const wait = Math.max(0, refreshAt + REFRESH_MS - Date.now());
  refreshTimer = setTimeout(() => {
    refreshTimer = null;
    refreshAt = Date.now();
    refreshPieces();
  }, wait);
}

/** Job ids seen incomplete: their completion is announced once. */
const open = new Set();

/** A job's place in the queue: pending (nothing of it seen yet), running, done, or
 * cancelled.
 * @param {Job} job */
function jobState(job) {
  if (job.complete) return "done";
  if (job.cancelled !== null) return `cancelled by ${job.cancelled_by}`;
  return job.done > 0 || job.pieces.some((p) => p.status === "in_cell") ? "running"
    : "pending";
}

/** The MES jobs, newest six: state, pieces done, what the cell does at the end; a notice
 * when one completes while the page watches. */
async function refreshJobs() {
  /** @type {string[]} */
  const ids = await call("GET", "/cell/jobs").catch(() => []);
  /** @type {(Job | null)[]} */
  const latest = await Promise.all(ids.slice(-6).reverse().map((id) =>
    call("GET", `/cell/jobs/${encodeURIComponent(id)}`).catch(() => null)));
  const jobs = /** @type {Job[]} */ (latest.filter((job) => job !== null));
  const body = /** @type {HTMLElement} */ (document.querySelector("#jobs tbody"));
  body.innerHTML = "";
  for (const job of jobs) {
    const state = jobState(job);
    const row = document.createElement("tr");
    row.dataset.job = job.id;
    row.className = state;
    const total = job.count ?? job.pieces.length;
    for (const text of [job.id, state, `${job.done}/${total}`, job.at_end.replace("_", " ")]) {
      const cell = document.createElement("td");
      cell.textContent = text;
      row.appendChild(cell);
    }
    body.appendChild(row);
    if (!job.complete) open.add(job.id);
    if (job.complete && open.delete(job.id)) announce(job);
  }
  byId("jobs-none").hidden = jobs.length > 0;
}

/** @param {Job} job */
function announce(job) {
  /** @type {Record<string, number>} */
  const by = {};
  for (const p of job.pieces) by[p.status] = (by[p.status] || 0) + 1;
  byId("job-notice-text").textContent = `Job ${job.id} is complete: ${job.done} pieces (` +
    Object.entries(by).sort().map(([k, n]) => `${n} ${k}`).join(", ") + ")" +
    (job.at_end === "stop" ? "; the cell stops." : "; the cell runs on.");
  byId("job-notice").hidden = false;
}

/** Where a piece was put down, from the record's structured fields.
 * @param {PieceRecord} p */
function placedAt(p) {
  if (p.destination_kind === "rack") return `${p.rack}:${p.slot}`;
  if (p.destination_kind === "reject_chute") return "reject chute";
  return p.destination_kind || "-";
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
    row.title = [p.flag_list.join(", "), p.reason].filter(Boolean).join("; ");
    for (const text of [String(p.id), p.status, p.sorted_as || "-", placedAt(p),
      p.thickness === null ? "-" : (1000 * p.thickness).toFixed(1), fixed(p.peak_force, 1)]) {
      const cell = document.createElement("td");
      cell.textContent = text;
      row.appendChild(cell);
    }
    body.appendChild(row);
  }
}

export function setupCell() {
  byId("job-notice-close").addEventListener("click", () => { byId("job-notice").hidden = true; });
  for (const name of ["start", "pause", "resume", "step", "stop"]) {
    byId(`cell-${name}`).addEventListener("click", () => act(`cell ${name}`, () =>
      call("POST", `/cell/${name}`)));
  }
}
