// @ts-check
// Hold-to-run jogging: a button held (or an arrow key / PageUp / PageDown) renews the jog
// every JOG_RENEW_MS; release, leaving the button, blur or a lost page stop it.
// Release always wins: renewals and the stop go out one after the other on one chain, so a
// renewal still in flight when the button is let go is answered before the stop is sent,
// and the server can never take it after the stop (and jog on for its deadman). On a link
// slower than the 200 ms deadman the renewals then fall behind and the jog stops: safe.

import { say } from "./act.js";
import { call, operatorWords } from "./rest.js";

export const JOINTS = ["j1", "j2", "j3", "j4"];
const JOG_RENEW_MS = 100; // well inside the 200 ms deadman

/** @type {ReturnType<typeof setInterval> | null} */
let jogTimer = null;
/** @type {Promise<unknown>} */
let jogChain = Promise.resolve();
let jogHeld = 0; // the hold's number: a renewal queued for an earlier hold is dropped
/** @type {string | null} */
let heldKey = null;

/** @param {() => Promise<unknown>} request */
function onJogChain(request) {
  jogChain = jogChain.then(request, request);
  return jogChain;
}

/** This hold's id, which its renewals and its stop name: the server refuses a renewal of a
 * hold it was told to stop (ordering stop after renew on its side too). */
let holdId = "";

/** @param {string} mode @param {number[]} velocity */
function startJog(mode, velocity) {
  stopJog(false);
  const hold = ++jogHeld;
  holdId = crypto.randomUUID();
  const body = { mode, velocity, hold: holdId };
  const renew = () => onJogChain(() => hold !== jogHeld ? Promise.resolve()
    : call("POST", "/motion/jog", body))
    .catch((error) => {
      if (hold !== jogHeld) return; // a renewal of a hold released already: refused, rightly
      say(`jog: ${operatorWords(error)}`, true);
      stopJog(true);
    });
  renew();
  jogTimer = setInterval(renew, JOG_RENEW_MS);
}

/** Stop jogging; `send` false when the page cannot reach the server anyway. */
export function stopJog(send = true) {
  if (jogTimer === null) return;
  clearInterval(jogTimer);
  jogTimer = null;
  jogHeld++; // renewals still queued for this hold are dropped
  const path = `/motion/stop?hold=${encodeURIComponent(holdId)}`;
  if (send) onJogChain(() => call("POST", path)).catch(() => {});
}

const byId = (id) => /** @type {HTMLInputElement} */ (document.getElementById(id));

/** @param {number} index @param {number} sign */
function cartesian(index, sign) {
  const speed = Number(byId("cart-speed").value) / 1000; // m/s
  return [0, 1, 2].map((k) => (k === index ? sign * speed : 0));
}

/** @param {HTMLButtonElement} button @param {() => [string, number[]]} command */
function holdToRun(button, command) {
  button.addEventListener("pointerdown", (e) => {
    if (button.disabled) return;
    button.setPointerCapture(e.pointerId);
    startJog(...command());
  });
  for (const end of ["pointerup", "pointercancel", "lostpointercapture"]) {
    button.addEventListener(end, () => stopJog());
  }
}

/** @param {string} id @param {string} text @param {() => [string, number[]]} command */
function jogButton(id, text, command) {
  const button = document.createElement("button");
  button.className = "jog";
  button.id = id;
  button.textContent = text;
  holdToRun(button, command);
  return button;
}

/** The joint table's jog buttons and the Cartesian ones, the keys, the blur. */
export function setupJog() {
  const body = /** @type {HTMLElement} */ (document.querySelector("#joints tbody"));
  JOINTS.forEach((name, i) => {
    const row = document.createElement("tr");
    row.innerHTML = `<td>${name}</td><td id="q${i}">-</td><td></td>`;
    for (const sign of [-1, 1]) {
      /** @type {HTMLElement} */ (row.lastChild).appendChild(jogButton(
        `jog-${name}-${sign > 0 ? "plus" : "minus"}`, sign > 0 ? "+" : "−", () => {
          const speed = Number(byId("speed").value);
          return ["joint", JOINTS.map((_, k) => (k === i ? sign * speed : 0))];
        }));
    }
    body.appendChild(row);
  });
  /** @type {[string, number][]} */
  const axes = [["x", 0], ["y", 1], ["z", 2]];
  for (const [axis, index] of axes) {
    for (const sign of [-1, 1]) {
      /** @type {HTMLElement} */ (document.getElementById("cartesian")).appendChild(jogButton(
        `jog-${axis}-${sign > 0 ? "plus" : "minus"}`, `${axis}${sign > 0 ? "+" : "−"}`,
        () => ["cartesian", cartesian(index, sign)]));
    }
  }
  window.addEventListener("blur", () => stopJog());
  // keyboard jogging, hold-to-run as well: the key's release (or blur) stops it
  /** @type {Record<string, [number, number]>} */
  const keys = { ArrowLeft: [0, -1], ArrowRight: [0, 1], ArrowDown: [1, -1], ArrowUp: [1, 1],
    PageDown: [2, -1], PageUp: [2, 1] };
  window.addEventListener("keydown", (e) => {
    const allowed = !/** @type {HTMLButtonElement} */ (document.getElementById("jog-x-plus"))
      .disabled;
    if (!(e.key in keys) || e.repeat || byId("app").hidden || !allowed) return;
    e.preventDefault();
    heldKey = e.key;
    startJog("cartesian", cartesian(...keys[e.key]));
  });
  window.addEventListener("keyup", (e) => {
    if (e.key === heldKey) {
      heldKey = null;
      stopJog();
    }
  });
  byId("speed").addEventListener("input", () => {
    byId("speed-value").textContent = Number(byId("speed").value).toFixed(2);
  });
  byId("cart-speed").addEventListener("input", () => {
    byId("cart-speed-value").textContent = byId("cart-speed").value;
  });
}
