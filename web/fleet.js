// The fleet page: every edge node the fleet's host application knows (server/fleet/),
// pushed over /api/fleet/ws at each change. A value the host does not know to be live
// (its node offline, its device dead, its server's telemetry lost, not yet reborn after a
// reconnect) is shown greyed, never as live.

const COLUMNS = ["run_state", "packml", "mode", "picks_per_minute", "placed", "oee",
  "alarms", "link"];

/** @param {string} id */
const byId = (id) => /** @type {HTMLElement} */ (document.getElementById(id));

/** @param {string} key @param {any} value */
function shown(key, value) {
  if (value === null || value === undefined) return "-";
  if (key === "picks_per_minute") return Number(value).toFixed(1);
  if (key === "oee") return `${(100 * Number(value)).toFixed(1)} %`;
  if (key === "link") return value ? "up" : "down";
  if (key === "alarms") return value === "" ? "none" : String(value);
  return String(value);
}

/** @param {any} node */
function nodeState(node) {
  if (!node.online) return `offline since ${new Date(node.since_ms).toLocaleTimeString()}`;
  if (!node.live) return "online, values stale";
  return node.e_stop ? "E-STOP" : "online";
}

/** @param {any} fleet */
function render(fleet) {
  byId("broker").textContent = fleet.connected ? "connected" : "lost";
  byId("online").textContent = `${fleet.online} of ${fleet.nodes.length}`;
  byId("host").textContent = fleet.host;
  const body = /** @type {HTMLTableSectionElement} */ (
    document.querySelector("#cells tbody"));
  const rows = fleet.nodes.map((/** @type {any} */ node) => {
    const row = document.createElement("tr");
    row.dataset.cell = `${node.group}/${node.node}`;
    row.dataset.state = !node.online ? "offline" : node.live ? "live" : "stale";
    if (node.alarms) row.dataset.alarm = "yes";
    const cells = [`${node.group}/${node.node}`, nodeState(node)];
    for (const key of COLUMNS) cells.push(shown(key, node[key]));
    for (const [i, text] of cells.entries()) {
      const cell = document.createElement("td");
      cell.textContent = text;
      if (i >= 2 && node.stale.includes(COLUMNS[i - 2])) cell.className = "stale";
      row.append(cell);
    }
    const link = document.createElement("td");
    if (node.dashboard) {
      const anchor = document.createElement("a");
      anchor.href = node.dashboard;
      anchor.textContent = "open";
      link.append(anchor);
    }
    row.append(link);
    return row;
  });
  body.replaceChildren(...rows);
  byId("empty").hidden = fleet.nodes.length > 0;
}

function connect() {
  const token = new URLSearchParams(location.search).get("token"); // (the page's, if set)
  const query = token ? `?token=${encodeURIComponent(token)}` : "";
  const socket = new WebSocket(`${location.origin.replace("http", "ws")}/api/fleet/ws${query}`);
  socket.onmessage = (event) => {
    byId("offline").hidden = true;
    render(JSON.parse(event.data));
  };
  socket.onclose = () => {
    byId("offline").hidden = false;
    setTimeout(connect, 1000);
  };
}

connect();
