// @ts-check
// The state banner, stack-light style: one line saying what the twin and the cell are doing,
// in words and one colour, and the next action in words. ISA-101: grey while all is normal,
// colour only when something needs the operator.

import { live, unacknowledged, unacknowledgedStopping } from "./live.js";

/** @typedef {"normal" | "running" | "attention" | "alarm" | "offline"} Level */

/** The banner for what the page knows now: level (its colour), title and next action.
 * @returns {{ level: Level, title: string, action: string }} */
export function banner() {
  const s = live.state;
  const c = live.cell;
  const control = live.inControl ? "" : "Take control, then ";
  const lower = (text) => (control ? text : text[0].toUpperCase() + text.slice(1));
  if (!live.loggedIn) {
    return { level: "normal", title: "LOG IN",
      action: "Log in with your token to see and command the twin." };
  }
  if (live.online === null) {
    return { level: "normal", title: "CONNECTING", action: "Connecting to the twin..." };
  }
  if (!live.online || s === null) {
    return { level: "offline", title: "DISCONNECTED",
      action: "This page has lost the twin: what it shows is out of date. It reconnects by " +
        "itself; check the server and the network." };
  }
  const alarms = unacknowledgedStopping();
  if (s.lifecycle === "estop") {
    const steps = [s.estop_button ? "release the e-stop button" : "",
      alarms.length ? "acknowledge the alarms" : "", "press Reset"].filter(Boolean);
    return { level: "alarm", title: "EMERGENCY STOP",
      action: control + lower(steps.join(", then ")) + "." };
  }
  if (s.lifecycle === "fault") {
    const active = live.faults.filter((f) => f.condition_active && f.acknowledged);
    const steps = [alarms.length ? "acknowledge the alarms" : "",
      active.length ? `clear the cause (${active.map((f) => f.code).join(", ")})` : "",
      "press Reset"].filter(Boolean);
    return { level: "alarm", title: `FAULT: ${(alarms[0] || live.faults[0] || { code: "" }).code}`,
      action: control + lower(steps.join(", then ")) + "." };
  }
  if (c && c.prompt) {
    return { level: "attention", title: "CELL WAITS FOR THE OPERATOR",
      action: `Answer the cell's prompt: ${c.prompt.message}` };
  }
  if (s.lifecycle === "disconnected") {
    return { level: "attention", title: "NO CONTROLLER",
      action: "The controller does not answer: check its power and the serial cable." };
  }
  if (c && c.run_state === "paused") {
    return { level: "attention", title: "CELL PAUSED",
      action: "Press Resume to go on, Step for one phase, or Stop at end of cycle." };
  }
  if (c && (c.run_state === "running" || c.run_state === "stopping")) {
    const piece = c.piece ? `piece ${c.piece.id}` : "waiting for a piece";
    return { level: "running", title: c.run_state === "running" ? "CELL RUNNING" : "CELL STOPPING",
      action: `${piece}, ${c.phase.replace("_", " ")}. Pause or Stop at end of cycle to ` +
        "take the arm back." };
  }
  if (s.lifecycle === "homing") {
    return { level: "running", title: "HOMING",
      action: "Each joint finds its limit switch, j4 first. Stop ends it; E-STOP in danger." };
  }
  if (s.lifecycle === "moving" || s.lifecycle === "jogging" ||
    (s.lifecycle === "enabled" && s.moving)) {
    // (measured moving while enabled: a brake's end, an arm pushed: never READY then)
    const what = s.lifecycle === "jogging" ? "JOGGING" : s.lifecycle !== "moving" ? "MOVING"
      : `MOVING${s.motion ? ` #${s.motion.id}` : ""}`;
    return { level: "running", title: what, action: "Stop halts the arm; E-STOP in danger." };
  }
  if (alarms.length) {
    return { level: "attention", title: `ALARM: ${alarms[0].code}`,
      action: "Acknowledge the alarm." };
  }
  if (s.lifecycle === "connected") {
    return { level: "normal", title: "DRIVES OFF",
      action: live.inControl ? (live.mode === "auto"
        ? "Press Enable, or Start the cell (auto mode)."
        : "Press Enable to power the drives (manual mode).")
        : otherHolder() };
  }
  if (!s.homed.every(Boolean)) {
    return { level: "attention", title: "NOT HOMED",
      action: live.inControl ? "Press Home: the joints' angles are not known until each " +
        "finds its switch, and the cell does not start before." : otherHolder() };
  }
  return { level: "normal", title: "READY",
    action: live.inControl ? (live.mode === "auto" ? "Start the cell (auto mode)."
      : "Plan a move or jog (manual mode).")
      : otherHolder() };
}

/** Who has control when this page has not: another operator, or this page's own token
 * (another tab, or this one before a reload: taking control takes it back). */
function otherHolder() {
  return !live.holder ? "Take control to command the arm."
    : live.holderIsYou ? "Your token holds control in another page: Take control here."
      : `${live.holder} has control of the arm.`;
}

/** Show the banner (#state-banner). */
export function showBanner() {
  const { level, title, action } = banner();
  const element = /** @type {HTMLElement} */ (document.getElementById("state-banner"));
  const [titled, said] = /** @type {HTMLElement[]} */ (
    [element.querySelector(".title"), element.querySelector(".action")]);
  if (element.dataset.level !== level) element.dataset.level = level;
  if (titled.textContent !== title) titled.textContent = title; // (every state frame)
  if (said.textContent !== action) said.textContent = action;
}
