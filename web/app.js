// @ts-check
// armtwin dashboard: live state over the telemetry WebSocket, commands over REST.
// The token comes from ?token= (then leaves the URL) or the login form, and lives in
// sessionStorage for this tab only; the WebSocket carries it as a subprotocol, not in its
// URL. The API's shapes are the OpenAPI's (api.d.ts, generated: make web-types), checked by
// tsc --checkJs in the tests; the browser runs these modules as they are (no build step).
// The panels: banner.js (the state banner), controls.js (what may be pressed now),
// alarms.js, events.js, jog.js, plan.js, plots.js, cell.js, health.js (the wearing parts),
// replay.js (the record played back), scenarios.js (runs in virtual time); live.js holds what
// the page knows.

import { act, say } from "./act.js";
import { setupAlarms, showAlarms } from "./alarms.js";
import { API, call, session } from "./rest.js";
import { showBanner } from "./banner.js";
import { setupCell, showCell } from "./cell.js";
import { applyControls, reasons } from "./controls.js";
import { setupEvents, showEvents } from "./events.js";
import { setupHealth } from "./health.js";
import { setupJog, stopJog } from "./jog.js";
import { changed, live, onChange } from "./live.js";
import { refreshPoses, setupPlan } from "./plan.js";
import { plotCell, plotState } from "./plots.js";
import { setupReplay } from "./replay.js";
import { refreshScenarios, setupScenarios } from "./scenarios.js";

/** @typedef {import("./api").components["schemas"]} Schemas */
/** @typedef {import("./live.js").TwinState} TwinState */
/** @typedef {Schemas["LeaseModel"]} LeaseModel */
/** @typedef {Schemas["LeaseState"]} LeaseState */
/** @typedef {Schemas["ViewLink"]} ViewLink */
/** @typedef {Schemas["OperatingMode"]} OperatingMode */

/** @type {WebSocket | null} */
let socket = null;

/** The page's element `id` (the page is fixed: the browser tests find a missing one).
 * @param {string} id
 * @returns {any} */
const $ = (id) => document.getElementById(id);

/** Set an element's text only when it changes (most values hold still between frames).
 * @param {string} id @param {string} text */
function put(id, text) {
  const element = $(id);
  if (element.textContent !== text) element.textContent = text;
}

// -- the control lease: taken on request, renewed while held ------------------------------
// renewals are paced by a worker (ticker.js): a background tab's own timers are slowed
const ticker = new Worker("ticker.js");
ticker.onmessage = () => {
  if (session.lease === null) return;
  call("PUT", `/lease/${session.lease}`).catch(() => leaseLost());
};

/** Losing control is loud: a banner until control is taken again. */
function leaseLost() {
  session.lease = null;
  live.inControl = false;
  delete $("lease").dataset.lease;
  ticker.postMessage(0);
  $("lease-lost").hidden = false;
  say("you no longer have control of the arm: take control again", true);
  changed();
}

async function takeControl() {
  /** @type {LeaseModel} */
  const got = await call("POST", "/lease");
  session.lease = got.id;
  live.inControl = true;
  live.holder = got.holder;
  live.holderIsYou = true;
  $("lease").dataset.lease = got.id; // (what the tests read; the page's own capability)
  $("lease").textContent = got.holder;
  $("lease-lost").hidden = true;
  // five renewals a lease's life: a page whose main thread stalls (a long render, a
  // collection, a slow machine) for up to 4/5 of it keeps control
  ticker.postMessage(Math.max(1000, (got.expires_in * 1000) / 5));
  changed();
}

/** The operating mode as the server has it (the selector's buttons show it).
 * @param {OperatingMode} got */
function showMode(got) {
  if (live.mode !== got.mode) {
    live.mode = got.mode;
    changed();
  }
  $("mode-manual").setAttribute("aria-pressed", String(got.mode === "manual"));
  $("mode-auto").setAttribute("aria-pressed", String(got.mode === "auto"));
}

/** @param {"manual" | "auto"} mode */
async function switchMode(mode) {
  showMode(await call("PUT", "/mode", { mode }));
}

async function refreshLease() {
  call("GET", "/mode").then(showMode).catch(() => {});
  try {
    /** @type {LeaseState} */
    const current = await call("GET", "/lease");
    if (live.holder !== current.holder || live.holderIsYou !== current.yours) {
      live.holder = current.holder;
      live.holderIsYou = current.yours;
      changed();
    }
    $("lease").textContent = current.holder || "free";
  } catch { /* shown on the next try */ }
}

// -- live state --------------------------------------------------------------------------
/** @param {TwinState} s */
function showState(s) {
  live.state = s;
  put("lifecycle", s.lifecycle);
  put("controller", s.controller.toLowerCase());
  // (no feedback yet: the age is null, JSON having no infinity)
  put("link", s.stale ? `stale, ${s.feedback_age === null ? "no feedback yet"
    : `${s.feedback_age.toFixed(2)} s`}`
    : `ok, ${s.link.crc_errors} crc errors`);
  put("pump", s.outputs.pump ? "on" : "off");
  put("belt", s.outputs.belt);
  s.q.forEach((v, i) => put(`q${i}`, v.toFixed(4)));
  // a joint not homed counts from where the controller woke: its angle is not the arm's
  const unknown = s.homed.flatMap((known, i) => (known ? [] : [`j${i + 1}`]));
  put("homed", unknown.length ? `not homed: ${unknown.join(" ")}` : "homed");
  put("tool", s.tool.map((v) => v.toFixed(3)).join(", "));
  put("pitch", s.pitch.toFixed(3));
  if (s.motion) {
    const m = s.motion;
    // a motion that pressed on something it was not planned to touch says so, loudly,
    // even when it reached its goal ("succeeded" alone misled an operator at 13 N)
    put("motion", `#${m.id} ${m.outcome}${m.warning ? " with a warning" : ""} ` +
      `${m.elapsed.toFixed(2)} / ${m.duration.toFixed(2)} s` +
      `${m.reason ? ": " + m.reason : ""}${m.warning ? ": " + m.warning : ""}`);
    $("motion").className = m.warning ? "warning" : "";
  }
  plotState(s);
  changed();
}

// -- the connection: loud when lost, back by itself -----------------------------------------
const SILENT_MS = 1000; // the state topic comes at 10 Hz: a second of silence is a lost link
let lastMessage = 0;
let retryMs = 500;

/** Online: values live, controls as the state allows. Offline: a banner over the page,
 * values greyed and blanked, every control but the e-stop disabled.
 * @param {boolean} now */
function setOnline(now) {
  if (now === live.online) return;
  live.online = now;
  document.body.classList.toggle("offline", !now);
  $("offline").hidden = now;
  if (!now) {
    $("offline").dataset.since = String(Date.now());
    stopJog(false);
    for (const id of ["lifecycle", "controller", "lease"]) $(id).textContent = "-";
    $("link").textContent = "dashboard disconnected";
  }
  changed();
}

const TICK_MS = 250;
let lastTick = Date.now();
setInterval(() => {
  const now = Date.now();
  // a tick that comes late is a page its own machine did not run (a starved browser): the
  // frames that arrived meanwhile are still queued behind it, so this tick gives no verdict
  const late = now - lastTick > 2 * TICK_MS;
  lastTick = now;
  if (!late && live.online && now - lastMessage > SILENT_MS) {
    setOnline(false); // open but silent: as good as lost
    if (socket) socket.close();
  }
}, TICK_MS);

/** The token as a WebSocket subprotocol (base64url, no padding): out of the URL and logs. */
function tokenProtocol() {
  const bytes = new TextEncoder().encode(session.token || "");
  const encoded = btoa(String.fromCharCode(...bytes)).replace(/\+/g, "-").replace(/\//g, "_")
    .replace(/=+$/, "");
  return `armtwin.token.${encoded}`;
}

function connect() {
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  const ws = new WebSocket(`${scheme}://${location.host}${API}/telemetry`,
    ["armtwin", tokenProtocol()]);
  socket = ws;
  ws.onopen = () => ws.send(JSON.stringify({ subscribe: ["state", "faults", "cell", "events"],
    rate_hz: 10 }));
  ws.onmessage = (event) => {
    lastMessage = Date.now();
    retryMs = 500;
    setOnline(true);
    const message = JSON.parse(event.data);
    if (message.topic === "state") showState(message.data);
    if (message.topic === "faults") {
      live.faults = message.data;
      showAlarms();
      changed();
    }
    if (message.topic === "cell") {
      live.cell = message.data;
      showCell(message.data);
      plotCell(message.data.run_state);
      changed();
    }
    if (message.topic === "events") showEvents(message.data);
  };
  ws.onclose = () => {
    if (socket !== ws) return; // an old socket, replaced already
    socket = null;
    setOnline(false);
    setTimeout(connect, retryMs); // back off: 0.5, 1, 2, 4, 5, 5 ... s
    retryMs = Math.min(2 * retryMs, 5000);
  };
}

onChange(showBanner);
onChange(applyControls);
onChange(() => {
  if (reasons().jog) stopJog(live.online === true); // a jog the state no longer allows ends
});

async function start() {
  try {
    await call("GET", "/robot");
  } catch (error) {
    sessionStorage.removeItem("armtwin-token");
    $("login").hidden = false;
    showBanner();
    $("login-error").textContent = /** @type {Error} */ (error).message;
    return;
  }
  $("login").hidden = true;
  $("app").hidden = false;
  live.loggedIn = true;
  setupJog();
  changed();
  /** @type {import("./events.js").RecordRow[]} */
  const history = await call("GET", "/events?limit=50").catch(() => []);
  showEvents(history.reverse()); // the latest first, then what the topic brings
  connect();
  call("GET", "/faults").then((faults) => { live.faults = faults; showAlarms(); changed(); })
    .catch(() => {});
  call("GET", "/cell").then((c) => { live.cell = c; showCell(c); changed(); }).catch(() => {});
  refreshLease();
  setInterval(refreshLease, 1000);
  refreshPoses();
  refreshScenarios().catch(() => {});
  setupHealth();
  /** @type {ViewLink} */
  const view = await call("GET", "/view");
  // the view sits behind the same token: the first load sets it as its cookie
  $("view").src = `${view.url}?token=${encodeURIComponent(session.token || "")}`;
}

$("estop").addEventListener("click", () => act("e-stop", () => call("POST", "/motion/estop")));
window.addEventListener("keydown", (e) => {
  if (e.key === "Escape") act("e-stop", () => call("POST", "/motion/estop"));
});
$("take").addEventListener("click", () => act("take control", takeControl));
$("enable").addEventListener("click", () => act("enable", () => call("POST", "/motion/enable")));
$("home").addEventListener("click", () => act("home", () => call("POST", "/motion/home")));
$("stop").addEventListener("click", () => act("stop", () => call("POST", "/motion/stop")));
$("reset").addEventListener("click", () => act("reset", () => call("POST", "/motion/reset")));
$("mode-manual").addEventListener("click", () => act("manual mode", () => switchMode("manual")));
$("mode-auto").addEventListener("click", () => act("auto mode", () => switchMode("auto")));
$("login-form").addEventListener("submit", (e) => {
  e.preventDefault();
  session.token = $("token").value.trim();
  sessionStorage.setItem("armtwin-token", session.token || "");
  start();
});
setupAlarms(act);
setupEvents();
setupPlan();
setupCell();
setupReplay();
setupScenarios();

const fromUrl = new URLSearchParams(location.search).get("token");
if (fromUrl) {
  sessionStorage.setItem("armtwin-token", fromUrl);
  history.replaceState(null, "", location.pathname); // the token leaves the URL
}
session.token = sessionStorage.getItem("armtwin-token");
if (session.token) start(); else {
  $("login").hidden = false;
  showBanner();
}
