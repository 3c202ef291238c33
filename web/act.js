// @ts-check
// The page's one message line: what a click did, or why it did not, in operator words.

import { operatorWords } from "./rest.js";

/** @param {string} text @param {boolean} [error] */
export function say(text, error = false) {
  const line = /** @type {HTMLElement} */ (document.getElementById("message"));
  line.textContent = text;
  line.className = error ? "message error" : "message";
}

/** Run an operator's action and say how it went.
 * @param {string} what
 * @param {() => Promise<unknown>} fn */
export async function act(what, fn) {
  try {
    await fn();
    say(`${what}: done`);
  } catch (error) {
    say(`${what}: ${operatorWords(error)}`, true);
  }
}
