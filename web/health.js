// @ts-check
// The Health panel: each asset's condition (twin/health/), as GET /health/assets has it: its
// samples since its maintenance, counters, each metric against its baseline and limit, the
// remaining useful life its trend predicts and the advisory's reason; the cup's held vacuum
// as a small plot with its limit and its trend line; "Maintenance done" for the operator.

import { act } from "./act.js";
import { call } from "./rest.js";

/** @typedef {import("./api").components["schemas"]} Schemas */
/** @typedef {Schemas["AssetHealth"]} AssetHealth */
/** @typedef {Schemas["MetricTrend"]} MetricTrend */

const REFRESH_MS = 5000; // an asset changes once a pick at most
/** @type {Record<string, string>} the assets a maintenance can be said for, and what it was */
const MAINTAINED = {
  cup: "the cup was changed", vacuum_gauge: "the gauge was zeroed",
  vacuum_pump: "the pump was serviced", input_belt: "the belt was serviced",
  link: "the link's cable was seen to",
};
const byId = (id) => /** @type {HTMLElement} */ (document.getElementById(id));
/** @type {any} */
let chart = null;

/** @param {number | null | undefined} v @param {number} digits */
const fixed = (v, digits) => (v === null || v === undefined ? "-" : v.toFixed(digits));

/** @param {AssetHealth} a */
function rul(a) {
  if (a.rul === null) return "-";
  const hours = a.rul_hours === null ? "" : a.rul_hours >= 1 ? `, ~${a.rul_hours.toFixed(1)} h`
    : `, ~${(a.rul_hours * 60).toFixed(0)} min`;
  return `~${a.rul.toFixed(0)} ${a.unit}${hours}`;
}

/** @param {AssetHealth[]} assets */
export function showHealth(assets) {
  const body = byId("health").querySelector("tbody");
  if (!body) return;
  body.innerHTML = "";
  for (const a of assets) {
    const row = document.createElement("tr");
    row.id = `health-${a.name}`;
    row.className = a.advise ? "advised" : "";
    const metrics = a.metrics.map((m) => `${m.name} ${fixed(m.value, 4)} ${m.unit} ` +
      `(new ${fixed(m.baseline, 4)}, ${m.limit === null ? "no limit yet" : `limit ${m.limit}`})`)
      .join("; ");
    const counters = Object.entries(a.counters).map(([k, v]) =>
      `${k.replaceAll("_", " ")} ${Number.isInteger(v) ? v : v.toFixed(0)}`).join(", ");
    const since = a.since === null ? "never recorded"
      : `${new Date(a.since * 1000).toLocaleString()} by ${a.by || "?"}`;
    for (const text of [a.name, `${a.count} ${a.unit}`, metrics || "-", counters, rul(a),
      a.advise || "ok", since]) {
      const cell = document.createElement("td");
      cell.textContent = text;
      row.appendChild(cell);
    }
    const action = document.createElement("td");
    const done = MAINTAINED[a.name];
    if (done) { // (the joints' figures run on)
      const button = document.createElement("button");
      button.id = `health-maintenance-${a.name}`;
      button.type = "button";
      button.textContent = "Maintenance done";
      button.title = `${done}: its trend starts afresh and its advisory is resolved`;
      button.addEventListener("click", () => act(`${a.name} maintenance`, async () => {
        await call("POST", `/health/assets/${a.name}/maintenance`);
        await refreshHealth();
      }));
      action.appendChild(button);
    }
    row.appendChild(action);
    body.appendChild(row);
  }
}

/** The cup's held vacuum: its samples, its limit and its trend line to the limit.
 * @param {MetricTrend[]} trends */
function plotCup(trends) {
  const held = trends.find((t) => t.name === "held_kpa");
  const box = byId("health-plot");
  box.dataset.samples = String(held ? held.n.length : 0);
  if (!held || !held.n.length) return;
  const n = held.n;
  let end = n[n.length - 1];
  if (held.slope !== null && held.intercept !== null && held.slope > 0) {
    const limit = held.limit ?? held.intercept;
    end = Math.max(end, Math.min((limit - held.intercept) / held.slope, end + 5 * n.length));
  }
  const x = [...n, end];
  const values = [...held.value, null];
  const line = held.slope === null || held.intercept === null ? x.map(() => null)
    : x.map((v) => /** @type {number} */ (held.slope) * v + /** @type {number} */ (held.intercept));
  const limit = x.map(() => held.limit);  // (the cup's held vacuum always has one)
  if (!chart) {
    chart = new uPlot({
      title: "cup: held vacuum per pick, kPa", width: Math.max(240, box.clientWidth - 8),
      height: 160, scales: { x: { time: false } },
      axes: [{ label: "picks since maintenance" }, { label: "kPa" }],
      series: [{ label: "pick" },
        { label: "held", stroke: "#1f5fbf", width: 0, points: { show: true, size: 3 } },
        { label: "trend", stroke: "#e8a200", width: 1.5, dash: [6, 4] },
        { label: "limit", stroke: "#d0021b", width: 1 }],
    }, [[]], box);
  }
  chart.setData([x, values, line, limit]);
}

export async function refreshHealth() {
  try {
    showHealth(await call("GET", "/health/assets"));
    plotCup(await call("GET", "/health/assets/cup/trend"));
  } catch { /* the next refresh tries again; the link's banner says why */ }
}

export function setupHealth() {
  refreshHealth();
  setInterval(refreshHealth, REFRESH_MS);
}
