"""One Settings object for the server, from flags and ARMTWIN_* environment variables
(flags win). Every field is documented in the README's table."""

from __future__ import annotations

import argparse
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path

from twin.errors import InvalidInput


@dataclass(frozen=True)
class Settings:
    """host/port: the HTTP API (127.0.0.1 only unless set); viser_port: the 3D view;
    data_dir: SQLite files and the emulator's pty link; serial_port: a real controller
    (None: start the emulator); baudrate; rate_hz: the control loop; admin_token: use this
    admin token instead of generating one; cors_origins: allowed browser origins (none: CORS
    closed); max_body_bytes: request size limit; lease_seconds: the control lease's life
    without renewal; telemetry_queue: frames a slow WebSocket client may fall behind; pieces,
    holed: the emulated production line's stream (how many pieces it feeds once the cell
    runs, the fraction with a hole under the first pick point); cell_speed: the cell's speed
    override, the fraction of the joints' limits its minimum-time moves are planned at;
    header_timeout: seconds a client has to send a request's headers; max_connections: open
    connections at most (beyond, new ones are closed at once).

    The admin token is a secret: it comes from ARMTWIN_ADMIN_TOKEN or from a file
    (--admin-token-file), never a flag, which every user of the machine would see in `ps`."""

    host: str = "127.0.0.1"
    port: int = 8080
    viser_port: int = 8081
    data_dir: Path = Path("data")
    serial_port: str | None = None
    baudrate: int = 1_000_000
    rate_hz: float = 100.0
    admin_token: str | None = None
    cors_origins: tuple[str, ...] = field(default_factory=tuple)
    max_body_bytes: int = 1_000_000
    lease_seconds: float = 10.0
    telemetry_queue: int = 64
    pieces: int = 1000
    holed: float = 0.05
    cell_speed: float = 0.96
    admin_token_file: Path | None = None
    header_timeout: float = 10.0
    max_connections: int = 1000

    def __post_init__(self) -> None:
        if not 0 < self.port < 65536 or not 0 < self.viser_port < 65536:
            raise InvalidInput("ports must be in 1..65535")
        if not 1.0 <= self.rate_hz <= 1000.0:
            raise InvalidInput("rate_hz must be in [1, 1000]")
        if self.max_body_bytes < 1024 or self.lease_seconds <= 0 or self.telemetry_queue < 4:
            raise InvalidInput("max_body_bytes >= 1024, lease_seconds > 0, telemetry_queue >= 4")
        if self.pieces < 0 or not 0.0 <= self.holed <= 1.0:
            raise InvalidInput("pieces >= 0 and holed in [0, 1]")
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
        parser = argparse.ArgumentParser(prog="armtwin serve", add_help=False)
        for f in fields(cls):
            if f.name != "admin_token":
                parser.add_argument(f"--{f.name.replace('_', '-')}", dest=f.name, default=None)
        parsed, unknown = parser.parse_known_args(argv)
        if unknown:
            raise InvalidInput(f"unknown option(s): {' '.join(unknown)}")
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


def _convert(name: str, raw: str) -> object:
    try:
        if name in ("port", "viser_port", "baudrate", "max_body_bytes", "telemetry_queue",
                    "pieces", "max_connections"):
            return int(raw)
        if name in ("rate_hz", "lease_seconds", "holed", "cell_speed", "header_timeout"):
            return float(raw)
        if name in ("data_dir", "admin_token_file"):
            return Path(raw)
        if name == "cors_origins":
            return tuple(o.strip() for o in raw.split(",") if o.strip())
        return raw or None
    except ValueError:
        raise InvalidInput(f"{name}: {raw!r} is not a valid value") from None
