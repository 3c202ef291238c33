"""The one clock every part of the twin reads the time from and waits on.

Everything in `twin/` that reads the time, waits or starts a thread does it through a `Clock`
(tests/test_layers.py checks that no other module reads `time.monotonic`, `time.time`,
`time.perf_counter` or calls `time.sleep`). Live, every part gets `REAL`: the machine's
monotonic clock for durations and deadlines, its wall clock for records. A scenario hands
every part one `VirtualClock` instead, so they all run in lockstep on it (DESIGN.md, time).

Two readings, two uses:
    now()   monotonic seconds: durations, deadlines, the loop's schedule; never goes back
    wall()  epoch seconds: what a record says happened when (the ledger, the recorder, the
            cell's status), derived from the same clock, so a virtual run's record is dated
            on its own time
"""

from __future__ import annotations

import heapq
import itertools
import os
import resource
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from typing import Protocol, TypeVar

T = TypeVar("T")

#: where a virtual clock's wall() starts unless told: 2026-01-01 00:00 UTC
VIRTUAL_EPOCH = 1_767_225_600.0


class ClockStuck(RuntimeError):
    """A participant of a virtual clock has held its turn too long (real time) without
    waiting on the clock: it blocks on something the clock cannot see, or computes without
    end."""


def _threads_waiting_for_cpu() -> tuple[int, float, bool]:
    """This process's threads but the caller's, as Linux's /proc has them (elsewhere, none):
    how often the machine took a CPU from them while they could run (involuntary context
    switches), how long they have waited for one (s, as of their last turn on one), and
    whether one is runnable now."""
    me, preempted, waited, runnable = threading.get_native_id(), 0, 0, False
    try:
        tasks = list(os.scandir("/proc/self/task"))
    except OSError:
        return 0, 0.0, False
    for task in tasks:
        try:
            if int(task.name) == me:
                continue
            with open(f"{task.path}/status", "rb") as f:
                for line in f:
                    if line.startswith(b"State:"):
                        runnable |= line.split()[1] == b"R"
                    elif line.startswith(b"nonvoluntary_ctxt_switches:"):
                        preempted += int(line.split()[1])
            with open(f"{task.path}/schedstat", "rb") as f:
                waited += int(f.read().split()[1])
        except (OSError, ValueError, IndexError):
            continue  # (a thread that ended meanwhile)
    return preempted, waited / 1e9, runnable


def _cpu_s() -> float:
    """The CPU this process has used, s (its threads', user and system)."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


class Clock(Protocol):
    """A source of time and the ways to wait on it (seconds)."""

    def now(self) -> float:
        """Monotonic time, s (an arbitrary origin): for durations and deadlines."""
        ...

    def wall(self) -> float:
        """Wall-clock time, s since the epoch: for the record."""
        ...

    def sleep(self, seconds: float) -> None:
        """Wait `seconds` (nothing for zero or less)."""
        ...

    def wait(self, event: threading.Event, timeout: float) -> bool:
        """Wait until `event` is set or `timeout` (s) has passed; whether it is set."""
        ...

    def wait_for(self, condition: threading.Condition, predicate: Callable[[], bool],
                 timeout: float) -> bool:
        """With `condition` held: wait until `predicate()` or `timeout` (s); its last value."""
        ...

    def result(self, future: Future[T], timeout: float) -> T:
        """The future's result (or its exception); TimeoutError after `timeout` (s)."""
        ...

    def thread(self, target: Callable[[], object], name: str) -> threading.Thread:
        """A daemon thread (not started) that runs `target` on this clock."""
        ...

    def join(self, thread: threading.Thread, timeout: float) -> None:
        """Wait for `thread` to end, at most `timeout` (s)."""
        ...


class RealClock:
    """The machine's clocks (stateless, so it pickles into the loop's process)."""

    def now(self) -> float:
        return time.monotonic()

    def wall(self) -> float:
        return time.time()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)

    def wait(self, event: threading.Event, timeout: float) -> bool:
        return event.wait(max(0.0, timeout))

    def wait_for(self, condition: threading.Condition, predicate: Callable[[], bool],
                 timeout: float) -> bool:
        return condition.wait_for(predicate, max(0.0, timeout))

    def result(self, future: Future[T], timeout: float) -> T:
        return future.result(timeout)

    def thread(self, target: Callable[[], object], name: str) -> threading.Thread:
        return threading.Thread(target=target, name=name, daemon=True)

    def join(self, thread: threading.Thread, timeout: float) -> None:
        thread.join(timeout)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, RealClock)

    def __hash__(self) -> int:
        return hash(RealClock)


#: the live twin's clock
REAL = RealClock()


def _ns(seconds: float) -> int:
    """A duration in whole nanoseconds (none for zero or less)."""
    return max(0, round(seconds * 1e9))


class _Turn:
    """One participant's place in the queue: `go` is set when it may run again."""

    __slots__ = ("check", "due", "go", "watch")

    def __init__(self, watch: threading.Event | None = None,
                 check: tuple[threading.Condition, Callable[[], bool]] | None = None) -> None:
        self.go = threading.Event()
        self.watch = watch  # a wait on an event: due at once when it is set
        self.check = check  # a wait on a condition: due at once when its predicate holds
        self.due = True  # False once woken (its entry in the queue is then stale)

    def ready(self) -> bool:
        """Whether what it waits on has come (a predicate that raises: wake it to raise)."""
        if self.watch is not None and self.watch.is_set():
            return True
        if self.check is None:
            return False
        condition, predicate = self.check
        if not condition.acquire(blocking=False):
            return False  # held elsewhere for a moment: looked at again at the next turn
        try:
            return bool(predicate())
        except Exception:
            return True
        finally:
            condition.release()


class VirtualClock:
    """Lockstep time: its participants (the thread that made it, and those it starts with
    `thread`) run one at a time, each until it waits on the clock; then the one due soonest
    runs, and time jumps to when it is due. So time moves only when every participant waits:
    a run goes as fast as its computation allows, and what happens in what order depends on
    nothing but the participants' own steps (not on the machine or its load).

    Time is kept in whole nanoseconds, so sums of periods are exact. A wait on an event, a
    future or a participant's end ends when a participant has set it and waits in turn; a
    wait on a condition, when its predicate holds as a participant waits in turn (checked
    then, with the condition's lock if it is free), and in any case it looks again every
    `poll` s of virtual time. A
    participant that blocks on anything else (a lock held by a waiting participant, a real
    socket) stops the run: after `stuck_after` s of real time the waiting participants
    raise ClockStuck, naming the one that holds the turn. Threads that are not participants
    may read the clock; their sleeps and waits end when virtual time has passed. A run the
    machine starves is not stuck (`_starved`: a scenario at the lowest CPU priority on a busy
    machine): it waits for the machine."""

    def __init__(self, wall: float = VIRTUAL_EPOCH, poll: float = 0.01,
                 stuck_after: float = 60.0) -> None:
        self._ns = 0  # virtual time, ns
        self._origin = wall
        self.poll = poll
        self.stuck_after = stuck_after
        self._lock = threading.Lock()
        self._moved = threading.Condition(self._lock)  # time advanced (for non-participants)
        self._queue: list[tuple[int, int, _Turn]] = []
        self._order = itertools.count()
        self._watching: list[_Turn] = []
        self._participants: set[int] = {threading.get_ident()}
        self._holder = threading.current_thread().name  # who has the turn
        self.failures: list[tuple[str, BaseException]] = []  # participants that raised

    def now(self) -> float:
        return self._ns / 1e9

    def wall(self) -> float:
        return self._origin + self._ns / 1e9

    def sleep(self, seconds: float) -> None:
        self._wait_until(self._ns + _ns(seconds), None)

    def wait(self, event: threading.Event, timeout: float) -> bool:
        if not event.is_set():
            self._wait_until(self._ns + _ns(timeout), event)
        return event.is_set()

    def wait_for(self, condition: threading.Condition, predicate: Callable[[], bool],
                 timeout: float) -> bool:
        deadline = self._ns + _ns(timeout)
        while not (met := predicate()) and self._ns < deadline:
            condition.release()
            try:
                self._wait_until(min(self._ns + _ns(self.poll), deadline), None,
                                 (condition, predicate))
            finally:
                condition.acquire()
        return met

    def result(self, future: Future[T], timeout: float) -> T:
        done = threading.Event()
        future.add_done_callback(lambda _: done.set())
        if not self.wait(done, timeout):
            raise TimeoutError(f"no result within {timeout} s (virtual)")
        return future.result(0)

    def thread(self, target: Callable[[], object], name: str) -> threading.Thread:
        return _Participant(self, target, name)

    def join(self, thread: threading.Thread, timeout: float) -> None:
        if isinstance(thread, _Participant):
            self.wait(thread.ended, timeout)
            return
        deadline = self._ns + _ns(timeout)
        while thread.is_alive() and self._ns < deadline:
            self._wait_until(min(self._ns + _ns(self.poll), deadline), None)

    # -- the turns -------------------------------------------------------------------------------

    def _wait_until(self, when: int, event: threading.Event | None,
                    check: tuple[threading.Condition, Callable[[], bool]] | None = None
                    ) -> None:
        """Give up the turn until `when` (ns), or `event` is set, or `check`'s predicate
        holds; then take it back."""
        if threading.get_ident() not in self._participants:
            with self._moved:  # outside the lockstep: wait for the participants' time
                while self._ns < when and not (event is not None and event.is_set()):
                    self._moved.wait(self.stuck_after)
            return
        if event is None and check is None and self._next_alone(when):
            return  # nobody is due before then: the turn stays here, time jumps to `when`
        turn = _Turn(event, check)
        with self._lock:
            heapq.heappush(self._queue, (when, next(self._order), turn))
            if event is not None or check is not None:
                self._watching.append(turn)
            self._pass_locked()
        self._await(turn)

    def _next_alone(self, when: int) -> bool:
        """If no other participant is due by `when` (ns; one due then too was queued first,
        and goes first) nor waits on something come: time moves to `when` and True, as the
        turn passed back to its holder would (the emulator's every period, most often)."""
        with self._lock:
            queue = self._queue
            while queue and not queue[0][2].due:
                heapq.heappop(queue)  # woken already (its event came first)
            if queue and queue[0][0] <= when:
                return False
            if any(turn.due and turn.ready() for turn in self._watching):
                return False
            if when > self._ns:
                self._ns = when
                self._moved.notify_all()
            return True

    def _await(self, turn: _Turn) -> None:
        while not turn.go.wait(self.stuck_after):
            if not self._starved(turn):
                raise ClockStuck(f"{self._holder!r} has held the virtual clock's turn for "
                                 f"{self.stuck_after} s of real time without waiting on it")
        self._holder = threading.current_thread().name

    def _starved(self, turn: _Turn) -> bool:
        """Whether the machine holds the run up, not the run itself: over the next `window`
        s (at most 1) it ran less than half of it on a CPU, and its threads wanted one they
        did not get (the machine took it from them, they waited for it, one waits now, or
        this thread itself came back late: a starved thread held the GIL). True at once if
        `turn` comes meanwhile."""
        window = min(self.stuck_after, 1.0)
        cpu, began = _cpu_s(), REAL.now()
        preempted, waited, _ = _threads_waiting_for_cpu()
        if turn.go.wait(window):
            return True
        late = REAL.now() - began - window
        now_preempted, now_waited, runnable = _threads_waiting_for_cpu()
        return _cpu_s() - cpu < window / 2 and (
            runnable or late > window / 4 or now_preempted > preempted
            or now_waited - waited > window / 4)

    def _pass_locked(self) -> None:
        """Hand the turn to the participant due soonest (a set event: due now)."""
        for turn in self._watching:
            if turn.due and turn.ready():
                heapq.heappush(self._queue, (self._ns, next(self._order), turn))
        while self._queue:
            when, _, turn = heapq.heappop(self._queue)
            if not turn.due:
                continue  # woken already (its event came first)
            turn.due = False
            if turn.watch is not None or turn.check is not None:
                self._watching.remove(turn)
            if when > self._ns:
                self._ns = when
                self._moved.notify_all()
            turn.go.set()
            return
        self._moved.notify_all()  # no participant left

    def _joined(self, turn: _Turn) -> None:
        """A participant starts: it runs when its turn comes (now, after the others due)."""
        with self._lock:
            heapq.heappush(self._queue, (self._ns, next(self._order), turn))

    def _enter(self, turn: _Turn) -> None:
        with self._lock:
            self._participants.add(threading.get_ident())
        self._await(turn)

    def _leave(self) -> None:
        """A participant ends: the turn passes on."""
        with self._lock:
            self._participants.discard(threading.get_ident())
            self._pass_locked()


class _Participant(threading.Thread):
    """A thread that runs in its virtual clock's turns."""

    def __init__(self, clock: VirtualClock, target: Callable[[], object], name: str) -> None:
        super().__init__(name=name, daemon=True)
        self._clock = clock
        self._work = target
        self._turn = _Turn()
        self.ended = threading.Event()  # set once `target` has returned or raised

    def start(self) -> None:
        self._clock._joined(self._turn)
        super().start()

    def run(self) -> None:
        self._clock._enter(self._turn)
        try:
            self._work()
        except BaseException as exc:  # kept for the run's verdict
            self._clock.failures.append((self.name, exc))
        finally:
            self.ended.set()
            self._clock._leave()
