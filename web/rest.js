// @ts-check
// The REST API as the page calls it: the token (this tab's sessionStorage), the control
// lease's id once taken, errors with the problem's status and state, and the words an
// operator reads for them (never an API path).

export const API = "/api/v1";

/** What this tab holds: its token, and the lease's id while it has control. */
export const session = {
  /** @type {string | null} */ token: null,
  /** @type {string | null} */ lease: null,
};

/** A refused request: the problem's detail, HTTP status and state ("leased", "fault"...). */
export class ApiError extends Error {
  /**
   * @param {string} message
   * @param {number} status
   * @param {string | null} state
   */
  constructor(message, status, state) {
    super(message);
    this.status = status;
    this.state = state;
  }
}

/** A REST call; resolves with the response's JSON (null for 204), throws an ApiError.
 * @param {string} method
 * @param {string} path
 * @param {object} [body]
 * @returns {Promise<any>} */
export async function call(method, path, body) {
  /** @type {Record<string, string>} */
  const headers = { Authorization: `Bearer ${session.token}` };
  if (session.lease) headers["X-Lease"] = session.lease;
  if (body !== undefined) headers["Content-Type"] = "application/json";
  const response = await fetch(API + path, {
    method, headers, body: body === undefined ? undefined : JSON.stringify(body),
  });
  const data = response.status === 204 ? null : await response.json().catch(() => null);
  if (!response.ok) {
    throw new ApiError(data && data.detail ? String(data.detail) : response.statusText,
      response.status, data && data.state ? String(data.state) : null);
  }
  return data;
}

/** What went wrong, in an operator's words: control first, never a route.
 * @param {unknown} error
 * @returns {string} */
export function operatorWords(error) {
  if (!(error instanceof ApiError)) {
    return error instanceof TypeError ? "the server cannot be reached" : String(error);
  }
  if (error.state === "leased" || /lease/.test(error.message)) {
    const holder = /held by '([^']+)'/.exec(error.message);
    return holder ? `${holder[1]} has control of the arm: wait, or ask them to release it`
      : "take control first";
  }
  if (error.status === 401) return "log in again (the token is not accepted)";
  if (error.status === 403) return "your token's role may not do this";
  // a detail may name a route for an integrator: the operator does not need it
  return error.message.replace(/\s*\((?:POST|GET|PUT|DELETE) \/api[^)]*\)/g, "");
}
