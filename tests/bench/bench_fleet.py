"""Benchmark: the fleet (`armtwin fleet`) with real armtwin cells (`--cells`, 3) and 100
simulated Sparkplug B edge nodes on one broker (Debian's mosquitto), the broker restarted
mid-run; and the first cell's e-stop beside it. (On the floor each cell has its PC: three
whole twins on this machine's two cores overload it, and their loops say so with LOOP_SLOW;
`--cells 1` measures the e-stop beside the fleet on a machine the cell has to itself.)

The simulated nodes (a process of their own, paho-mqtt clients: NBIRTH and two DBIRTHs at
each connection and on a rebirth NCMD, with bdSeq one more each session, DDATA of a counter
every 1 s a node, the NDEATH as the will) and the fleet's page feed (its WebSocket,
/api/fleet/ws, what the page renders) are timed on the same wall clock:
- birth to the page: a node's NBIRTH sent -> the page first shows it live;
- data to the page: a DDATA sent -> the page first shows its value (p50 / p99 / max);
- the broker restarted (stopped, 2 s, started): the time until the page shows no cell live,
  the time from the broker's return until every one of the 101 is live again, any shown
  live while the fleet's broker session was down (must be none), any not live at the end
  (stuck: must be none);
- the cell's e-stop (REST call -> the controller in ESTOP, bench_estop's trials) with
  the cell on the broker, idle, then with the 100 nodes publishing and the broker
  restarted during the row. Target: p99 <= 20 ms.

Run: `.venv/bin/python tests/bench/bench_fleet.py [--quick] [--cells N]` (bounded: ~3 min).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import multiprocessing
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from multiprocessing.synchronize import Event as EventType
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from tests.bench.bench_estop import Emulator, row, trials
from tests.bench.table import print_table
from tests.broker import Broker
from tests.served import free_port, serve_for_tests

TOKEN = "bench-admin-token-0123456789abcdef"
GROUP = "bench"
SIMULATED = 100


def simulated_nodes(port: int, count: int, seconds: float, stop: EventType,
                    out: multiprocessing.Queue) -> None:
    """`count` edge nodes until `stop` (at most `seconds`); puts (births, data):
    {"node/bdseq": first sent}, {"node/k": sent}, wall-clock s."""
    import paho.mqtt.client as mqtt
    from paho.mqtt.enums import CallbackAPIVersion

    from server.sparkplug.payload import BOOLEAN, DOUBLE, INT64, Payload, add_metric, now_ms

    births: dict[str, float] = {}
    data: dict[str, float] = {}

    class Node:
        def __init__(self, name: str) -> None:
            self.name, self.bdseq, self.seq, self.k = name, -1, 0, 0
            self.lock = threading.Lock()
            self.client = mqtt.Client(CallbackAPIVersion.VERSION2, client_id=f"sim-{name}")
            self.client.username_pw_set("cell", "cell-secret")
            self.client.reconnect_delay_set(1, 2)
            self.client.on_connect = lambda *_: self.connected()
            self.client.on_message = lambda _client, _data, message: self.command(message)
            self.client.on_disconnect = lambda *_: self.will()
            self.will()
            self.client.connect_async("127.0.0.1", port, keepalive=10)
            self.client.loop_start()

        def will(self) -> None:
            self.bdseq = (self.bdseq + 1) % 256
            death = Payload(timestamp=now_ms())
            add_metric(death, "bdSeq", INT64, self.bdseq, death.timestamp)
            self.client.will_set(self.topic("NDEATH"), death.SerializeToString(), qos=1)

        def topic(self, kind: str, device: str | None = None) -> str:
            return f"spBv1.0/{GROUP}/{kind}/{self.name}" + (f"/{device}" if device else "")

        def send(self, kind: str, metrics: dict, device: str | None = None) -> None:
            payload = Payload(timestamp=now_ms(), seq=self.seq)
            self.seq = (self.seq + 1) % 256
            for name, (datatype, value) in metrics.items():
                add_metric(payload, name, datatype, value, payload.timestamp)
            self.client.publish(self.topic(kind, device), payload.SerializeToString(), qos=0)

        def connected(self) -> None:
            self.client.subscribe(self.topic("NCMD"), qos=1)
            self.birth()

        def command(self, message: mqtt.MQTTMessage) -> None:
            asked = Payload()
            asked.ParseFromString(message.payload)
            if any(m.name == "Node Control/Rebirth" and m.boolean_value for m in asked.metrics):
                self.birth()

        def birth(self) -> None:
            with self.lock:
                self.seq = 0
                births.setdefault(f"{self.name}/{self.bdseq}", time.time())
                self.send("NBIRTH", {"bdSeq": (INT64, self.bdseq),
                                     "Server/Connected": (BOOLEAN, True)})
                self.send("DBIRTH", {"Picks per Minute": (DOUBLE, float(self.k))}, "cell")
                self.send("DBIRTH", {"E-Stop": (BOOLEAN, False)}, "arm")

        def tick(self) -> None:
            with self.lock:
                if not self.client.is_connected():
                    return
                self.k += 1
                data[f"{self.name}/{self.k}"] = time.time()
                self.send("DDATA", {"Picks per Minute": (DOUBLE, float(self.k))}, "cell")

    nodes = [Node(f"sim-{i:03d}") for i in range(count)]
    end = time.monotonic() + seconds
    while time.monotonic() < end and not stop.is_set():
        started = time.monotonic()
        for node in nodes:  # (spread over the second: 100 messages a second in all)
            node.tick()
            time.sleep(max(0.0, started + (nodes.index(node) + 1) / count - time.monotonic()))
    for node in nodes:
        node.client.loop_stop()
        node.client.disconnect()
    out.put((births, data))


class Page:
    """The fleet page's feed, as it arrives: when each node was first seen live in each
    session, when each value was first seen, and what was live while the broker was down."""

    def __init__(self, url: str) -> None:
        self.live: dict[str, float] = {}  # "node/bdseq" -> first seen live
        self.values: dict[str, float] = {}  # "node/k" -> first seen
        self.frames: list[tuple[float, bool, int]] = []  # (time, connected, nodes live)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, args=(url,), daemon=True)
        self.thread.start()

    def _run(self, url: str) -> None:
        from websockets.sync.client import connect

        with connect(url, max_size=None) as socket:
            while not self.stop.is_set():
                try:
                    raw = socket.recv(timeout=0.5)
                except TimeoutError:
                    continue
                now, fleet = time.time(), json.loads(raw)
                live = 0
                for node in fleet["nodes"]:
                    if node["live"]:
                        live += 1
                        self.live.setdefault(f"{node['node']}/{node['bdseq']}", now)
                        if node["picks_per_minute"] is not None:
                            self.values.setdefault(
                                f"{node['node']}/{int(node['picks_per_minute'])}", now)
                self.frames.append((now, fleet["connected"], live))


def stats(values: list[float]) -> str:
    ordered = sorted(values)
    p99 = ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))]
    return (f"{statistics.median(ordered) * 1e3:.0f} / {p99 * 1e3:.0f} / "
            f"{ordered[-1] * 1e3:.0f} ms (n {len(ordered)})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="15 e-stop trials, not 40")
    parser.add_argument("--cells", type=int, default=3, choices=range(1, 6),
                        help="real armtwin cells (3)")
    args = parser.parse_args()
    count = args.cells
    n = 15 if args.quick else 40
    with tempfile.TemporaryDirectory() as folder, contextlib.ExitStack() as stack:
        root = Path(folder)
        broker = Broker(root)
        stack.callback(lambda: broker.process is not None and broker.process.poll() is None
                       and broker.stop())
        cells = []
        for i in range(count):
            data = root / f"cell-{i}"
            data.mkdir()
            (data / "mqtt.txt").write_text("cell\ncell-secret\n")
            served = serve_for_tests(data, TOKEN, "--lease-seconds", "60", "--mqtt-url",
                                     f"mqtt://127.0.0.1:{broker.port}", "--mqtt-credentials",
                                     str(data / "mqtt.txt"), "--sparkplug-group", GROUP,
                                     "--sparkplug-node", f"cell-{i}")
            cells.append(next(served))
            stack.callback(lambda served=served: next(served, None))
        (root / "host.txt").write_text("host\nhost-secret\n")
        port = free_port()
        fleet = subprocess.Popen(
            [sys.executable, "-m", "server.cli", "fleet", "--mqtt-url",
             f"mqtt://127.0.0.1:{broker.port}", "--mqtt-credentials", str(root / "host.txt"),
             "--port", str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
        stack.callback(fleet.terminate)
        while True:
            try:
                if len(httpx.get(f"http://127.0.0.1:{port}/api/fleet").json()["nodes"]) == count:
                    break
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        page = Page(f"ws://127.0.0.1:{port}/api/fleet/ws")
        base, _, data = cells[0]
        emulator = Emulator(data / "emulator" / "emulator.sock")
        with httpx.Client(base_url=f"{base}/api/v1", timeout=30,
                          headers={"Authorization": f"Bearer {TOKEN}"}) as api:
            trials(api, emulator, 3)  # (warmed, unmeasured)
            idle: Counter[str] = Counter()
            rows = [row(f"{count} cell(s) on the broker, idle", trials(api, emulator, n, idle), "")]
            spawn = multiprocessing.get_context("spawn")
            out: multiprocessing.Queue = spawn.Queue()
            stop, seconds = spawn.Event(), 300.0
            simulated = spawn.Process(target=simulated_nodes,
                                      args=(broker.port, SIMULATED, seconds, stop, out))
            simulated.start()
            time.sleep(10.0)  # every node born, data flowing
            restart: dict[str, float] = {}

            def restarted() -> None:
                time.sleep(5.0)
                restart["stop"] = time.time()
                broker.stop()
                time.sleep(2.0)
                broker.start()
                restart["start"] = time.time()

            restarter = threading.Thread(target=restarted)
            restarter.start()
            raised: Counter[str] = Counter()
            loaded = trials(api, emulator, n, raised)
            restarter.join()
            time.sleep(max(0.0, restart["start"] + 15 - time.time()))  # (recovered by now)
            final = httpx.get(f"http://127.0.0.1:{port}/api/fleet").json()
            stop.set()
            births, sent = out.get(timeout=seconds + 60)
            simulated.join(30)
            rows.append(row(f"+ {SIMULATED} simulated nodes at 1 Hz, the broker restarted "
                            f"mid-row", loaded, "p99 <= 20 ms"))
        time.sleep(1.0)
        page.stop.set()
        page.thread.join(5)
        first = {k: v for k, v in births.items() if k.endswith("/0")}
        to_page = [page.live[k] - t for k, t in first.items() if k in page.live]
        data_latency = [page.values[k] - t for k, t in sent.items() if k in page.values
                        and not restart["stop"] - 1 < t < restart["start"] + 15]
        dark = next((t for t, _, live in page.frames if t > restart["stop"] and live == 0),
                    None)
        back = next((t for t, connected, live in page.frames
                     if t > restart["start"] and live == count + SIMULATED), None)
        shown_live_while_down = sum(live for t, connected, live in page.frames
                                    if not connected and live)
        stuck = [n["node"] for n in final["nodes"] if not n["live"]]
    print_table(("fleet", "figure"), [
        ("birth -> the page, first session", stats(to_page)),
        ("data -> the page (outside the restart's 15 s)", stats(data_latency)),
        ("broker stopped -> the page shows no cell live",
         f"{(dark - restart['stop']) * 1e3:.0f} ms" if dark else "never"),
        (f"broker back -> all {count + SIMULATED} live on the page",
         f"{back - restart['start']:.1f} s" if back else "never"),
        ("cells shown live while the fleet's session was down", str(shown_live_while_down)),
        ("not live 15 s after the broker's return (stuck)",
         str(len(stuck)) + (f": {stuck[:5]}" if stuck else "")),
        ("the fleet's counters", json.dumps(final["counters"])),
    ])
    print()
    print_table(("e-stop of the first cell: call -> controller ESTOP, p50 / p99 / max",
                 "kept-alive connection", "new connection", "target"), rows)
    print(f"\nfaults the first cell raised beside its own e-stops: idle {dict(idle) or 'none'}, "
          f"loaded {dict(raised) or 'none'}")


if __name__ == "__main__":
    main()
