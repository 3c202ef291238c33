// @ts-check
// Times of day as the page shows them everywhere (the alarm list, the event log, the
// replay): 24-hour HH:MM:SS on the browser's local clock, whatever its locale.

const two = (/** @type {number} */ n) => String(n).padStart(2, "0");

/** @param {number} t wall-clock epoch s @param {boolean} [tenths] with a tenth of a second */
export function clockTime(t, tenths = false) {
  const d = new Date(t * 1000);
  const text = `${two(d.getHours())}:${two(d.getMinutes())}:${two(d.getSeconds())}`;
  return tenths ? `${text}.${Math.floor((t * 10) % 10)}` : text;
}
