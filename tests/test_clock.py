"""The virtual clock's lockstep (twin/clock.py): participants take turns, time jumps to the
next one due, waits end on the events and futures that end them, and a run is the same
every time."""

from __future__ import annotations

import os
import random
import subprocess
import sys
import threading
import time
from concurrent.futures import Future

import pytest

from twin.clock import REAL, VIRTUAL_EPOCH, ClockStuck, VirtualClock


def test_time_moves_only_to_the_next_participant_due():
    clock = VirtualClock()
    seen: list[tuple[str, float]] = []

    def worker(name: str, period: float, count: int) -> None:
        for _ in range(count):
            clock.sleep(period)
            seen.append((name, clock.now()))

    a = clock.thread(lambda: worker("a", 0.3, 3), "a")
    b = clock.thread(lambda: worker("b", 0.5, 2), "b")
    a.start()
    b.start()
    clock.sleep(10.0)  # a day would take as long: nothing waits on the machine
    assert [(n, round(t, 9)) for n, t in seen] == [
        ("a", 0.3), ("b", 0.5), ("a", 0.6), ("a", 0.9), ("b", 1.0)]
    assert clock.now() == 10.0
    assert clock.wall() == VIRTUAL_EPOCH + 10.0
    assert not a.is_alive() and not b.is_alive()
    assert clock.failures == []


def test_a_participant_keeps_its_turn_only_while_nobody_else_is_due_or_woken():
    """A participant whose next wait ends before anyone else's is due goes on without giving
    up its turn; one due at the same time was queued first and goes first, and one whose
    event it set runs before it goes on."""
    clock = VirtualClock()
    seen: list[tuple[str, float]] = []
    event = threading.Event()

    def ticker() -> None:
        for k in range(1, 6):
            if k == 3:
                event.set()
            clock.sleep(0.1)
            seen.append(("tick", round(clock.now(), 9)))

    def other() -> None:
        clock.sleep(0.2)
        seen.append(("other", round(clock.now(), 9)))
        clock.wait(event, 10.0)
        seen.append(("woken", round(clock.now(), 9)))

    clock.thread(other, "other").start()
    clock.thread(ticker, "ticker").start()
    clock.sleep(1.0)
    assert seen == [("tick", 0.1), ("other", 0.2), ("tick", 0.2), ("woken", 0.2),
                    ("tick", 0.3), ("tick", 0.4), ("tick", 0.5)]
    assert clock.failures == []


def test_an_event_ends_a_wait_when_it_is_set_and_a_timeout_when_it_is_not():
    clock = VirtualClock()
    event = threading.Event()
    ended: list[tuple[bool, float]] = []

    def waiter() -> None:
        ended.append((clock.wait(event, 5.0), clock.now()))
        ended.append((clock.wait(threading.Event(), 2.5), clock.now()))

    clock.thread(waiter, "waiter").start()
    clock.sleep(1.25)
    event.set()
    clock.sleep(10.0)
    assert ended == [(True, 1.25), (False, 3.75)]


def test_a_future_resolves_at_the_resolver_s_time_or_times_out():
    clock = VirtualClock()
    future: Future[int] = Future()
    got: list[object] = []

    def client() -> None:
        got.append((clock.result(future, 3.0), clock.now()))
        try:
            clock.result(Future(), 0.5)
        except TimeoutError:
            got.append(("timed out", clock.now()))

    clock.thread(client, "client").start()
    clock.sleep(2.0)
    future.set_result(7)
    clock.sleep(5.0)
    assert got == [(7, 2.0), ("timed out", 2.5)]


def test_a_condition_wait_ends_when_a_participant_makes_it_hold():
    clock = VirtualClock(poll=0.01)
    condition = threading.Condition()
    state = {"ready": False}
    seen: list[tuple[bool, float]] = []

    def waiter() -> None:
        with condition:
            seen.append((clock.wait_for(condition, lambda: state["ready"], 4.0), clock.now()))
            seen.append((clock.wait_for(condition, lambda: False, 0.25), clock.now()))

    clock.thread(waiter, "waiter").start()
    clock.sleep(1.0037)
    with condition:  # the waiter does not hold the lock while it waits
        state["ready"] = True  # (no notify: the clock looks as this participant waits)
    clock.sleep(10.0)
    assert seen == [(True, 1.0037), (False, 1.2537)]


def test_a_condition_changed_outside_the_lockstep_is_seen_within_a_poll():
    clock = VirtualClock(poll=0.01)
    condition = threading.Condition()
    state = {"ready": False}
    seen: list[float] = []

    def waiter() -> None:
        with condition:
            clock.wait_for(condition, lambda: state["ready"], 100.0)
            seen.append(clock.now())

    clock.thread(waiter, "waiter").start()
    outsider = threading.Thread(target=lambda: state.update(ready=True))
    clock.sleep(1.0)
    outsider.start()
    outsider.join()
    while not seen:
        clock.sleep(0.001)
    assert 1.0 <= seen[0] <= 1.01 + 1e-9


def test_join_waits_for_the_participant_and_a_failure_is_kept():
    clock = VirtualClock()

    def fails() -> None:
        clock.sleep(0.5)
        raise ValueError("the scenario's piece cannot be placed")

    worker = clock.thread(fails, "placer")
    worker.start()
    clock.join(worker, 3.0)
    assert clock.now() == 0.5 and not worker.is_alive()
    assert [(name, str(exc)) for name, exc in clock.failures] == [
        ("placer", "the scenario's piece cannot be placed")]
    slow = clock.thread(lambda: clock.sleep(9.0), "slow")
    slow.start()
    clock.join(slow, 2.0)  # gives up at its timeout, virtual
    assert clock.now() == pytest.approx(2.5) and slow.is_alive()


def test_a_thread_outside_the_lockstep_waits_for_virtual_time():
    clock = VirtualClock()
    woke: list[float] = []
    outsider = threading.Thread(target=lambda: (clock.sleep(3.0), woke.append(clock.now())))
    outsider.start()
    while not woke:  # the outsider wakes once the participants' time has passed its own
        clock.sleep(1.0)
        outsider.join(0.05)
    outsider.join(5.0)
    assert woke[0] >= 3.0 and clock.now() == pytest.approx(woke[0], abs=1.0)


def test_a_participant_that_blocks_outside_the_clock_is_named():
    clock = VirtualClock(stuck_after=0.5)
    release = threading.Event()
    clock.thread(lambda: release.wait(30.0), "blocker").start()
    with pytest.raises(ClockStuck, match="'blocker'"):
        clock.sleep(1.0)
    release.set()


def test_a_participant_that_computes_without_end_is_named():
    clock = VirtualClock(stuck_after=0.3)
    release = threading.Event()

    def spin() -> None:
        while not release.is_set():
            pass

    clock.thread(spin, "spinner").start()
    with pytest.raises(ClockStuck, match="'spinner'"):
        clock.sleep(1.0)
    release.set()


BUSY = ("import os, time\nos.sched_setaffinity(0, {{{cpu}}})\nend = time.monotonic() + {s}\n"
        "while time.monotonic() < end:\n    pass\n")


def test_a_run_the_machine_starves_waits_for_it_and_is_not_stuck():
    """A participant at the lowest CPU priority (SCHED_IDLE) on a CPU a busy process holds
    for 3 s, far longer than `stuck_after`: the run waits for the machine and goes on (a
    scenario on the server's worker, beside a busy plant PC); before, ClockStuck after
    0.5 s."""
    cpu = min(os.sched_getaffinity(0))
    clock = VirtualClock(stuck_after=0.5)
    done: list[float] = []

    def starved() -> None:
        me = threading.get_native_id()
        os.sched_setaffinity(me, {cpu})
        os.sched_setscheduler(me, os.SCHED_IDLE, os.sched_param(0))
        sum(range(3_000_000))  # ~0.1 s of a CPU's work, waiting for one
        clock.sleep(0.1)
        done.append(time.monotonic())

    busy = subprocess.Popen([sys.executable, "-c", BUSY.format(cpu=cpu, s=3.0)])
    try:
        time.sleep(0.3)  # (the busy loop up, on its CPU)
        started = time.monotonic()
        clock.thread(starved, "starved").start()
        clock.sleep(1.0)
    finally:
        busy.kill()
        busy.wait()
    assert done and done[0] - started > 1.0  # it was starved, for longer than stuck_after
    assert clock.now() == 1.0 and clock.failures == []


def test_the_same_participants_give_the_same_run():
    def run(seed: int) -> list[tuple[str, float]]:
        clock = VirtualClock()
        log: list[tuple[str, float]] = []
        lock = threading.Lock()

        def worker(name: str, rng: random.Random) -> None:
            for _ in range(50):
                clock.sleep(rng.choice((0.0, 0.001, 0.002, 0.005)))
                with lock:
                    log.append((name, clock.now()))

        rng = random.Random(seed)
        for name in "abcd":
            own = random.Random(rng.random())
            clock.thread(lambda n=name, r=own: worker(n, r), name).start()
        clock.sleep(1.0)
        return log

    first = run(1)
    assert len(first) == 200
    assert run(1) == first  # order and times, exactly
    assert run(2) != first


def test_the_real_clock_waits_on_the_machine():
    event = threading.Event()
    start = REAL.now()
    assert REAL.wait(event, 0.02) is False
    assert REAL.now() - start >= 0.02
    future: Future[str] = Future()
    future.set_result("done")
    assert REAL.result(future, 0.0) == "done"
    assert abs(REAL.wall() - time.time()) < 1.0
