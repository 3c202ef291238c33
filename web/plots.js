// @ts-check
// The joints' plots (uPlot from web/node_modules, no CDN), q(t) and qd(t) per joint, in three
// modes: a plan on show (the seed's figures) with the measured joints of its execution laid
// over it from telemetry (dashed) and a cursor at the execution's time; while the cell runs
// its own moves, the measured joints over the last WINDOW_S seconds; or a replay of the
// record: its joints (solid) and commands (dashed) with a cursor at the replayed time.

import { JOINTS } from "./jog.js";

/** @typedef {import("./api").components["schemas"]["PlanDetail"]} PlanDetail */
/** @typedef {import("./live.js").TwinState} TwinState */
/** @typedef {{ t: number, q: number[], qd: number[], q_command: number[] }} Sample a
 * telemetry row's data, t seconds from the replay's start */

const COLOURS = ["#d0021b", "#0a7d32", "#1f5fbf", "#e8a200"];
const WINDOW_S = 10;
const CELL_DRAW_HZ = 2;
const REPLAY_DRAW_HZ = 5;
let replayDrawnAt = 0; // when the replay's cursor was last drawn (s, performance.now)
let drawnAt = 0; // when the window was last drawn (s, the state's clock)
/** @type {Record<string, any>} */
const charts = {};

/** What is on show: a plan (its samples, the measured ones on its grid) or the cell's
 * moves (a rolling window). */
let shown = {
  mode: /** @type {"none" | "plan" | "cell" | "replay"} */ ("none"),
  planId: 0,
  /** @type {number[]} */ t: [],
  /** @type {number[][]} */ q: [],
  /** @type {number[][]} */ qd: [],
  /** @type {(number | null)[][]} measured q per joint, on the plan's grid */ mq: [],
  /** @type {(number | null)[][]} */ mqd: [],
  motionId: 0, // the execution being traced
  cursor: /** @type {number | null} */ (null),
  measured: 0,
};
/** @type {Sample[]} the replay's samples, oldest first */
let replayed = [];
/** the rolling window: [t, q1..q4] and [t, qd1..qd4] rows */
/** @type {number[][]} */
let rolling = [];

/** @param {string} id */
const box = (id) => /** @type {HTMLElement} */ (document.getElementById(id));

/** A vertical line at the execution's time. */
const cursorPlugin = {
  hooks: {
    draw: [(/** @type {any} */ u) => {
      if (shown.mode === "none" || shown.mode === "cell" || shown.cursor === null) return;
      const x = u.valToPos(shown.cursor, "x", true);
      const ctx = u.ctx;
      ctx.save();
      ctx.strokeStyle = "#444";
      ctx.lineWidth = 1.5;
      ctx.beginPath();
      ctx.moveTo(x, u.bbox.top);
      ctx.lineTo(x, u.bbox.top + u.bbox.height);
      ctx.stroke();
      ctx.restore();
    }],
  },
};

const TITLES = {
  plan: "Planned and measured joints",
  cell: `Measured joints, the cell's moves (the last ${WINDOW_S} s, t = 0 now)`,
  replay: "Replay: the recorded joints (solid) and commands (dashed)",
};

/** @param {"plan" | "cell" | "replay"} mode */
function build(mode) {
  box("plots-hint").hidden = true;
  box("plots-title").textContent = TITLES[mode];
  for (const [id, unit] of [["plot-q", "rad"], ["plot-qd", "rad/s"]]) {
    if (charts[id]) charts[id].destroy();
    const series = [{ label: "t" }, ...JOINTS.map((name, j) => ({
      label: mode === "plan" ? `${name} plan` : name, stroke: COLOURS[j], width: 2 }))];
    const second = mode === "plan" ? "measured"
      : mode === "replay" && id === "plot-q" ? "commanded" : null;
    if (second) {
      series.push(...JOINTS.map((name, j) => ({ label: `${name} ${second}`, stroke: COLOURS[j],
        width: 1.5, dash: [6, 4], spanGaps: true })));
    }
    charts[id] = new uPlot({
      title: id === "plot-q" ? `q(t), ${unit}` : `qd(t), ${unit}`,
      width: Math.max(240, box(id).clientWidth - 8), height: 200,
      scales: { x: { time: false } }, axes: [{ label: "t (s)" }, { label: unit }],
      series, plugins: [cursorPlugin],
    }, [[]], box(id));
  }
  shown.mode = mode;
}

function draw() {
  if (shown.mode === "plan") {
    const columns = (rows, measured) => [shown.t, ...JOINTS.map((_, j) =>
      rows.map((row) => row[j])), ...measured];
    charts["plot-q"].setData(columns(shown.q, shown.mq));
    charts["plot-qd"].setData(columns(shown.qd, shown.mqd));
  } else if (shown.mode === "cell") {
    const now = rolling.length ? rolling[rolling.length - 1][0] : 0;
    const t = rolling.map((row) => row[0] - now); // s before the latest frame
    charts["plot-q"].setData([t, ...JOINTS.map((_, j) => rolling.map((row) => row[1 + j]))]);
    charts["plot-qd"].setData([t, ...JOINTS.map((_, j) => rolling.map((row) => row[5 + j]))]);
  } else if (shown.mode === "replay") {
    const t = replayed.map((row) => row.t);
    /** @param {"q" | "qd" | "q_command"} key */
    const joints = (key) => JOINTS.map((_, j) => replayed.map((row) => row[key][j]));
    charts["plot-q"].setData([t, ...joints("q"), ...joints("q_command")]);
    charts["plot-qd"].setData([t, ...joints("qd")]);
  }
  box("plot-q").dataset.measured = String(shown.mode === "plan" ? shown.measured
    : shown.mode === "replay" ? replayed.length : rolling.length);
  box("plot-q").dataset.cursor = shown.cursor === null ? "" : shown.cursor.toFixed(3);
  box("plot-q").dataset.mode = shown.mode;
}

/** A plan to show (its measured joints come when it is executed).
 * @param {PlanDetail} detail */
export function showPlan(detail) {
  const { t, q, qd } = detail.data;
  const empty = () => JOINTS.map(() => t.map(() => null));
  shown = { ...shown, planId: detail.id, t, q, qd, mq: empty(), mqd: empty(), motionId: 0,
    cursor: null, measured: 0 };
  build("plan");
  draw();
}

/** The plan on show runs as motion `motionId`: trace it. @param {number} motionId */
export function tracing(motionId) {
  shown.motionId = motionId;
}

/** Every state frame: the traced execution's sample on the plan's grid, or the window.
 * @param {TwinState} s */
export function plotState(s) {
  if (shown.mode === "plan" && shown.motionId && s.motion && s.motion.id === shown.motionId) {
    const last = shown.t.length - 1;
    const dt = last > 0 ? shown.t[last] / last : 1;
    const k = Math.min(last, Math.max(0, Math.round(s.motion.elapsed / dt)));
    if (shown.mq[0][k] === null) shown.measured += 1;
    JOINTS.forEach((_, j) => {
      shown.mq[j][k] = s.q[j];
      shown.mqd[j][k] = s.qd[j];
    });
    shown.cursor = Math.min(s.motion.elapsed, shown.t[last]);
    box("plot-q").dataset.end = JSON.stringify(s.q); // the latest traced joints (the tests)
    if (s.motion.outcome !== "running") shown.motionId = 0; // done: the trace is complete
    draw();
  } else if (shown.mode === "cell") {
    rolling.push([s.time, ...s.q, ...s.qd]);
    while (rolling.length && rolling[0][0] < s.time - WINDOW_S) rolling.shift();
    // redrawn twice a second: software rendering shares the cores with the real-time loop
    if (s.time - drawnAt >= 1 / CELL_DRAW_HZ) {
      drawnAt = s.time;
      draw();
    }
  }
}

/** The cell's mode: while it runs its own moves, the window replaces a manual plan.
 * @param {string} mode */
export function plotCell(mode) {
  if (mode !== "stopped" && shown.mode !== "cell" && shown.mode !== "replay") {
    rolling = [];
    build("cell");
  }
}

/** A replay's samples to plot (t: s from its start), the cursor at its start.
 * @param {Sample[]} samples */
export function plotReplay(samples) {
  replayed = samples;
  shown = { ...shown, cursor: 0, motionId: 0 };
  build("replay");
  draw();
}

/** The replay's cursor moved (s from its start): redrawn at most REPLAY_DRAW_HZ times a
 * second, and always when it stops. @param {number} t @param {boolean} [now] */
export function replayCursor(t, now = false) {
  if (shown.mode !== "replay") return;
  shown.cursor = t;
  const wall = performance.now() / 1000;
  if (now || wall - replayDrawnAt >= 1 / REPLAY_DRAW_HZ) {
    replayDrawnAt = wall;
    draw();
  }
}

/** Live again: the replay's plots go (the next plan or the cell's moves come back). */
export function endReplayPlot() {
  if (shown.mode !== "replay") return;
  for (const id of ["plot-q", "plot-qd"]) {
    if (charts[id]) charts[id].destroy();
    delete charts[id];
  }
  replayed = [];
  shown = { ...shown, mode: "none", cursor: null };
  box("plots-title").textContent = "Planned joints";
  box("plots-hint").hidden = false;
  box("plot-q").dataset.mode = "none";
}
