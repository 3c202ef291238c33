"""Benchmark: e-stop latency while viewers run the heaviest requests the API allows, and
while hostile clients attack the server.

The figure is the time from the REST call (POST /motion/estop) to the controller being in
ESTOP (the emulator's own state, read on its control socket every 0.2 ms), and the call's
own answer time; p50 / p99 / max over the trials, on a kept-alive connection (as the
dashboard's page holds one) and on a new connection for each (a panel that connects when
its button is pressed), with load or attackers in a process of their own beside the server:
- idle;
- 4 load clients looping over the worst allowed requests: a 199,901-sample plan (19.99 s at
  dt 1e-4), its first 10,000-sample JSON page, its whole CSV (45 MB, streamed), the record
  at the largest offset;
- slow bodies: connections whose headers promise a 100 kB body that trickles in a byte at a
  time, opened again as the body timeout closes them, so that they hold the whole pool
  (`--max-connections 20`, `--body-timeout 2`);
- slow headers: 50 connections that send half a request's headers and stop, opened again
  as the header timeout closes them;
- token guessing: a client sending wrong tokens as fast as it can (throttled: 429s);
- a production scenario (scenarios/shift.toml) running on the server's scenario worker;
- OPC UA clients flooding the gateway (`--opcua-port`): 4 sessions, each with 25
  subscriptions of every axis value at 10 ms, reading all of them as fast as it can.
Beside each row, the control loop's own start-time jitter (p99 / max, ms, the twin's loop
stats over its last cycles), read as the row's trials end.
Target: p99 <= 20 ms under every one. The attackers connect from 127.0.0.2, another address
than the operator's (the server limits the e-stop's reserve and the guesses per address; an
attacker on the operator's own address can take that address's 8 reserved connections, as
docs/reliability.md says). The wire's attacks (forged, replayed frames) do not touch the e-stop's
path (host to controller) and are not here.

Run: `make bench` or `.venv/bin/python tests/bench/bench_estop.py [--quick] [--scenario-only]
[--opcua-only]`.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import socket
import statistics
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable
from functools import partial
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from tests.bench.table import print_table
from tests.served import free_port, serve_for_tests

TOKEN = "bench-admin-token-0123456789abcdef"
#: where the attackers connect from (all of 127/8 is loopback on Linux)
ATTACKER = "127.0.0.2"
PLAN = {"kind": "joint", "start": {"pose": "home"}, "goal": {"pose": "zero"},
        "duration": 19.99, "dt": 1e-4}


def load(base: str, token: str, clients: int, seconds: float, counts: multiprocessing.Queue
         ) -> None:
    """`clients` threads looping over the worst allowed requests for `seconds`."""
    done = [0] * clients

    def work(i: int) -> None:
        with httpx.Client(base_url=f"{base}/api/v1", timeout=60,
                          headers={"Authorization": f"Bearer {token}"}) as api:
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                plan = api.post("/trajectories", json=PLAN).json()
                api.get(f"/trajectories/{plan['id']}").raise_for_status()
                with api.stream("GET", f"/trajectories/{plan['id']}.csv") as response:
                    for _ in response.iter_bytes():
                        pass
                api.get("/events", params={"offset": 10_000, "limit": 1000})
                done[i] += 4

    threads = [threading.Thread(target=work, args=(i,)) for i in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    counts.put(sum(done))


def slow_bodies(port: int, token: str, seconds: float) -> None:
    """Keep 40 connections trickling a body, a byte a second each, for `seconds`."""
    head = (b"POST /api/v1/trajectories HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: "
            b"Bearer " + token.encode() + b"\r\nContent-Type: application/json\r\n"
            b"Content-Length: 100000\r\n\r\n{")
    hold(port, 40, head, b" ", seconds)


def slow_headers(port: int, token: str, seconds: float) -> None:
    """Keep 50 connections with half-sent headers open for `seconds`."""
    hold(port, 50, b"GET /api/v1/health HTTP/1.1\r\nHost: 127.0.0.1\r\n", b"", seconds)


def hold(port: int, count: int, head: bytes, drip: bytes, seconds: float) -> None:
    """`count` connections that sent `head` and then `drip` once a second, each opened
    again as soon as the server closes it, until `seconds` have passed."""
    held: list[socket.socket | None] = [None] * count
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for i, s in enumerate(held):
            try:
                if s is None:
                    s = held[i] = socket.create_connection(("127.0.0.1", port), timeout=1,
                                                           source_address=(ATTACKER, 0))
                    s.sendall(head)
                elif drip:
                    s.sendall(drip)
                s.setblocking(False)
                try:
                    if s.recv(65536) == b"":
                        raise OSError("closed")
                except BlockingIOError:
                    pass
                s.setblocking(True)
            except OSError:
                if s is not None:
                    s.close()
                held[i] = None
        time.sleep(0.2 if not drip else 1.0)
    for s in held:
        if s is not None:
            s.close()


def guesses(port: int, token: str, seconds: float) -> None:
    """Wrong tokens as fast as one client can send them, for `seconds`."""
    end = time.monotonic() + seconds
    with httpx.Client(base_url=f"http://127.0.0.1:{port}/api/v1", timeout=10,
                      transport=httpx.HTTPTransport(local_address=ATTACKER),
                      headers={"Authorization": "Bearer wrong-token-0123456789"}) as api:
        while time.monotonic() < end:
            api.get("/twin/state")


#: the OPC UA flood: sessions, subscriptions each, their publishing interval (ms)
FLOOD_SESSIONS, FLOOD_SUBSCRIPTIONS, FLOOD_MS = 4, 25, 10.0


def opcua_flood(url: str, token: str, seconds: float, counts: multiprocessing.Queue) -> None:
    """FLOOD_SESSIONS sessions as the admin: each FLOOD_SUBSCRIPTIONS subscriptions of the
    eight axis values at FLOOD_MS, and reads of all eight back to back, for `seconds`; a
    session the gateway drops (more than it can publish) connects again. Puts (reads,
    notifications, sessions lost)."""
    import asyncio
    import logging

    from asyncua import Client, ua
    logging.disable(logging.CRITICAL)  # (asyncua's client logs every publish it lost)
    got = [0, 0, 0]

    class Count:
        def datachange_notification(self, *_: object) -> None:
            got[1] += 1

        def status_change_notification(self, *_: object) -> None:
            pass

    async def once(end: float) -> None:
        client = Client(url, timeout=10)
        client.set_user("admin")
        client.set_password(token)
        async with client:
            ns = await client.get_namespace_index("urn:armtwin")
            nodes = [client.get_node(ua.NodeId(f"arm.Axes.j{i}.ParameterSet.{name}", ns))
                     for i in range(1, 5) for name in ("ActualPosition", "ActualSpeed")]
            for _ in range(FLOOD_SUBSCRIPTIONS):
                subscription = await client.create_subscription(FLOOD_MS, Count())
                await subscription.subscribe_data_change(nodes, sampling_interval=FLOOD_MS)
            while time.monotonic() < end:
                await client.read_values(nodes)
                got[0] += 1

    async def session(end: float) -> None:
        while time.monotonic() < end:
            try:
                await asyncio.wait_for(once(end), timeout=max(1.0, end - time.monotonic()))
            except Exception:  # (dropped, timed out: the flood goes on)
                got[2] += 1
                await asyncio.sleep(0.2)

    async def flood() -> None:
        end = time.monotonic() + seconds
        await asyncio.gather(*(session(end) for _ in range(FLOOD_SESSIONS)))

    asyncio.run(flood())
    counts.put(tuple(got))


def opcua_ready(url: str, token: str, wait: float = 120.0) -> None:
    """Until the gateway serves (its nodesets take seconds to import)."""
    import asyncio

    from asyncua import Client

    async def once() -> None:
        client = Client(url, timeout=5)
        client.set_user("admin")
        client.set_password(token)
        async with client:
            pass

    end = time.monotonic() + wait
    while True:
        try:
            asyncio.run(once())
            return
        except Exception:  # (not up yet: refused, timed out)
            if time.monotonic() > end:
                raise
            time.sleep(0.5)


class Emulator:
    """The emulator's control socket: the controller's own state."""

    def __init__(self, path: Path) -> None:
        self.socket = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.socket.connect(str(path))
        self.buffer = b""

    def state(self) -> str:
        self.socket.sendall(b'{"cmd": "truth"}\n')
        while b"\n" not in self.buffer:
            self.buffer += self.socket.recv(65536)
        line, self.buffer = self.buffer.split(b"\n", 1)
        return str(json.loads(line)["state"])


def patiently(send: Callable[[], httpx.Response]) -> httpx.Response:
    """A control call (ack, reset, lease) while attackers may hold the pool: a 503 busy is
    tried again for up to 30 s."""
    end = time.monotonic() + 30
    while True:
        try:
            answer = send()
            if answer.status_code != 503 or time.monotonic() > end:
                if answer.is_error:
                    raise SystemExit(f"{answer.request.url}: {answer.status_code} {answer.text}")
                return answer
        except httpx.TransportError:
            if time.monotonic() > end:
                raise
        time.sleep(0.05)


Trials = dict[str, list[float]]


def trials(api: httpx.Client, emulator: Emulator, n: int,
           raised: Counter[str] | None = None) -> Trials:
    """n e-stops, alternately on a kept-alive connection (as the dashboard's page holds
    one) and on a new one (no keep-alive: a panel that connects when its button is pressed;
    under the attacks, the pool is full and the e-stop has connections of its own): the
    times (s) from the call to the controller in ESTOP, and to the API's answer, by kind;
    the faults it acknowledged on the way counted by code in `raised`."""
    lease = patiently(lambda: api.post("/lease")).json()["id"]
    found: Trials = {f"{kind} {what}": [] for kind in ("kept", "new")
                     for what in ("estop", "answer")}
    # (each client made once: httpx makes an SSL context for each, ~70 ms, which a panel's
    # e-stop would not wait for)
    kept = httpx.Client(base_url=api.base_url, headers=api.headers, timeout=30)
    kept.get("health")  # the connection open before the first trial
    new = httpx.Client(base_url=api.base_url, headers=api.headers, timeout=30,
                       limits=httpx.Limits(max_keepalive_connections=0))
    for i in range(2 * n):
        for _ in range(10):  # (a fault raised between the ack and the reset: acked again)
            for fault in patiently(lambda: api.get("/faults")).json():
                patiently(partial(api.post, f"/faults/{fault['id']}/ack"))
                if raised is not None:
                    raised[fault["code"]] += 1
            if emulator.state() == "IDLE":
                break
            reset = api.post("/motion/reset", headers={"X-Lease": lease})
            if reset.status_code not in (409, 503):
                reset.raise_for_status()
                break
            time.sleep(0.05)
        while emulator.state() != "IDLE":
            time.sleep(0.01)
        time.sleep(0.05)
        kind, client = ("kept", kept) if i % 2 == 0 else ("new", new)
        answer: list[float] = []

        def call(answer: list[float] = answer, client: httpx.Client = client) -> None:
            client.post("motion/estop").raise_for_status()
            answer.append(time.perf_counter())

        start = time.perf_counter()
        caller = threading.Thread(target=call)
        caller.start()
        while emulator.state() != "ESTOP":
            time.sleep(0.0002)
        found[f"{kind} estop"].append(time.perf_counter() - start)
        caller.join()
        found[f"{kind} answer"].append(answer[0] - start)
        patiently(lambda: api.put(f"/lease/{lease}"))
    kept.close()
    new.close()
    return found


def jitter(api: httpx.Client) -> str:
    """The control loop's start-time jitter now (its stats over its last cycles)."""
    loop = patiently(lambda: api.get("/twin/state")).json()["loop"]
    return f"loop jitter p99 {loop['jitter_p99_ms']:.2f} / max {loop['jitter_max_ms']:.2f} ms"


def scenario_trials(api: httpx.Client, emulator: Emulator, n: int) -> tuple[Trials, str]:
    """Trials while scenarios/shift.toml runs on the server's worker (started, its lockstep
    under way, and still running when they end), and what the run did meanwhile."""
    run = patiently(lambda: api.post("/scenarios/runs", json={"scenario": "shift.toml"})).json()
    path = f"/scenarios/runs/{run['id']}"
    while patiently(lambda: api.get(path)).json()["done"] < 1:  # its lockstep under way
        time.sleep(0.5)
    found = trials(api, emulator, n)
    after = patiently(lambda: api.get(path)).json()
    if after["state"] != "running":
        raise SystemExit(f"the scenario ended before the trials did: {after}")
    patiently(lambda: api.delete(path))
    return found, f"{after['done']} of its pieces done"


def row(what: str, found: Trials, target: str) -> tuple[str, str, str, str]:
    def stats(values: list[float]) -> str:
        ordered = sorted(values)
        p99 = ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))]
        return (f"{statistics.median(ordered) * 1e3:.1f} / {p99 * 1e3:.1f} / "
                f"{ordered[-1] * 1e3:.1f}")
    return (what, *(f"{stats(found[f'{kind} estop'])} ms (answer "
                    f"{stats(found[f'{kind} answer'])})" for kind in ("kept", "new")), target)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help="15 trials a row on each kind of connection, not 60")
    parser.add_argument("--scenario-only", action="store_true",
                        help="only the idle row and the scenario's")
    parser.add_argument("--opcua-only", action="store_true",
                        help="only the idle row and the OPC UA flood's")
    args = parser.parse_args()
    n = 15 if args.quick else 60
    scenarios = Path(__file__).resolve().parents[2] / "scenarios"
    opcua_port = free_port()
    with tempfile.TemporaryDirectory() as folder:
        for base, port, data in serve_for_tests(  # a real armtwin serve
                Path(folder), TOKEN, "--max-connections", "20", "--body-timeout", "2",
                "--lease-seconds", "60",  # (a trial under attack may outlast 3 s)
                "--scenarios-dir", str(scenarios), "--opcua-port", str(opcua_port)):
            emulator = Emulator(Path(data) / "emulator" / "emulator.sock")
            with httpx.Client(base_url=f"{base}/api/v1", timeout=30,
                              headers={"Authorization": f"Bearer {TOKEN}"}) as api:
                viewer = api.post("/tokens", json={"name": "viewer", "role": "viewer"}).json()
                time.sleep(5.0)  # the server's start-up over (the first row ran 2x slower)
                trials(api, emulator, 3)  # and each path warmed, unmeasured
                idle = trials(api, emulator, n)
                rows = [row(f"idle ({jitter(api)})", idle, "")]
                spawn = multiprocessing.get_context("spawn")
                counts: multiprocessing.Queue = spawn.Queue()
                url = f"opc.tcp://127.0.0.1:{opcua_port}/armtwin"
                opcua_ready(url, TOKEN)
                seconds = 10.0 + n * 0.5
                flooder = spawn.Process(target=opcua_flood, args=(url, TOKEN, seconds, counts))
                flooder.start()
                time.sleep(8.0)  # the sessions and their subscriptions made
                flooded = trials(api, emulator, n)
                flooder.join(seconds + 60)
                reads, changes, lost = counts.get(timeout=30)
                rows.append(row(f"OPC UA: {FLOOD_SESSIONS} sessions x {FLOOD_SUBSCRIPTIONS} "
                                f"subscriptions at {FLOOD_MS:.0f} ms ({reads} reads of 8 "
                                f"values, {changes} notifications, {lost} sessions dropped "
                                f"in {seconds:.0f} s; {jitter(api)})", flooded,
                                "p99 <= 20 ms"))
                if args.opcua_only:
                    print_table(("e-stop: call -> controller ESTOP, p50 / p99 / max",
                                 "kept-alive connection", "new connection", "target"), rows)
                    return
                found, what = scenario_trials(api, emulator, n)
                rows.append(row(f"a scenario on the worker ({what}; {jitter(api)})", found,
                                "p99 <= 20 ms"))
                if args.scenario_only:
                    print_table(("e-stop: call -> controller ESTOP, p50 / p99 / max",
                                 "kept-alive connection", "new connection", "target"), rows)
                    return
                seconds = 3.0 + n * 0.5
                loader = spawn.Process(
                    target=load, args=(base, viewer["token"], 4, seconds, counts))
                loader.start()
                time.sleep(2.0)  # the load under way
                loaded = trials(api, emulator, n)
                loader.join(seconds + 120)
                rows.append(row(f"4 clients on the worst requests ({counts.get()} requests "
                                f"in {seconds:.0f} s)", loaded, "p99 <= 20 ms"))
                for attack, what in ((slow_bodies, "40 slow bodies holding the pool of 20"),
                                     (slow_headers, "50 slow headers, opened again"),
                                     (guesses, "wrong tokens as fast as one client can")):
                    seconds = 3.0 + n * 1.2
                    attacker = spawn.Process(target=attack, args=(port, viewer["token"],
                                                                  seconds))
                    attacker.start()
                    time.sleep(2.0)  # the attack under way
                    attacked = trials(api, emulator, n)
                    attacker.join(seconds + 30)
                    if attacker.is_alive():
                        attacker.kill()
                    rows.append(row(what, attacked, "p99 <= 20 ms"))
    print_table(("e-stop: call -> controller ESTOP, p50 / p99 / max", "kept-alive connection",
                 "new connection", "target"), rows)


if __name__ == "__main__":
    main()
