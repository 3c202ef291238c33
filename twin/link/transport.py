"""The host's serial link: any pyserial port or URL, a reader thread, reconnection.

    link = SerialLink("/dev/ttyACM0")          # or a pty path, or "loop://"
    link.start()
    seq = link.send(Enable(True))
    link.wait_ack(seq, timeout=0.5)
    state, received_at = link.latest()         # newest State and its monotonic receive time

The reader thread owns the blocking reads and feeds the framing Decoder; `send` may be
called from any thread. A port that vanishes (unplugged, emulator gone) raises LinkDown to
senders while the reader reopens it with exponential backoff; nothing else stops.
"""

from __future__ import annotations

import contextlib
import statistics
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, cast

import serial

from ..clock import REAL, Clock
from ..errors import LinkDown, LinkTimeout
from .framing import Decoder, DecoderStats, encode_frame
from .plausibility import Plausibility
from .protocol import (
    Ack,
    ControllerState,
    Message,
    Part,
    ProtocolError,
    State,
    Status,
    decode,
    encode,
)

#: a command frame's acknowledgement times kept for the latency figures
LATENCY_WINDOW = 10_000
#: STATE frames refused as not newer for this long (s, receive time) may mean the reference
#: is wrong: a frame from the future was taken, or the controller restarted unseen. The next
#: frame is then taken as a restart of the controller (which the twin treats as a lost
#: position), if it fits one of the two; a replay of frames older than those does not
REFUSED_REBASE_S = 0.5
#: how far a restarted controller's first frame may be ahead of the receive time since the
#: last frame taken (us): its clock started after that frame, give or take the line's delays
RESTART_SLACK_US = 50_000
#: the shortest STATE period the protocol allows (CONFIGURE's feedback_hz <= 2000), us
MIN_STATE_PERIOD_US = 500


@dataclass(frozen=True)
class LinkStats:
    """Counters since start. frames_rx/tx: good frames; crc_errors, malformed, resyncs: from
    the decoder; dropped: state frames missing from the controller's sequence; replayed: state
    frames not newer than the last one taken (a duplicate, a replay, out of order: never
    delivered); protocol_errors: frames of unknown shape or with a non-finite float;
    implausible: state frames whose values no arm could have (twin/link/plausibility.py: never
    delivered), and last_implausible why the last one was refused; controller_restarts:
    times the controller's device clock started again (a reboot: its position is lost);
    controller_rx_overruns, controller_rx_errors, controller_reset_cause: from its STATUS
    frames, its UART's overruns and every receive loss, summed, and its last reset's cause;
    rtt_ms_p50/p99: send-to-acknowledgement round trip over the last LATENCY_WINDOW
    commands; reconnects; connected; last_error."""

    frames_rx: int
    frames_tx: int
    crc_errors: int
    malformed: int
    resyncs: int
    dropped: int
    replayed: int
    protocol_errors: int
    implausible: int
    last_implausible: str
    controller_restarts: int
    controller_rx_overruns: int
    controller_rx_errors: int
    controller_reset_cause: int | None
    rtt_ms_p50: float | None
    rtt_ms_p99: float | None
    reconnects: int
    connected: bool
    last_error: str

    @property
    def errors(self) -> int:
        """Every frame lost or refused on the line, both ways (what LINK_ERRORS' rate counts)."""
        return (self.crc_errors + self.malformed + self.dropped + self.protocol_errors
                + self.replayed + self.implausible + self.controller_rx_errors)


class SerialLink:
    """A framed, checksummed link to the controller over a pyserial port."""

    def __init__(self, url: str, baudrate: int = 1_000_000, *, backoff: float = 0.05,
                 max_backoff: float = 2.0, clock: Clock = REAL,
                 plausibility: Plausibility | None = None,
                 opener: Callable[[], Any] | None = None) -> None:
        """plausibility: the bounds a STATE frame must keep to be delivered (None: any
        finite frame in order is); opener: opens the port instead of pyserial's URL handlers
        (an in-process wire's host end, twin/link/wire.py; `url` then only names it)."""
        self.url, self.opener, self.plausibility = url, opener, plausibility
        self.baudrate = baudrate
        self.backoff, self.max_backoff = backoff, max_backoff
        self.clock = clock
        self._port: serial.Serial | None = None
        self._lock = threading.Lock()  # guards the port and the counters below
        self._changed = threading.Condition(self._lock)
        self._thread: threading.Thread | None = None
        self._closing = False
        self._seq = 0
        self._sent: dict[int, float] = {}
        self._acks: dict[int, Ack] = {}
        self._rtts: deque[float] = deque(maxlen=LATENCY_WINDOW)
        self._latest: tuple[State, float] | None = None
        self._part: tuple[Part, float] | None = None
        self._last_state: tuple[int, int] | None = None  # (seq, device time us) taken last
        self._before_last_us: int | None = None  # the device time of the one taken before
        self._taken_at = 0.0  # when the last STATE taken was received (s)
        self._refused_first: tuple[float, int] | None = None  # (received s, device us)
        self._reopened = False  # the port was reopened since the last STATE taken
        self._decoder = Decoder()
        self._decoded = DecoderStats()
        self._frames_tx = 0
        self._dropped = 0
        self._replayed = 0
        self._restarts = 0
        self._status: Status | None = None  # the last STATUS; its losses summed:
        self._controller_lost = [0, 0]
        self._protocol_errors = 0
        self._implausible = 0
        self._last_implausible = ""
        self._reconnects = -1
        self._last_error = "not started"
        self._percentiles: tuple[float | None, float | None] = (None, None)
        self._percentiles_time = -1.0

    def __enter__(self) -> SerialLink:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> None:
        """Start the reader thread; it opens the port (and reopens it whenever it vanishes)."""
        if self._thread is None:
            self._thread = self.clock.thread(self._run, "serial-link")
            self._thread.start()

    def close(self) -> None:
        self._closing = True
        if self._thread is not None:
            self.clock.join(self._thread, 2.0)
        self._disconnect("closed")

    @property
    def connected(self) -> bool:
        return self._port is not None

    def wait_connected(self, timeout: float) -> None:
        """Block until the port is open; LinkDown after `timeout` s."""
        with self._changed:
            if not self.clock.wait_for(self._changed, lambda: self._port is not None, timeout):
                raise LinkDown(f"{self.url}: not connected after {timeout} s "
                               f"({self._last_error})", reason=self._last_error)

    # -- sending -------------------------------------------------------------------------------

    def send(self, message: Message) -> int:
        """Frame and write a message; returns its sequence number. LinkDown if not open."""
        kind, payload = encode(message)
        with self._lock:
            if self._port is None:
                raise LinkDown(f"{self.url} is not connected ({self._last_error})",
                               reason=self._last_error)
            self._seq = (self._seq + 1) & 0xFFFF
            seq = self._seq
            frame = encode_frame(kind, seq, payload)
            self._sent[seq] = self.clock.now()
            if len(self._sent) > 4096:  # never acknowledged: forget the oldest
                self._sent.pop(next(iter(self._sent)))
            try:
                self._port.write(frame)
            except (serial.SerialException, OSError) as exc:
                self._drop_port(f"write failed: {exc}")
                raise LinkDown(f"{self.url}: {exc}", reason=str(exc)) from exc
            self._frames_tx += 1
        return seq

    def wait_ack(self, seq: int, timeout: float) -> Ack:
        """The acknowledgement of frame `seq`; LinkTimeout when none comes in time."""
        with self._changed:
            if not self.clock.wait_for(self._changed, lambda: seq in self._acks, timeout):
                raise LinkTimeout(f"no acknowledgement of frame {seq} within {timeout} s")
            return self._acks.pop(seq)

    # -- receiving -----------------------------------------------------------------------------

    def latest(self) -> tuple[State, float] | None:
        """The newest State frame and its receive time (the link's clock, s), or None."""
        return self._latest

    def latest_part(self) -> tuple[Part, float] | None:
        """The newest PART report (the station's vision) and its receive time, or None."""
        return self._part

    def wait_state(self, predicate: Callable[[State], bool], timeout: float) -> State:
        """The first State received from now on that satisfies predicate; LinkTimeout."""
        with self._changed:
            start = self._latest[1] if self._latest else -1.0
            ok = self.clock.wait_for(self._changed, lambda: self._latest is not None
                                     and self._latest[1] > start
                                     and predicate(self._latest[0]), timeout)
            if not ok:
                raise LinkTimeout(f"no matching state within {timeout} s")
            assert self._latest is not None
            return self._latest[0]

    def stats(self) -> LinkStats:
        """Counters now; the round-trip percentiles are recomputed at most every 0.5 s."""
        with self._lock:
            now = self.clock.now()
            if now - self._percentiles_time > 0.5 or len(self._rtts) < 100:
                rtts = sorted(self._rtts)
                self._percentiles = (
                    statistics.median(rtts) * 1e3 if rtts else None,
                    rtts[min(len(rtts) - 1, int(0.99 * len(rtts)))] * 1e3 if rtts else None)
                self._percentiles_time = now
            d = self._decoded
            live = self._decoder.stats
            return LinkStats(
                frames_rx=d.frames + live.frames, frames_tx=self._frames_tx,
                crc_errors=d.crc_errors + live.crc_errors, malformed=d.malformed + live.malformed,
                resyncs=d.resyncs + live.resyncs, dropped=self._dropped,
                replayed=self._replayed, protocol_errors=self._protocol_errors,
                implausible=self._implausible, last_implausible=self._last_implausible,
                controller_restarts=self._restarts,
                controller_rx_overruns=self._controller_lost[0],
                controller_rx_errors=self._controller_lost[1],
                controller_reset_cause=None if self._status is None
                else int(self._status.reset_cause),
                rtt_ms_p50=self._percentiles[0], rtt_ms_p99=self._percentiles[1],
                reconnects=max(self._reconnects, 0), connected=self._port is not None,
                last_error=self._last_error)

    def _run(self) -> None:
        delay = self.backoff
        while not self._closing:
            port = self._port
            if port is None:
                if self._open():
                    delay = self.backoff
                else:
                    self.clock.sleep(delay)
                    delay = min(delay * 2.0, self.max_backoff)
                continue
            try:
                data = port.read(port.in_waiting or 1)
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                # pyserial: "device reports readiness to read but returned no data" = unplugged
                self._disconnect(f"read failed: {exc}")
                continue
            if data:
                self._handle(data)

    def _open(self) -> bool:
        try:
            # every URL handler (loop://, socket://, a device) has Serial's interface
            port = cast(serial.Serial, self.opener() if self.opener else serial.serial_for_url(
                self.url, baudrate=self.baudrate, timeout=0.02, write_timeout=0.5))
        except (serial.SerialException, OSError, ValueError) as exc:
            self._last_error = f"open failed: {exc}"
            return False
        with self._changed:
            self._port = port
            self._decoder = Decoder()
            self._reopened = True
            self._reconnects += 1
            self._last_error = ""
            self._changed.notify_all()
        return True

    def _drop_port(self, reason: str) -> None:
        """Forget a broken port (the reader reopens it). Call with or without the lock."""
        port, self._port = self._port, None
        self._last_error = reason
        if port is not None:
            with contextlib.suppress(serial.SerialException, OSError):
                port.close()
            d, live = self._decoded, self._decoder.stats
            d.frames += live.frames
            d.crc_errors += live.crc_errors
            d.malformed += live.malformed
            d.resyncs += live.resyncs
            self._decoder = Decoder()

    def _disconnect(self, reason: str) -> None:
        with self._lock:
            self._drop_port(reason)

    def _handle(self, data: bytes) -> None:
        now = self.clock.now()
        with self._changed:  # decoded under the lock: stats() never counts a frame whose
            frames = self._decoder.feed(data)  # message is not taken yet
            if not frames:
                return
            for frame in frames:
                try:
                    message = decode(frame)
                except ProtocolError:
                    self._protocol_errors += 1
                    continue
                if isinstance(message, State):
                    if self._take_state(frame.seq, message, now):
                        self._latest = (message, now)
                elif isinstance(message, Part):
                    self._part = (message, now)
                elif isinstance(message, Status):
                    self._take_status(message)
                elif isinstance(message, Ack):
                    sent = self._sent.pop(message.seq, None)
                    if sent is not None:
                        self._rtts.append(now - sent)
                    self._acks[message.seq] = message
                    if len(self._acks) > 4096:
                        self._acks.pop(next(iter(self._acks)))
            self._changed.notify_all()

    def _take_status(self, status: Status) -> None:
        """Add what the controller lost since its last STATUS (call with the lock); a count
        that went back wrapped or restarted."""
        last = (0, 0) if self._status is None else self._status.lost
        for i, (now, before) in enumerate(zip(status.lost, last, strict=True)):
            self._controller_lost[i] += now - before if now >= before else now
        self._status = status

    def _take_state(self, seq: int, state: State, now: float) -> bool:
        """Whether a STATE frame is newer than the last one taken (call with the lock).

        The device clock orders frames: one whose time does not advance (within half the
        u32 range) is a duplicate, a replay or late, counted in `replayed` and never
        delivered. Seq gaps count lost frames, except where the seq jumps further than the
        device time allows (a corrupted or forged seq: counted as replayed). A controller in
        BOOT after running is a restart; so is a clock that went back in the first frame
        after the port was reopened (a board that resets on connect), or a run of refused
        frames longer than REFUSED_REBASE_S that fits a restart (`_rebase_fits`). A frame in
        order whose values are not plausible (against the last taken, unless the controller
        restarted or the port was reopened) is counted in `implausible` and not taken."""
        last = self._last_state
        if last is None:
            if self._implausible_now(state, None, 0):
                return False
            self._last_state, self._reopened = (seq, state.device_time_us), False
            self._taken_at = now
            return True
        last_seq, last_time = last
        elapsed = (state.device_time_us - last_time) & 0xFFFFFFFF
        gap = (seq - last_seq) & 0xFFFF
        restarted = state.state == ControllerState.BOOT and self._latest is not None and \
            self._latest[0].state != ControllerState.BOOT
        if elapsed == 0 or elapsed >= 0x80000000:
            if not (restarted or self._reopened or self._rebase_fits(state, now)):
                self._replayed += 1
                if self._refused_first is None:
                    self._refused_first = (now, state.device_time_us)
                return False
            restarted = True
        previous = None if restarted or self._reopened or self._latest is None else \
            self._latest[0]
        if self._implausible_now(state, previous, elapsed):
            return False
        self._refused_first, self._reopened = None, False
        self._before_last_us = None if restarted else last_time
        self._last_state, self._taken_at = (seq, state.device_time_us), now
        if restarted:
            self._restarts += 1
        elif gap == 0 or gap >= 0x8000:
            self._replayed += 1  # the seq went back while the clock went on: not a loss
        elif gap > 1:
            # as many lost frames as the elapsed time allows at the top feedback rate
            if gap - 1 <= elapsed // MIN_STATE_PERIOD_US + 1:
                self._dropped += gap - 1
            else:
                self._replayed += 1
        return True

    def _rebase_fits(self, state: State, now: float) -> bool:
        """Whether a frame refused as not newer, after REFUSED_REBASE_S of such frames, may
        be taken as a new reference (call with the lock): when the run's first frame has a
        clock that started after the last frame taken (a controller that restarted unseen),
        or when this frame lies between the last two taken (the last one was from the
        future). Frames older than those (a replay, looped or not) never rebase."""
        if self._refused_first is None or now - self._refused_first[0] <= REFUSED_REBASE_S:
            return False
        first_at, first_us = self._refused_first
        if first_us <= (first_at - self._taken_at) * 1e6 + RESTART_SLACK_US:
            return True
        if self._before_last_us is None or self._last_state is None:
            return False
        after = (state.device_time_us - self._before_last_us) & 0xFFFFFFFF
        before = (self._last_state[1] - state.device_time_us) & 0xFFFFFFFF
        return 0 < after < 0x80000000 and 0 < before < 0x80000000

    def _implausible_now(self, state: State, last: State | None, elapsed_us: int) -> bool:
        """Whether the plausibility bounds refuse `state` (counted, with why)."""
        if self.plausibility is None:
            return False
        why = self.plausibility.check(state, last, elapsed_us)
        if why is None:
            return False
        self._implausible += 1
        self._last_implausible = why
        return True
