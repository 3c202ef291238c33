// @ts-check
// Replay: a stretch of the record played back on one timeline. The 3D view's amber replay
// arm (posed over REST), the plots (the recorded joints and commands, a cursor at the
// replayed time) and the event log (the record's events up to it) move together; play,
// pause, speed and scrub; Live ends it. The state banner, the alarms and the controls stay
// live throughout: a replay never hides what the arm does now.

import { say } from "./act.js";
import { clockTime } from "./clock.js";
import { endReplayEvents, replayEvents } from "./events.js";
import { endReplayPlot, plotReplay, replayCursor } from "./plots.js";
import { call, operatorWords } from "./rest.js";

/** @typedef {import("./events.js").RecordRow} RecordRow */
/** @typedef {import("./plots.js").Sample} Sample */

const VIEW_HZ = 10; // poses sent to the 3D view at most this often while the cursor moves
const TICK_MS = 100; // the player's step
const PAGE = 1000; // rows per request (the API's most)
const MAX_PAGES = 40; // 40,000 rows: an hour of telemetry at 10 Hz

const replay = {
  active: false,
  /** @type {Sample[]} */ samples: [],
  /** @type {number[]} the samples' times, epoch s */ times: [],
  /** @type {RecordRow[]} the range's events, oldest first */ events: [],
  /** @type {number[]} their times, epoch s */ eventTimes: [],
  t0: 0, // the range's first sample, epoch s
  t1: 0, // its last
  at: 0, // the cursor, epoch s
  /** @type {number | null} the player's timer while playing */ timer: null,
  last: 0, // performance.now() at the player's last step
  sentAt: 0, // when a pose last went to the 3D view (performance.now)
};

/** @param {string} id @returns {any} */
const $ = (id) => document.getElementById(id);

/** Every row of `table` between since and until (epoch s), oldest first.
 * @param {string} table @param {number} since @param {number} until
 * @returns {Promise<RecordRow[]>} */
async function rows(table, since, until) {
  /** @type {RecordRow[]} */
  const all = [];
  let after = 0;
  for (let page = 0; page < MAX_PAGES; page++) {
    /** @type {RecordRow[]} */
    const batch = await call("GET", `/events?table=${table}&since=${since}&until=${until}` +
      `&after_id=${after}&limit=${PAGE}`);
    all.push(...batch);
    if (batch.length < PAGE) break;
    after = batch[batch.length - 1].id;
  }
  return all;
}

/** How many of `times` (ascending, epoch s) are at or before `t`: a binary search.
 * @param {number[]} times @param {number} t */
function countUpTo(times, t) {
  let low = 0;
  let high = times.length;
  while (low < high) {
    const mid = (low + high) >> 1;
    if (times[mid] <= t) low = mid + 1; else high = mid;
  }
  return low;
}

/** @param {number} t epoch s */
const clock = (t) => clockTime(t, true);

/** Everything on the timeline to `t` (epoch s, clamped to the range).
 * @param {number} t @param {boolean} [settled] the cursor stopped: draw and pose now */
function seek(t, settled = false) {
  replay.at = Math.min(replay.t1, Math.max(replay.t0, t));
  const k = Math.max(0, countUpTo(replay.times, replay.at) - 1); // the sample on show
  const sample = replay.samples[k];
  const slider = $("replay-time");
  slider.value = String(replay.at - replay.t0);
  slider.dataset.at = String(replay.at); // whole: a rounded time can name the next sample
  slider.dataset.wall = (performance.now() / 1000).toFixed(4); // when (the page's clock, s)
  slider.dataset.q = JSON.stringify(sample.q);
  const speed = Number($("replay-speed").value);
  $("replay-clock").textContent = `${clock(replay.at)} of ${clock(replay.t0)}` +
    `-${clock(replay.t1)}${replay.timer === null ? ", paused" : `, playing ${speed}x`}`;
  replayCursor(replay.at - replay.t0, settled);
  replayEvents(replay.events.slice(0, countUpTo(replay.eventTimes, replay.at)));
  const now = performance.now();
  if (settled || now - replay.sentAt >= 1000 / VIEW_HZ) {
    replay.sentAt = now;
    call("PUT", "/view/replay", { joints: sample.q, time: replay.times[k] })
      .catch((error) => say(`replay: ${operatorWords(error)}`, true));
  }
}

function pause() {
  if (replay.timer !== null) clearInterval(replay.timer);
  replay.timer = null;
  $("replay").dataset.state = "paused";
  $("replay-play").textContent = "Play";
  seek(replay.at, true);
}

function play() {
  if (replay.at >= replay.t1) replay.at = replay.t0; // from the start again
  replay.last = performance.now();
  replay.timer = setInterval(() => {
    const now = performance.now();
    const step = ((now - replay.last) / 1000) * Number($("replay-speed").value);
    replay.last = now;
    if (replay.at + step >= replay.t1) {
      replay.at = replay.t1;
      pause();
      return;
    }
    seek(replay.at + step);
  }, TICK_MS);
  $("replay").dataset.state = "playing";
  $("replay-play").textContent = "Pause";
  seek(replay.at);
}

/** The replay's end (epoch s): the time the operator gave (this page's local time, the
 * latest such moment that is past), or now. */
function ending() {
  const given = $("replay-end").value; // "HH:MM" or "HH:MM:SS"; empty: now
  if (!given) return Date.now() / 1000;
  const [hours, minutes, seconds] = given.split(":").map(Number);
  const end = new Date();
  end.setHours(hours, minutes, seconds || 0, 0);
  if (end.getTime() > Date.now()) end.setDate(end.getDate() - 1); // still to come: yesterday
  return end.getTime() / 1000;
}

/** Load N minutes of the record (to the given end, or now) and show their start. */
async function load() {
  const until = ending();
  const since = until - 60 * Number($("replay-span").value);
  const [telemetry, events] = await Promise.all([rows("telemetry", since, until),
    rows("events", since, until)]);
  if (telemetry.length === 0) {
    say("replay: nothing recorded in that time", true);
    return;
  }
  if (replay.timer !== null) clearInterval(replay.timer);
  replay.timer = null;
  replay.times = telemetry.map((row) => row.t);
  replay.t0 = replay.times[0];
  replay.t1 = replay.times[replay.times.length - 1];
  replay.samples = telemetry.map((row) => {
    const data = /** @type {{ q: number[], qd: number[], q_command: number[] }} */ (row.data);
    return { t: row.t - replay.t0, q: data.q, qd: data.qd, q_command: data.q_command };
  });
  // on the timeline, in time order (two processes write the record: ids are commit order)
  replay.events = events.filter((row) => row.t >= replay.t0).sort((a, b) => a.t - b.t);
  replay.eventTimes = replay.events.map((row) => row.t);
  replay.active = true;
  document.body.classList.add("replaying");
  const slider = $("replay-time");
  slider.max = String(replay.t1 - replay.t0);
  slider.disabled = false;
  $("replay-play").disabled = false;
  $("replay-live").disabled = false;
  $("replay").dataset.state = "paused";
  $("replay").dataset.samples = String(replay.samples.length);
  plotReplay(replay.samples);
  seek(replay.t0, true);
  say(`replay: ${replay.samples.length} samples and ${replay.events.length} events loaded`);
}

/** Live again: the replay arm goes, the plots and the log show the twin now. */
async function live() {
  if (replay.timer !== null) clearInterval(replay.timer);
  replay.timer = null;
  replay.active = false;
  document.body.classList.remove("replaying");
  $("replay").dataset.state = "live";
  $("replay-clock").textContent = "live";
  $("replay-play").textContent = "Play";
  for (const id of ["replay-time", "replay-play", "replay-live"]) $(id).disabled = true;
  endReplayPlot();
  endReplayEvents();
  await call("DELETE", "/view/replay");
}

export function setupReplay() {
  $("replay-load").addEventListener("click", () => load().catch((error) =>
    say(`replay: ${operatorWords(error)}`, true)));
  $("replay-play").addEventListener("click", () => {
    if (replay.timer === null) play(); else pause();
  });
  $("replay-time").addEventListener("input", () => {
    seek(replay.t0 + Number($("replay-time").value));
  });
  $("replay-time").addEventListener("change", () => {
    seek(replay.t0 + Number($("replay-time").value), true);
  });
  $("replay-speed").addEventListener("change", () => { if (replay.active) seek(replay.at); });
  $("replay-live").addEventListener("click", () => live().catch((error) =>
    say(`live: ${operatorWords(error)}`, true)));
}
