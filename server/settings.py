"""One Settings object for the server, from flags and ARMTWIN_* environment variables
(flags win). Each field carries its help text: `armtwin serve --help` prints them."""

from __future__ import annotations

import argparse
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from twin.cli import Parser
from twin.errors import InvalidInput


def _setting(default: object, text: str) -> Any:
    """A field with its help text (the one place each setting is described)."""
    return field(default=default, metadata={"help": text})


@dataclass(frozen=True)
class Settings:
    """The server's settings: defaults, then ARMTWIN_<NAME> environment variables, then
    --<name> flags. Each field's help text is its documentation (`armtwin serve --help`
    prints it; the README's table is checked against it).

    The admin token is a secret: it comes from ARMTWIN_ADMIN_TOKEN or from a file
    (--admin-token-file), never a flag, which every user of the machine would see in `ps`."""

    host: str = _setting("127.0.0.1", "where the API listens (loopback only by default)")
    port: int = _setting(8080, "the API's port")
    viser_port: int = _setting(8081, "viser's own port, on 127.0.0.1 only: browsers reach the "
                               "3D view through the API at /view/")
    data_dir: Path = _setting(Path("data"), "SQLite files (twin.db, cell.db, tokens.db), the "
                              "emulator's pty link and log; 0700")
    serial_port: str | None = _setting(None, "a real controller (/dev/ttyACM0, "
                                       "/dev/serial/by-id/..., any pyserial URL); unset: the "
                                       "emulator")
    firmware: Path | None = _setting(None, "with the emulator: run this firmware build "
                                     "(firmware/build/armtwin.elf, from `make firmware`) on a "
                                     "simulated ATmega2560 in place of the Python controller "
                                     "model")
    baudrate: int = _setting(1_000_000, "the serial link's baud rate")
    rate_hz: float = _setting(100.0, "the control loop's rate, Hz")
    admin_token: str | None = _setting(None, "the admin token (16+ characters), from "
                                       "ARMTWIN_ADMIN_TOKEN only; unset: generated on a first "
                                       "start and printed")
    cors_origins: tuple[str, ...] = _setting((), "comma-separated browser origins allowed "
                                             "(unset: CORS closed)")
    max_body_bytes: int = _setting(1_000_000, "request body limit, bytes (413 above)")
    lease_seconds: float = _setting(10.0, "the control lease's life without renewal, s")
    telemetry_queue: int = _setting(64, "data frames a WebSocket client may fall behind "
                                    "before the oldest are dropped")
    pieces: int = _setting(1000, "with the emulator: pieces its production line feeds once the "
                           "cell runs")
    holed: float = _setting(0.05, "with the emulator: the fraction of pieces with a hole under "
                            "the first pick point")
    cell_speed: float = _setting(0.96, "the cell's speed override: the fraction of the joints' "
                                 "limits its minimum-time moves are planned at")
    admin_token_file: Path | None = _setting(None, "a file holding the admin token (instead of "
                                             "ARMTWIN_ADMIN_TOKEN); it replaces the previous "
                                             "one")
    header_timeout: float = _setting(10.0, "seconds a client has to send a request's headers")
    max_connections: int = _setting(1000, "open connections at most; a new one beyond is "
                                    "closed at once")

    def __post_init__(self) -> None:
        if not 0 < self.port < 65536 or not 0 < self.viser_port < 65536:
            raise InvalidInput("ports must be in 1..65535")
        if not 1.0 <= self.rate_hz <= 1000.0:
            raise InvalidInput("rate_hz must be in [1, 1000]")
        if self.max_body_bytes < 1024 or self.lease_seconds <= 0 or self.telemetry_queue < 4:
            raise InvalidInput("max_body_bytes >= 1024, lease_seconds > 0, telemetry_queue >= 4")
        if self.pieces < 0 or not 0.0 <= self.holed <= 1.0:
            raise InvalidInput("pieces >= 0 and holed in [0, 1]")
        if self.firmware is not None and (self.serial_port or not self.firmware.is_file()):
            raise InvalidInput(f"firmware: {self.firmware} is not a file (build it with `make "
                               f"firmware`), or a serial port is set too (the firmware runs "
                               f"in the emulator)")
        if not 0.05 <= self.cell_speed <= 1.0:
            raise InvalidInput("cell_speed must be in [0.05, 1]")
        if self.admin_token is not None and len(self.admin_token) < 16:
            raise InvalidInput("ARMTWIN_ADMIN_TOKEN must have at least 16 characters")
        if not 0.1 <= self.header_timeout <= 600 or self.max_connections < 10:
            raise InvalidInput("header_timeout in [0.1, 600] s, max_connections >= 10")

    @classmethod
    def load(cls, argv: Sequence[str] = (), environ: Mapping[str, str] | None = None
             ) -> Settings:
        """Defaults, overridden by ARMTWIN_<FIELD> variables, overridden by --<field> flags."""
        environ = os.environ if environ is None else environ
        values: dict[str, object] = {}
        for f in fields(cls):
            raw = environ.get(f"ARMTWIN_{f.name.upper()}")
            if raw is not None:
                values[f.name] = _convert(f.name, raw)
        argv = list(argv)
        if any(a == "--admin-token" or a.startswith("--admin-token=") for a in argv):
            raise InvalidInput("--admin-token would show the secret in `ps`: set "
                               "ARMTWIN_ADMIN_TOKEN or pass --admin-token-file FILE")
        parsed, unknown = parser().parse_known_args(argv)
        if unknown:
            raise InvalidInput(f"unknown option(s): {' '.join(unknown)} (armtwin serve --help "
                               f"lists them)")
        for name, raw in vars(parsed).items():
            if raw is not None:
                values[name] = _convert(name, raw)
        path = values.get("admin_token_file")
        if isinstance(path, Path):
            try:
                values["admin_token"] = path.read_text().strip()
            except OSError as exc:
                raise InvalidInput(f"admin_token_file: {exc}") from None
        return cls(**values)  # type: ignore[arg-type]


def parser() -> argparse.ArgumentParser:
    """`armtwin serve`'s flags, with each setting's help text and default."""
    described = Parser(
        prog="armtwin serve", add_help=False,
        description="Run the twin: the emulator (unless --serial-port), the control loop, the "
                    "HTTP API, the dashboard and the 3D view. Every setting is also read from "
                    "ARMTWIN_<NAME> (flags win).")
    for f in fields(Settings):
        if f.name == "admin_token":
            continue  # a secret: the environment or --admin-token-file only
        described.add_argument(f"--{f.name.replace('_', '-')}", dest=f.name, default=None,
                               metavar=f.name.upper(), help=f"{f.metadata['help']} "
                               f"(default: {_shown(f.default, 'unset')}; "
                               f"ARMTWIN_{f.name.upper()})")
    return described


def _convert(name: str, raw: str) -> object:
    try:
        if name in ("port", "viser_port", "baudrate", "max_body_bytes", "telemetry_queue",
                    "pieces", "max_connections"):
            return int(raw)
        if name in ("rate_hz", "lease_seconds", "holed", "cell_speed", "header_timeout"):
            return float(raw)
        if name in ("data_dir", "admin_token_file", "firmware"):
            return Path(raw)
        if name == "cors_origins":
            return tuple(o.strip() for o in raw.split(",") if o.strip())
        return raw or None
    except ValueError:
        raise InvalidInput(f"{name}: {raw!r} is not a valid value") from None


def settings_table() -> str:
    """The settings as the README's Markdown table (a test keeps the README equal to it)."""
    rows = ["Settings (flag, or the environment variable `ARMTWIN_<NAME>`; flags win; "
            "`armtwin serve --help`\nprints the same, from `server/settings.py`):", "",
            "| flag | default | meaning |", "| --- | --- | --- |"]
    for f in fields(Settings):
        flag = ("`ARMTWIN_ADMIN_TOKEN` (environment only)" if f.name == "admin_token"
                else f"`--{f.name.replace('_', '-')}`")
        rows.append(f"| {flag} | {_shown(f.default, '(unset)')} | {f.metadata['help']} |")
    return "\n".join(rows)


def _shown(default: object, unset: str) -> str:
    """A setting's default as the help and the README show it."""
    if isinstance(default, tuple):
        default = ",".join(default)
    return unset if default in (None, "") else str(default)
