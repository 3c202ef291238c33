// @ts-check
// armtwin dashboard: live state over the telemetry WebSocket, commands over REST.
// The token comes from ?token= (then leaves the URL) or the login form, and lives in
// sessionStorage for this tab only. The API's shapes are the OpenAPI's (api.d.ts, generated:
// make web-types), checked by tsc --checkJs in the tests; the browser runs this file as is.

/** @typedef {import("./api").components["schemas"]} Schemas */
/** @typedef {Omit<Schemas["TwinState"], "session">} TwinState the telemetry's state topic */
/** @typedef {Schemas["CellState"]} CellState */
/** @typedef {Schemas["RecordRow"]} RecordRow */
/** @typedef {Schemas["PlanDetail"]} PlanDetail */
/** @typedef {Schemas["PlanSummary"]} PlanSummary */
/** @typedef {Schemas["LeaseModel"]} LeaseModel */
/** @typedef {Schemas["LeaseState"]} LeaseState */
/** @typedef {Schemas["PieceRecord"]} PieceRecord */
/** @typedef {Schemas["Job"]} Job */
/** @typedef {Schemas["ViewLink"]} ViewLink */

const API = "/api/v1";
const JOINTS = ["j1", "j2", "j3", "j4"];
const JOG_RENEW_MS = 100; // well inside the 200 ms deadman
let token = null;
let lease = null;
let jogTimer = null;
let socket = null;

/** The page's element `id` (the page is fixed: the browser tests find a missing one).
 * @param {string} id
 * @returns {any} */
const $ = (id) => document.getElementById(id);

function say(text, error = false) {
  $("message").textContent = text;
  $("message").className = error ? "message error" : "message";
}

/** A REST call; resolves with the response's JSON (null for 204), throws with its detail.
 * @param {string} method
 * @param {string} path
 * @param {object} [body]
 * @param {Record<string, string>} [extra] further headers
 * @returns {Promise<any>} */
async function call(method, path, body, extra = {}) {
  /** @type {Record<string, string>} */
  const headers = { Authorization: `Bearer ${token}`, ...extra };
  if (lease) headers["X-Lease"] = lease;
  if (body !== undefined) headers["Content-Type"] = "application/json";
  const response = await fetch(API + path, {
    method, headers, body: body === undefined ? undefined : JSON.stringify(body),
  });
  const data = response.status === 204 ? null : await response.json();
  if (!response.ok) throw new Error(data && data.detail ? data.detail : response.statusText);
  return data;
}

async function act(what, fn) {
  try {
    await fn();
    say(`${what}: done`);
  } catch (error) {
    say(`${what}: ${/** @type {Error} */ (error).message}`, true);
  }
}

// -- the control lease: taken on request, renewed while held ------------------------------
// renewals are paced by a worker (ticker.js): a background tab's own timers are slowed
const ticker = new Worker("ticker.js");
ticker.onmessage = () => {
  if (lease === null) return;
  call("PUT", `/lease/${lease}`).catch(() => leaseLost());
};

/** Losing control is loud: a banner until control is taken again. */
function leaseLost() {
  lease = null;
  delete $("lease").dataset.lease;
  ticker.postMessage(0);
  $("lease-lost").hidden = false;
  say("you no longer have control of the arm: take control again", true);
}

async function takeControl() {
  /** @type {LeaseModel} */
  const got = await call("POST", "/lease");
  lease = got.id;
  $("lease").dataset.lease = got.id; // (what the tests read; the page's own capability)
  $("lease-lost").hidden = true;
  ticker.postMessage(Math.max(1000, (got.expires_in * 1000) / 3));
}

// -- jogging: hold to run; release, leaving the button, blur or a lost socket stop it ----
// Release always wins: renewals and the stop go out one after the other on one chain, so a
// renewal still in flight when the button is let go is answered before the stop is sent,
// and the server can never take it after the stop (and jog on for its deadman). On a link
// slower than the 200 ms deadman the renewals then fall behind and the jog stops: safe.
/** @type {Promise<unknown>} */
let jogChain = Promise.resolve();
let jogHeld = 0; // the hold's number: a renewal queued for an earlier hold is dropped

/** @param {() => Promise<unknown>} request */
function onJogChain(request) {
  jogChain = jogChain.then(request, request);
  return jogChain;
}

function startJog(mode, velocity) {
  stopJog(false);
  const hold = ++jogHeld;
  const renew = () => onJogChain(() => hold !== jogHeld ? Promise.resolve()
    : call("POST", "/motion/jog", { mode, velocity }))
    .catch((error) => { say(`jog: ${error.message}`, true); stopJog(true); });
  renew();
  jogTimer = setInterval(renew, JOG_RENEW_MS);
}

function stopJog(send = true) {
  if (jogTimer === null) return;
  clearInterval(jogTimer);
  jogTimer = null;
  jogHeld++; // renewals still queued for this hold are dropped
  if (send) onJogChain(() => call("POST", "/motion/stop")).catch(() => {});
}

function buildJoints() {
  const body = $("joints").querySelector("tbody");
  JOINTS.forEach((name, i) => {
    const row = document.createElement("tr");
    row.innerHTML = `<td>${name}</td><td id="q${i}">-</td><td></td>`;
    for (const sign of [-1, 1]) {
      const button = document.createElement("button");
      button.className = "jog";
      button.id = `jog-${name}-${sign > 0 ? "plus" : "minus"}`;
      button.textContent = sign > 0 ? "+" : "−";
      holdToRun(button, () => {
        const speed = Number($("speed").value);
        return ["joint", JOINTS.map((_, k) => (k === i ? sign * speed : 0))];
      });
      /** @type {HTMLElement} */ (row.lastChild).appendChild(button);
    }
    body.appendChild(row);
  });
  for (const [axis, index] of [["x", 0], ["y", 1], ["z", 2]]) {
    for (const sign of [-1, 1]) {
      const button = document.createElement("button");
      button.className = "jog";
      button.id = `jog-${axis}-${sign > 0 ? "plus" : "minus"}`;
      button.textContent = `${axis}${sign > 0 ? "+" : "−"}`;
      holdToRun(button, () => ["cartesian", cartesian(index, sign)]);
      $("cartesian").appendChild(button);
    }
  }
  window.addEventListener("blur", () => stopJog());
}

function cartesian(index, sign) {
  const speed = Number($("cart-speed").value) / 1000; // m/s
  return [0, 1, 2].map((k) => (k === index ? sign * speed : 0));
}

function holdToRun(button, command) {
  button.addEventListener("pointerdown", (e) => {
    button.setPointerCapture(e.pointerId);
    startJog(...command());
  });
  for (const end of ["pointerup", "pointercancel", "lostpointercapture"]) {
    button.addEventListener(end, () => stopJog());
  }
}

// keyboard jogging, hold-to-run as well: the key's release (or blur) stops it
const KEYS = { ArrowLeft: [0, -1], ArrowRight: [0, 1], ArrowDown: [1, -1], ArrowUp: [1, 1],
               PageDown: [2, -1], PageUp: [2, 1] };
let heldKey = null;
window.addEventListener("keydown", (e) => {
  if (!(e.key in KEYS) || e.repeat || $("app").hidden) return;
  e.preventDefault();
  heldKey = e.key;
  startJog("cartesian", cartesian(...KEYS[e.key]));
});
window.addEventListener("keyup", (e) => {
  if (e.key === heldKey) {
    heldKey = null;
    stopJog();
  }
});

// -- planning: from the current state to a point or a named pose, then execute --------
let planId = null;

const numbers = (text) => text.split(",").map((v) => Number(v.trim()));

function endpoint(kind, text) {
  if (kind === "current") return { current: true };
  if (kind === "pose") return { pose: text.trim() };
  return { [kind]: numbers(text) };
}

async function plan() {
  const kind = $("plan-kind").value;
  const goalKind = $("goal-kind").value;
  const goal = goalKind === "point"
    ? { point: ["goal-x", "goal-y", "goal-z"].map((id) => Number($(id).value)) }
    : endpoint(goalKind, $("goal-pose").value);
  const start = endpoint($("start-kind").value, $("start-value").value);
  const duration = $("duration").value.trim();
  const body = { kind, start, goal, profile: $("profile").value,
                 timing: $("timing").value, duration: duration ? Number(duration) : null };
  /** @type {PlanSummary} */
  const planned = await call("POST", "/trajectories", body);
  planId = planned.id;
  $("plan-info").textContent =
    `#${planned.id} ${planned.kind} ${planned.profile ?? planned.timing}, ` +
    `${planned.duration.toFixed(3)} s`;
  $("execute").disabled = !start.current; // a plan runs from where the arm is
  plot(await call("GET", `/trajectories/${planned.id}`));
}

// -- the plan's q(t) and qd(t), as the seed's figures: uPlot (web/node_modules, no CDN) ---
const COLOURS = ["#d0021b", "#0a7d32", "#1f5fbf", "#e8a200"];
const charts = {};

/** @param {PlanDetail} detail */
function plot(detail) {
  const { t, q, qd } = detail.data;
  /** @type {[string, number[][], string][]} */
  const figures = [["plot-q", q, "rad"], ["plot-qd", qd, "rad/s"]];
  for (const [id, values, unit] of figures) {
    const data = [t, ...JOINTS.map((_, j) => values.map((row) => row[j]))];
    if (charts[id]) charts[id].destroy();
    charts[id] = new uPlot({
      title: id === "plot-q" ? "q(t), rad" : "qd(t), rad/s", width: 520, height: 260,
      scales: { x: { time: false } },
      axes: [{ label: "t (s)" }, { label: unit }],
      series: [{ label: "t" }, ...JOINTS.map((name, j) => ({
        label: name, stroke: COLOURS[j], width: 2 }))],
    }, data, $(id));
  }
}

$("goal-kind").addEventListener("change", () => {
  const point = $("goal-kind").value === "point";
  $("goal-pose").hidden = point;
  $("goal-pose").value = $("goal-kind").value === "pose" ? "home" : "0, 1.2, -1.6, -1.1708";
  for (const id of ["goal-x", "goal-y", "goal-z"]) $(id).hidden = !point;
});
$("start-kind").addEventListener("change", () => {
  $("start-value").hidden = $("start-kind").value === "current";
});
$("plan-form").addEventListener("submit", (e) => {
  e.preventDefault();
  act("plan", plan);
});
$("execute").addEventListener("click", () => act("execute", async () => {
  await call("POST", "/motion/execute", { plan_id: planId });
  $("execute").disabled = true; // a plan starts where the arm was: plan again from here
}));

// -- live state --------------------------------------------------------------------------
/** @param {TwinState} s */
function showState(s) {
  $("lifecycle").textContent = s.lifecycle;
  $("controller").textContent = s.controller.toLowerCase();
  // (no feedback yet: the age is null, JSON having no infinity)
  $("link").textContent = s.stale ? `stale, ${s.feedback_age === null ? "no feedback yet"
    : `${s.feedback_age.toFixed(2)} s`}`
    : `ok, ${s.link.crc_errors} crc errors`;
  s.q.forEach((v, i) => { $(`q${i}`).textContent = v.toFixed(4); });
  $("tool").textContent = s.tool.map((v) => v.toFixed(3)).join(", ");
  $("pitch").textContent = s.pitch.toFixed(3);
  if (s.motion) {
    const m = s.motion;
    // a motion that pressed on something it was not planned to touch says so, loudly,
    // even when it reached its goal ("succeeded" alone misled an operator at 13 N)
    $("motion").textContent = `#${m.id} ${m.outcome}${m.warning ? " with a warning" : ""} ` +
      `${m.elapsed.toFixed(2)} / ${m.duration.toFixed(2)} s` +
      `${m.reason ? ": " + m.reason : ""}${m.warning ? ": " + m.warning : ""}`;
    $("motion").className = m.warning ? "warning" : "";
  }
  const list = $("faults");
  list.innerHTML = "";
  if (!s.faults.length) list.innerHTML = '<li class="none">none</li>';
  for (const f of s.faults) {
    const item = document.createElement("li");
    item.className = "fault";
    item.dataset.code = f.code;
    item.textContent = `${f.code} (${f.severity}, x${f.count}): ${f.message} `;
    if (!f.acknowledged) {
      const ack = document.createElement("button");
      ack.textContent = "Acknowledge";
      ack.addEventListener("click", () => act("acknowledge", () =>
        call("POST", `/faults/${f.id}/ack`)));
      item.appendChild(ack);
    }
    list.appendChild(item);
  }
}

// -- the pick-and-place cell ---------------------------------------------------------------
const fixed = (v, digits) => (v === null || v === undefined ? "-" : v.toFixed(digits));

/** @param {CellState} c */
function showCell(c) {
  $("cell-mode").textContent = c.mode;
  $("cell-phase").textContent = c.phase;
  $("cell-piece").textContent = c.piece ? `${c.piece.id} (${c.piece.sorted_as || "?"})` : "-";
  const m = c.metrics;
  for (const k of ["placed", "scrapped", "failed"]) $(`cell-${k}`).textContent = m.counts[k];
  $("cell-cycle").textContent = `${fixed(m.cycle_time_median_s, 2)} s`;
  $("cell-ppm").textContent = fixed(m.picks_per_minute, 1);
  $("cell-first").textContent = m.first_try_rate === null ? "-"
    : `${(100 * m.first_try_rate).toFixed(0)} %`;
  $("cell-racks").textContent = c.racks.map((r) => `${r.rack}:${r.slot} ${r.pieces}/` +
    `${r.capacity}`).join(", ");
  $("cell-message").textContent = c.message;
  const prompt = $("cell-prompt");
  prompt.hidden = !c.prompt;
  if (c.prompt && prompt.dataset.code !== `${c.prompt.code}:${c.prompt.piece_id}`) {
    prompt.dataset.code = `${c.prompt.code}:${c.prompt.piece_id}`;
    $("cell-prompt-text").textContent = `${c.prompt.code}: ${c.prompt.message}`;
    const actions = $("cell-actions");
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
  $("cell-jobs").textContent = latest.filter((job) => job !== null).map((job) =>
    `${job.id} ${job.done}/${job.pieces.length}${job.complete ? " complete" : ""}`)
    .join(", ") || "none";
}

async function refreshPieces() {
  refreshJobs();
  /** @type {PieceRecord[]} */
  const pieces = await call("GET", "/cell/parts?limit=8").catch(() => []);
  const body = $("pieces").querySelector("tbody");
  body.innerHTML = "";
  for (const p of pieces) {
    const row = document.createElement("tr");
    row.className = p.status;
    row.title = [p.flags, p.reason].filter(Boolean).join("; ");
    for (const text of [p.id, p.status, p.sorted_as || "-", p.destination || "-",
      p.thickness === null ? "-" : (1000 * p.thickness).toFixed(1), fixed(p.peak_force, 1)]) {
      const cell = document.createElement("td");
      cell.textContent = text;
      row.appendChild(cell);
    }
    body.appendChild(row);
  }
}

for (const name of ["start", "pause", "resume", "step", "stop"]) {
  $(`cell-${name}`).addEventListener("click", () => act(`cell ${name}`, () =>
    call("POST", `/cell/${name}`)));
}

/** @param {RecordRow[]} rows */
function showEvents(rows) {
  const list = $("events");
  for (const row of rows) {
    const item = document.createElement("li");
    const when = new Date(row.t * 1000).toLocaleTimeString();
    item.textContent = `${when} ${row.kind} (${row.source}): ${row.message}`;
    list.prepend(item);
  }
  while (list.children.length > 50) list.lastChild.remove();
}

// -- the connection: loud when lost, back by itself -----------------------------------------
const SILENT_MS = 1000; // the state topic comes at 10 Hz: a second of silence is a lost link
let lastMessage = 0;
/** @type {boolean | null} null until the first message or the first loss */
let online = null;
let retryMs = 500;

/** Online: values live, controls as their own state says. Offline: a banner over the page,
 * values greyed and blanked, every control but the e-stop disabled.
 * @param {boolean} now */
function setOnline(now) {
  if (now === online) return;
  online = now;
  document.body.classList.toggle("offline", !now);
  $("offline").hidden = now;
  if (!now) $("offline").dataset.since = String(Date.now());
  for (const button of document.querySelectorAll("#app button")) {
    const b = /** @type {HTMLButtonElement} */ (button);
    if (!now) {
      b.dataset.wasDisabled = String(b.disabled);
      b.disabled = true;
    } else if (b.dataset.wasDisabled !== undefined) {
      b.disabled = b.dataset.wasDisabled === "true";
      delete b.dataset.wasDisabled;
    }
  }
  if (!now) {
    stopJog(false);
    for (const id of ["lifecycle", "controller", "lease"]) $(id).textContent = "-";
    $("link").textContent = "dashboard disconnected";
  }
}

setInterval(() => {
  if (online && Date.now() - lastMessage > SILENT_MS) {
    setOnline(false); // open but silent: as good as lost
    if (socket) socket.close();
  }
}, 250);

function connect() {
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  const ws = new WebSocket(`${scheme}://${location.host}${API}/telemetry?token=${token}`);
  socket = ws;
  ws.onopen = () => ws.send(JSON.stringify({ subscribe: ["state", "cell", "events"],
    rate_hz: 10 }));
  ws.onmessage = (event) => {
    lastMessage = Date.now();
    retryMs = 500;
    setOnline(true);
    const message = JSON.parse(event.data);
    if (message.topic === "state") showState(message.data);
    if (message.topic === "cell") showCell(message.data);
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

async function refreshLease() {
  try {
    /** @type {LeaseState} */
    const current = await call("GET", "/lease");
    $("lease").textContent = current.holder || "free";
  } catch { /* shown on the next try */ }
}

async function start() {
  try {
    await call("GET", "/robot");
  } catch (error) {
    sessionStorage.removeItem("armtwin-token");
    $("login").hidden = false;
    $("login-error").textContent = /** @type {Error} */ (error).message;
    return;
  }
  $("login").hidden = true;
  $("app").hidden = false;
  buildJoints();
  connect();
  call("GET", "/cell").then(showCell).catch(() => {});
  setInterval(refreshLease, 1000);
  /** @type {ViewLink} */
  const view = await call("GET", "/view");
  // the view sits behind the same token: the first load sets it as its cookie
  $("view").src = `${view.url}?token=${encodeURIComponent(token)}`;
}

$("estop").addEventListener("click", () => act("e-stop", () => call("POST", "/motion/estop")));
window.addEventListener("keydown", (e) => {
  if (e.key === "Escape") act("e-stop", () => call("POST", "/motion/estop"));
});
$("take").addEventListener("click", () => act("take control", takeControl));
$("enable").addEventListener("click", () => act("enable", () => call("POST", "/motion/enable")));
$("stop").addEventListener("click", () => act("stop", () => call("POST", "/motion/stop")));
$("reset").addEventListener("click", () => act("reset", () => call("POST", "/motion/reset")));
$("speed").addEventListener("input", () => {
  $("speed-value").textContent = Number($("speed").value).toFixed(2);
});
$("cart-speed").addEventListener("input", () => {
  $("cart-speed-value").textContent = $("cart-speed").value;
});
$("login-form").addEventListener("submit", (e) => {
  e.preventDefault();
  token = $("token").value.trim();
  sessionStorage.setItem("armtwin-token", token);
  start();
});

const fromUrl = new URLSearchParams(location.search).get("token");
if (fromUrl) {
  sessionStorage.setItem("armtwin-token", fromUrl);
  history.replaceState(null, "", location.pathname); // the token leaves the URL
}
token = sessionStorage.getItem("armtwin-token");
if (token) start(); else $("login").hidden = false;
