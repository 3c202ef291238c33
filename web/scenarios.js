// @ts-check
// The Scenarios panel: choose a scenario file of the server's (or edit its text), run it in
// virtual time on the server's worker (never on the live arm), watch its progress, compare
// the runs side by side (their figures, and each one's cell settings against the live
// cell's), see a run's report (its figures, where a cycle's time goes, pieces over time)
// or download it as one page, and apply a run's settings to the live cell (with control,
// the cell stopped; the server records who and when).

import { act } from "./act.js";
import { API, call, session } from "./rest.js";
import { live, onChange } from "./live.js";

/** @typedef {import("./api").components["schemas"]} Schemas */
/** @typedef {Schemas["ScenarioFile"]} ScenarioFile */
/** @typedef {Schemas["ScenarioRun"]} ScenarioRun */
/** @typedef {Schemas["CellSettings"]} CellSettings */

const ACTIVE_MS = 1000; // the runs are read this often while one is queued or running
const IDLE_MS = 10000; // ... and this often otherwise (another operator's runs)

/** @param {string} id */
const byId = (id) => /** @type {any} */ (document.getElementById(id));
/** @param {number | null | undefined} v @param {number} digits */
const fixed = (v, digits) => (v === null || v === undefined ? "-" : v.toFixed(digits));

/** @type {ScenarioFile[]} */
let files = [];
/** @type {ScenarioRun[]} */
let runs = [];
/** @type {CellSettings | null} the live cell's settings */
let cellSettings = null;
/** @type {number | null} the run whose report is on show */
let shownRun = null;
/** @type {any} */
let chart = null;
/** @type {ReturnType<typeof setTimeout> | null} */
let timer = null;

/** The settings of `cell` that differ from the live cell's, as "speed 0.8".
 * @param {Record<string, unknown>} cell */
function differences(cell) {
  if (cellSettings === null) return "-";
  const current = /** @type {Record<string, unknown>} */ (cellSettings);
  const differ = Object.keys(cell).filter((k) => cell[k] !== current[k]);
  return differ.length ? differ.map((k) => `${k} ${cell[k]}`).join(", ") : "the live cell's";
}

/** @param {ScenarioRun} run */
function stateText(run) {
  if (run.state === "running") return `running ${run.done}/${run.pieces}`;
  if (run.state === "done") return run.message === "done" ? "done" : `done: ${run.message}`;
  return run.message ? `${run.state}: ${run.message}` : run.state;
}

function showRuns() {
  const body = byId("scenario-runs").tBodies[0];
  body.innerHTML = "";
  for (const run of runs) {
    const s = /** @type {Record<string, any> | null} */ (run.summary);
    const row = body.insertRow();
    row.dataset.run = String(run.id);
    row.dataset.state = run.state;
    const failed = s ? (s.counts.failed || 0) : null;
    const faults = s ? Object.entries(s.faults).map(([k, v]) => `${k} ${v}`).join(", ") : "";
    const cells = [String(run.id), run.scenario + (run.edited ? " (edited)" : ""), run.by,
      stateText(run), s ? String(s.pieces_done) : String(run.done),
      s ? fixed(s.picks_per_minute, 2) : "-", s ? fixed(s.cycle_s.p50, 2) : "-",
      failed === null ? "-" : String(failed), s ? faults || "none" : "-",
      differences(run.cell), s ? fixed(s.x_real_time, 2) : "-"];
    for (const text of cells) row.insertCell().textContent = text;
    const actions = row.insertCell();
    if (run.state === "done") {
      const open = document.createElement("button");
      open.type = "button";
      open.textContent = "Report";
      open.id = `scenario-open-${run.id}`;
      open.addEventListener("click", () => act(`scenario run ${run.id}`, () => showReport(run)));
      actions.appendChild(open);
    }
    if (run.state === "queued" || run.state === "running") {
      const cancel = document.createElement("button");
      cancel.type = "button";
      cancel.textContent = "Cancel";
      cancel.id = `scenario-cancel-${run.id}`;
      cancel.addEventListener("click", () => act(`cancel scenario run ${run.id}`, async () => {
        await call("DELETE", `/scenarios/runs/${run.id}`);
        await refreshRuns();
      }));
      actions.appendChild(cancel);
    }
  }
  byId("scenario-runs-none").hidden = runs.length > 0;
  gateApply();
}

async function refreshRuns() {
  if (timer !== null) clearTimeout(timer);
  try {
    runs = await call("GET", "/scenarios/runs");
    showRuns();
  } finally {
    const active = runs.some((r) => r.state === "queued" || r.state === "running");
    timer = setTimeout(() => refreshRuns().catch(() => {}), active ? ACTIVE_MS : IDLE_MS);
  }
}

async function refreshSettings() {
  cellSettings = await call("GET", "/cell/settings");
  const s = /** @type {CellSettings} */ (cellSettings);
  byId("cell-settings").textContent = `speed ${s.speed}, settle ${s.settle} s, grip timeout ` +
    `${s.grip_timeout} s, retries ${s.retries}, profile ${s.profile}`;
  showRuns();
}

/** A run's report: its figures, the cycle's phases as bars, the pieces done over time.
 * @param {ScenarioRun} run */
async function showReport(run) {
  const report = await call("GET", `/scenarios/runs/${run.id}/report`);
  shownRun = run.id;
  byId("scenario-report").hidden = false;
  byId("scenario-report-title").textContent = `Run ${run.id}, ${run.scenario}: ` +
    `${report.verdict}`;
  const c = report.cycle_s;
  const worst = report.worst_tracking_error_rad;
  const rows = [["pieces done", `${report.pieces_done} in ${fixed(report.time_s, 1)} s`],
    ["picks per minute", fixed(report.picks_per_minute, 2)],
    ["cycle p50 / p90 / max", `${fixed(c.p50, 2)} / ${fixed(c.p90, 2)} / ${fixed(c.max, 2)} s`],
    ["counts", Object.entries(report.counts).map(([k, v]) => `${k} ${v}`).join(", ")],
    ["retries, rejected", `${report.retries}, ${report.rejected}`],
    ["faults", Object.entries(report.faults).map(([k, v]) => `${k} ${v}`).join(", ") || "none"],
    ["worst tracking error", worst === null ? "-" : `${(1000 * worst).toFixed(2)} mrad`],
    ["cell settings", differences(run.cell)]];
  const figures = byId("scenario-figures");
  figures.innerHTML = "";
  for (const [name, value] of rows) {
    const row = figures.insertRow();
    row.insertCell().textContent = name;
    row.insertCell().textContent = value;
  }
  const phases = byId("scenario-phases");
  phases.innerHTML = "";
  /** @type {[string, {per_piece: number, p50: number, p90: number}][]} */
  const entries = Object.entries(report.phases);
  const top = Math.max(...entries.map(([, p]) => p.per_piece), 1e-9);
  for (const [name, p] of entries) {
    const line = document.createElement("div");
    line.className = "phase";
    const label = document.createElement("span");
    label.textContent = name;
    const bar = document.createElement("span");
    bar.className = "bar";
    bar.style.width = `${(60 * p.per_piece) / top}%`; // (CSSOM: allowed by the page's CSP)
    const value = document.createElement("span");
    value.textContent = `${p.per_piece.toFixed(2)} s (p50 ${p.p50.toFixed(2)}, p90 ` +
      `${p.p90.toFixed(2)})`;
    line.append(label, bar, value);
    phases.appendChild(line);
  }
  plotDone(report.timeline.done_s, report.time_s);
  gateApply();
}

/** The pieces done over the run's time (a step line).
 * @param {number[]} done @param {number} end */
function plotDone(done, end) {
  const t = [0];
  const n = [0];
  done.forEach((at, i) => { t.push(at, at); n.push(i, i + 1); });
  t.push(Math.max(end, t[t.length - 1]));
  n.push(done.length);
  const box = byId("scenario-plot");
  if (chart) chart.destroy();
  chart = new uPlot({ width: Math.max(300, box.clientWidth || 600), height: 180,
    scales: { x: { time: false } }, legend: { show: false },
    axes: [{ label: "s of the run's time" }, { label: "pieces done" }],
    series: [{}, { stroke: "#1565c0", width: 2, points: { show: false } }] }, [t, n], box);
}

function gateApply() {
  const button = byId("scenario-apply");
  const run = runs.find((r) => r.id === shownRun);
  const mode = live.cell ? live.cell.mode : "unknown";
  const why = !live.inControl ? "take control first"
    : mode !== "stopped" ? `the cell is ${mode}: stop it first`
      : !run || run.state !== "done" ? "open a finished run's report first" : "";
  button.disabled = why !== "";
  button.title = why ? `Not now: ${why}` : "the live cell takes this run's settings at its " +
    "next start";
}

/** Download a run's report page (fetched with this tab's token: a link cannot send it). */
async function download() {
  const response = await fetch(`${API}/scenarios/runs/${shownRun}/report.html`,
    { headers: { Authorization: `Bearer ${session.token}` } });
  if (!response.ok) throw new Error(`the report is not there (${response.status})`);
  const link = document.createElement("a");
  link.href = URL.createObjectURL(await response.blob());
  link.download = `scenario-run-${shownRun}.html`;
  link.click();
  setTimeout(() => URL.revokeObjectURL(link.href), 10000);
}

function showFile() {
  const file = files.find((f) => f.name === byId("scenario-file").value);
  byId("scenario-text").value = file ? file.text : "";
}

export async function refreshScenarios() {
  files = await call("GET", "/scenarios");
  const select = byId("scenario-file");
  select.innerHTML = "";
  for (const file of files) select.add(new Option(file.name, file.name));
  byId("scenario-run").disabled = files.length === 0;
  byId("scenario-none").hidden = files.length > 0;
  showFile();
  await refreshSettings();
  await refreshRuns();
}

export function setupScenarios() {
  byId("scenario-file").addEventListener("change", showFile);
  byId("scenario-edit").addEventListener("click", () => {
    const text = byId("scenario-text");
    text.hidden = !text.hidden;
    byId("scenario-edit").setAttribute("aria-expanded", String(!text.hidden));
  });
  byId("scenario-run").addEventListener("click", () => act("run scenario", async () => {
    const name = byId("scenario-file").value;
    const file = files.find((f) => f.name === name);
    const text = byId("scenario-text").value;
    await call("POST", "/scenarios/runs", {
      scenario: name, text: file && text !== file.text ? text : null });
    await refreshRuns();
  }));
  byId("scenario-apply").addEventListener("click", () => act("apply the run's settings",
    async () => {
      await call("POST", `/scenarios/runs/${shownRun}/apply`);
      await refreshSettings();
    }));
  byId("scenario-download").addEventListener("click", () => act("download the report",
    download));
  onChange(gateApply);
}
