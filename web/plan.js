// @ts-check
// Planning from the current state (or a named pose, joints, a point: a preview) to a point,
// a named pose or joints; the plan shown in plots.js; Execute runs a plan that starts where
// the arm is, and its execution is traced over the plan.

import { act } from "./act.js";
import { call } from "./rest.js";
import { changed, live } from "./live.js";
import { showPlan, tracing } from "./plots.js";

/** @typedef {import("./api").components["schemas"]} Schemas */
/** @typedef {Schemas["PlanSummary"]} PlanSummary */

const byId = (id) => /** @type {HTMLInputElement} */ (document.getElementById(id));
/** @param {string} text */
const numbers = (text) => text.split(",").map((v) => Number(v.trim()));

/** @param {string} kind @param {string} text */
function endpoint(kind, text) {
  if (kind === "current") return { current: true };
  if (kind === "pose") return { pose: text.trim() };
  return { [kind]: numbers(text) };
}

async function plan() {
  const goalKind = byId("goal-kind").value;
  const goal = goalKind === "point"
    ? { point: ["goal-x", "goal-y", "goal-z"].map((id) => Number(byId(id).value)) }
    : endpoint(goalKind, byId("goal-pose").value);
  const start = endpoint(byId("start-kind").value, byId("start-value").value);
  const duration = byId("duration").value.trim();
  const body = { kind: byId("plan-kind").value, start, goal, profile: byId("profile").value,
    timing: byId("timing").value, duration: duration ? Number(duration) : null };
  /** @type {PlanSummary} */
  const planned = await call("POST", "/trajectories", body);
  const motion = live.state && live.state.motion ? live.state.motion.id : 0;
  live.plan = { id: planned.id, fromCurrent: "current" in start, after: motion };
  byId("plan-info").textContent =
    `#${planned.id} ${planned.kind} ${planned.profile ?? planned.timing}, ` +
    `${planned.duration.toFixed(3)} s`;
  changed();
  showPlan(await call("GET", `/trajectories/${planned.id}`));
}

/** The named poses (the model's and the taught ones) for the pose fields and the list. */
export async function refreshPoses() {
  /** @type {Schemas["Pose"][]} */
  const poses = await call("GET", "/poses").catch(() => []);
  const list = /** @type {HTMLElement} */ (document.getElementById("pose-names"));
  list.innerHTML = "";
  for (const pose of poses) {
    const option = document.createElement("option");
    option.value = pose.name;
    list.appendChild(option);
  }
  /** @type {HTMLElement} */ (document.getElementById("pose-list")).textContent =
    poses.map((p) => p.source === "taught" ? `${p.name} (taught by ${p.taught_by})` : p.name)
      .join(", ") || "-";
}

/** Teach the named pose where the arm holds now (nothing moves). */
async function teach() {
  const name = byId("pose-name").value.trim();
  if (!name) throw new Error("name the pose first");
  await call("PUT", `/poses/${encodeURIComponent(name)}`);
  await refreshPoses();
}

export function setupPlan() {
  byId("teach").addEventListener("click", () => act("teach pose", teach));
  byId("goal-kind").addEventListener("change", () => {
    const point = byId("goal-kind").value === "point";
    byId("goal-pose").hidden = point;
    byId("goal-pose").value = byId("goal-kind").value === "pose" ? "home"
      : "0, 1.2, -1.6, -1.1708";
    for (const id of ["goal-x", "goal-y", "goal-z"]) byId(id).hidden = !point;
  });
  byId("start-kind").addEventListener("change", () => {
    byId("start-value").hidden = byId("start-kind").value === "current";
  });
  byId("plan-form").addEventListener("submit", (e) => {
    e.preventDefault();
    act("plan", plan);
  });
  byId("execute").addEventListener("click", () => act("execute", async () => {
    if (live.plan === null) return;
    const started = await call("POST", "/motion/execute", { plan_id: live.plan.id });
    tracing(started.result); // its measured joints go over the plan's
    live.plan = null; // a plan starts where the arm was: plan again from here
    changed();
  }));
}
