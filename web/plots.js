// @ts-check
// The joints' plots (uPlot from web/node_modules, no CDN), q(t) and qd(t) per joint, in three
// modes: a plan on show (the seed's figures) with the measured joints of its execution laid
// over it from telemetry (dashed) and a cursor at the execution's time; while the cell runs,
// its current move the same way (each move's plan fetched by its motion id as it starts); or
// a replay of the record: its joints (solid) and commands (dashed) with a cursor at the
// replayed time.

import { JOINTS } from "./jog.js";
import { call } from "./rest.js";

/** @typedef {import("./api").components["schemas"]["PlanDetail"]} PlanDetail */
/** @typedef {import("./api").components["schemas"]["MotionPlan"]} MotionPlan */
/** @typedef {import("./live.js").TwinState} TwinState */
/** @typedef {{ t: number, q: number[], qd: number[], q_command: number[] }} Sample a
 * telemetry row's data, t seconds from the replay's start */

const COLOURS = ["#d0021b", "#0a7d32", "#1f5fbf", "#e8a200"];
const CELL_DRAW_HZ = 2;
const REPLAY_DRAW_HZ = 5;
let replayDrawnAt = 0; // when the replay's cursor was last drawn (s, performance.now)
let drawnAt = 0; // when the cell's move was last drawn (s, the state's clock)
let asked = 0; // the newest cell move whose plan was asked for
/** @type {Record<string, any>} */
const charts = {};

/** What is on show: a plan (its samples, the measured ones on its grid): one planned on
 * the page, or the cell's current move. */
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
  cell: "The cell's current move: planned and measured",
  replay: "Replay: the recorded joints (solid) and commands (dashed)",
};

/** @param {"plan" | "cell" | "replay"} mode */
function build(mode) {
  box("plots-hint").hidden = true;
  box("plots-title").textContent = TITLES[mode];
  for (const [id, unit] of [["plot-q", "rad"], ["plot-qd", "rad/s"]]) {
    if (charts[id]) charts[id].destroy();
    const series = [{ label: "t" }, ...JOINTS.map((name, j) => ({
      label: mode === "replay" ? name : `${name} plan`, stroke: COLOURS[j], width: 2 }))];
    const second = mode === "plan" || mode === "cell" ? "measured"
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
  if (shown.mode === "plan" || shown.mode === "cell") {
    const columns = (rows, measured) => [shown.t, ...JOINTS.map((_, j) =>
      rows.map((row) => row[j])), ...measured];
    charts["plot-q"].setData(columns(shown.q, shown.mq));
    charts["plot-qd"].setData(columns(shown.qd, shown.mqd));
  } else if (shown.mode === "replay") {
    const t = replayed.map((row) => row.t);
    /** @param {"q" | "qd" | "q_command"} key */
    const joints = (key) => JOINTS.map((_, j) => replayed.map((row) => row[key][j]));
    charts["plot-q"].setData([t, ...joints("q"), ...joints("q_command")]);
    charts["plot-qd"].setData([t, ...joints("qd")]);
  }
  box("plot-q").dataset.measured = String(shown.mode === "replay" ? replayed.length
    : shown.measured);
  box("plot-q").dataset.motion = String(shown.motionId || "");
  box("plot-q").dataset.cursor = shown.cursor === null ? "" : shown.cursor.toFixed(3);
  box("plot-q").dataset.mode = shown.mode;
}

/** A plan to show (its measured joints come when it is executed).
 * @param {PlanDetail} detail */
export function showPlan(detail) {
  load(detail.data, detail.id, 0);
  build("plan");
  draw();
}

/** A plan's samples on show, none of them measured yet.
 * @param {{ t: number[], q: number[][], qd: number[][] }} data
 * @param {number} planId @param {number} motionId the motion traced (0: none yet) */
function load(data, planId, motionId) {
  const { t, q, qd } = data;
  const empty = () => JOINTS.map(() => t.map(() => null));
  shown = { ...shown, planId, t, q, qd, mq: empty(), mqd: empty(), motionId, cursor: null,
    measured: 0 };
}

/** The cell's move `motionId` started: its plan, fetched by its id, replaces the last one.
 * @param {number} motionId */
async function followCellMove(motionId) {
  asked = motionId;
  /** @type {MotionPlan} */
  const plan = await call("GET", `/motion/${motionId}/plan?dt=0.02`);
  if (shown.mode !== "cell" || asked !== motionId) return; // the page moved on meanwhile
  load(plan.data, 0, motionId);
  draw();
}

/** The plan on show runs as motion `motionId`: trace it. @param {number} motionId */
export function tracing(motionId) {
  shown.motionId = motionId;
}

/** Every state frame: the traced execution's sample on the plan's grid; the cell's next
 * move asked for as it starts.
 * @param {TwinState} s */
export function plotState(s) {
  if (shown.mode === "cell" && s.motion && s.motion.outcome === "running" &&
      s.motion.id > asked) {
    followCellMove(s.motion.id).catch(() => {}); // (a move gone from the twin's latest)
  }
  if ((shown.mode === "plan" || shown.mode === "cell") && shown.motionId && s.motion &&
      s.motion.id === shown.motionId) {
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
    const done = s.motion.outcome !== "running";
    if (done && shown.mode === "plan") shown.motionId = 0; // the trace is complete
    // the cell's moves are redrawn twice a second: software rendering shares the cores with
    // the real-time loop
    if (shown.mode === "plan" || done || s.time - drawnAt >= 1 / CELL_DRAW_HZ) {
      drawnAt = s.time;
      draw();
    }
  }
}

/** The cell's run state: while it runs, its moves replace a manual plan.
 * @param {string} runState */
export function plotCell(runState) {
  if (runState !== "stopped" && shown.mode !== "cell" && shown.mode !== "replay") {
    load({ t: [], q: [], qd: [] }, 0, 0);
    asked = 0;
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
