// @ts-check
// What the page knows of the twin, the cell and its own control, in one place: the panels
// read it, and every change calls the listeners (the banner and the controls' gating).

/** @typedef {import("./api").components["schemas"]} Schemas */
/** @typedef {Omit<Schemas["TwinState"], "session">} TwinState the telemetry's state topic */
/** @typedef {Schemas["CellState"]} CellState */
/** @typedef {Schemas["Fault"]} Fault */

export const live = {
  /** the token was accepted (the login form is gone) */
  loggedIn: false,
  /** @type {boolean | null} null until the first message or the first loss */
  online: null,
  /** @type {TwinState | null} */
  state: null,
  /** @type {CellState | null} */
  cell: null,
  /** @type {Fault[]} the faults topic's latest list */
  faults: [],
  /** @type {string | null} who holds the control lease (null: free) */
  holder: null,
  /** the lease is held with this page's own token (another page of it, or this one before
   * a reload): taking control takes it back */
  holderIsYou: false,
  /** this tab holds the lease */
  inControl: false,
  /** @type {"manual" | "auto" | null} the operating mode: who owns the arm (null: unknown) */
  mode: null,
  /** @type {{ id: number, fromCurrent: boolean, after: number } | null} the plan on show,
   * and the motion id that was the newest when it was made (a motion since: it is stale) */
  plan: null,
};

/** @type {(() => void)[]} */
const listeners = [];

/** @param {() => void} listener */
export function onChange(listener) {
  listeners.push(listener);
}

export function changed() {
  for (const listener of listeners) listener();
}

const SEVERITY = { critical: 4, error: 3, warning: 2, advisory: 1, info: 0 };

/** The alarms not acknowledged yet, the most severe first, the newest first among equals
 * (the banner shows the first: an error before a warning raised after it). */
export function unacknowledged() {
  return live.faults.filter((f) => !f.acknowledged)
    .sort((a, b) => SEVERITY[b.severity] - SEVERITY[a.severity] || b.last_time - a.last_time);
}

/** The unacknowledged alarms a reset waits for: every one but the advisories (a wearing
 * part's: they stop nothing and never stand in a reset's way, as the server has it). */
export function unacknowledgedStopping() {
  return unacknowledged().filter((f) => f.severity !== "advisory" && f.severity !== "info");
}
