"""A man in the middle on the serial line: the emulator's pty on one side, a new pty the
twin opens on the other, bytes forwarded both ways by a thread. Whole frames go through as
they are, or as `tamper` rewrites them (a function of the frame, returning its new payload),
or not at all while `swallow` is set (still recorded in `frames`);
`inject` puts forged frames on the twin's side between two frames, `forge_state` a STATE
built from the newest one forwarded, just after it (so always in order)."""

from __future__ import annotations

import os
import select
import threading
import tty
from collections.abc import Callable
from pathlib import Path

from twin.link.framing import Decoder, Frame, encode_frame
from twin.link.protocol import Kind

STATE = Kind.STATE


class WireTap:
    def __init__(self, device: Path | str) -> None:
        self._upstream = os.open(str(device), os.O_RDWR | os.O_NOCTTY)
        tty.setraw(self._upstream)
        self._master, self._slave = os.openpty()  # the slave stays open: no hang-up
        tty.setraw(self._master)
        tty.setraw(self._slave)
        self.path = os.ttyname(self._slave)
        self._pending: list[bytes | Callable[[Frame], bytes]] = []
        self._forwarded: Frame | None = None  # the newest STATE forwarded
        self._lock = threading.Lock()
        self._buffer = b""
        self._decoder = Decoder()
        self.frames: list[Frame] = []  # every frame the controller sent, in order
        self.tamper: Callable[[Frame], bytes] | None = None
        self.swallow = False
        self._running = True
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def inject(self, kind: int, seq: int, payload: bytes) -> None:
        """Send a frame to the twin as if the controller had, at the next frame boundary."""
        with self._lock:
            self._pending.append(encode_frame(kind, seq, payload))

    def forge_state(self, edit: Callable[[Frame], bytes]) -> None:
        """Send the STATE that `edit` makes of the newest STATE forwarded (its payload), with
        the next seq, right after it."""
        def build(last: Frame) -> bytes:
            return encode_frame(last.kind, (last.seq + 1) & 0xFFFF, edit(last))
        with self._lock:
            self._pending.append(build)

    def close(self) -> None:
        self._running = False
        self._thread.join(2.0)
        for fd in (self._upstream, self._master, self._slave):
            os.close(fd)

    def _run(self) -> None:
        while self._running:
            ready, _, _ = select.select([self._upstream, self._master], [], [], 0.01)
            if self._master in ready:
                os.write(self._upstream, os.read(self._master, 4096))
            if self._upstream in ready:
                data = os.read(self._upstream, 4096)
                self.frames += self._decoder.feed(data)
                self._buffer += data
            # forward up to the end of the last whole frame ("...frame 00 | 00 next...")
            cut = self._buffer.rfind(b"\x00\x00") + 1
            with self._lock:
                pending, self._pending = self._pending, []
            if cut > 0 or pending:
                head, self._buffer = self._buffer[:max(cut, 0)], self._buffer[max(cut, 0):]
                tamper = self.tamper
                forwarded = Decoder().feed(head) if head and not self.swallow else []
                if self.swallow:
                    head = b""
                elif tamper is not None:
                    head = b"".join(encode_frame(f.kind, f.seq, tamper(f)) for f in forwarded)
                for frame in forwarded:
                    if frame.kind == STATE:
                        self._forwarded = frame
                ready = [b""]
                for item in pending:
                    if isinstance(item, bytes):
                        ready.append(item)
                    elif self._forwarded is not None:
                        ready.append(item(self._forwarded))
                    else:
                        self._pending.append(item)  # no STATE yet: at the next boundary
                os.write(self._master, head + b"".join(ready))
