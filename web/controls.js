// @ts-check
// Which controls may be used now, and why not: a button is enabled only when its action is
// allowed in the state the page knows (the server checks again), and a disabled one says
// why on hover. The E-STOP is never gated.

import { live, unacknowledged, unacknowledgedStopping } from "./live.js";

const UNDER_WAY = ["moving", "jogging", "homing"];
/** stopping faults that only a motion removes: a relief jog frees them (twin/sync/relief.py) */
const RELIEVABLE = ["OVERFORCE"];

/** Why each control may not be used now ("" when it may), by element id (jog buttons under
 * "jog").
 * @returns {Record<string, string>} */
export function reasons() {
  const s = live.state;
  const c = live.cell;
  /** @type {Record<string, string>} */
  const why = {};
  const ids = ["take", "enable", "home", "stop", "reset", "jog", "plan", "execute", "cell-start",
    "cell-pause", "cell-resume", "cell-step", "cell-stop", "ack-all", "teach", "mode-manual",
    "mode-auto", "replay-load"];
  if (!live.online || s === null) {
    for (const id of ids) why[id] = "disconnected from the twin";
    return why;
  }
  const life = s.lifecycle;
  // under way: commanded to move, or measured moving with the drives on whatever was
  // commanded (a brake's last millimetres, a fault's brake, an arm pushed): Stop is never
  // disabled while anything moves
  const moving = UNDER_WAY.includes(life) || (s.moving && ["enabled", "fault"].includes(life));
  const control = live.inControl ? "" : "take control first";
  // manual motion needs the cell stopped: the sequencer owns the arm otherwise
  const cellOwns = c !== null && c.run_state !== "stopped"
    ? `the cell has the arm (${c.run_state}): stop the cell first` : "";
  // the operating mode: manual motion in manual, the cell's runs in auto
  const inAuto = live.mode === "auto" ? "auto mode: switch to Manual first" : "";
  const inManual = live.mode === "manual" ? "manual mode: switch to Auto first" : "";
  for (const to of /** @type {const} */ (["manual", "auto"])) {
    why[`mode-${to}`] = control || (live.mode === to ? `the mode is ${to}`
      : c !== null && c.run_state !== "stopped" ? `the cell is ${c.run_state}: stop it first`
        : moving ? "the arm is moving: stop it first" : "");
  }
  // (a lease of this page's own token, from before a reload or in another tab, is taken
  // back: the server gives it to the same token without a takeover)
  why.take = live.inControl ? "you have control"
    : live.holder && !live.holderIsYou ? `${live.holder} has control of the arm` : "";
  why.enable = control || (life === "connected" ? ""
    : life === "disconnected" ? "the controller does not answer"
      : ["estop", "fault"].includes(life) ? "acknowledge the alarms and press Reset first"
        : "the drives are on");
  why.home = control || cellOwns || (life === "enabled" ? ""
    : life === "connected" ? "press Enable first" : `the arm is ${life}`);
  why.stop = moving ? "" : "nothing is moving";
  why.reset = control || (!["estop", "fault"].includes(life) ? "nothing to reset"
    : unacknowledgedStopping().length ? "acknowledge the alarms first"
      : s.estop_button ? "release the e-stop button first" : "");
  // a relief jog is allowed in a fault: that is how an arm pressing on something is freed
  // (twin/sync/relief.py: every stopping fault acknowledged, only OVERFORCE still active)
  why.jog = control || cellOwns || inAuto || (life === "fault" ? relief()
    : ["enabled", "jogging"].includes(life) ? ""
      : life === "connected" ? "press Enable first" : `the arm is ${life}`);
  why.plan = "";
  why["replay-load"] = ""; // (the record is the server's: offline, nothing to load)
  why.teach = ""; // (nothing moves: no control needed; the operator role is the server's)
  const plan = live.plan;
  const newest = s.motion ? s.motion.id : 0;
  why.execute = plan === null ? "plan a move first"
    : !plan.fromCurrent ? "this plan does not start where the arm is: plan from current"
      : plan.after !== newest ? "the arm moved since: plan again from here"
        : control || cellOwns || inAuto || (life === "enabled" ? "" : life === "connected"
          ? "press Enable first" : `the arm is ${life}`);
  const mode = c ? c.run_state : "stopped";
  why["cell-start"] = control || (mode !== "stopped" ? `the cell is ${mode}`
    : ["estop", "fault"].includes(life) ? "acknowledge the alarms and press Reset first"
      : life === "disconnected" ? "the controller does not answer"
        : moving ? "the arm is moving: stop it first"
          : s.suction || s.holding ? "the cup holds a piece: set it down and switch the " +
            "suction off first"
            : life === "homing" ? "the arm is homing"
              : !s.homed.every(Boolean) ? "the arm is not homed: press Home first" : inManual);
  why["cell-pause"] = ["running", "stopping"].includes(mode) ? "" : `the cell is ${mode}`;
  why["cell-resume"] = control || (mode === "paused" ? inManual : "the cell is not paused");
  why["cell-step"] = control || (mode === "paused" ? inManual
    : "single steps are taken while paused");
  why["cell-stop"] = ["running", "paused"].includes(mode) ? ""
    : mode === "operator" ? "answer the cell's prompt first" : `the cell is ${mode}`;
  why["ack-all"] = unacknowledged().length ? "" : "no alarm to acknowledge";
  return why;
}

/** Why a relief jog may not run in this fault ("" when it may), as the server judges it. */
function relief() {
  const stopping = live.faults.filter((f) => f.stop_category !== null);
  const others = stopping.filter((f) => f.condition_active && !RELIEVABLE.includes(f.code));
  return stopping.some((f) => !f.acknowledged) ? "acknowledge the alarms first"
    : others.length ? `${others.map((f) => f.code).join(", ")} must clear first, then Reset`
      : stopping.some((f) => f.condition_active) ? ""
        : "nothing to relieve: press Reset";
}

/** Enable or disable every gated control, with the reason as its tooltip. */
export function applyControls() {
  const why = reasons();
  for (const [id, reason] of Object.entries(why)) {
    const targets = id === "jog" ? [...document.querySelectorAll("button.jog")]
      : [document.getElementById(id)];
    for (const target of targets) {
      const button = /** @type {HTMLButtonElement | null} */ (target);
      if (button === null) continue;
      // (set only when changed: this runs on every state frame, 10 a second)
      const off = reason !== "";
      const title = off ? `Not now: ${reason}` : (button.dataset.hint || "");
      if (button.disabled !== off) button.disabled = off;
      if (button.title !== title) button.title = title;
    }
  }
}
