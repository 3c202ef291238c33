"""One Settings object for the server (pydantic-settings), from ARMTWIN_* environment
variables and flags (flags win). Each field carries its help text: `armtwin serve --help`
prints them, and the table in docs/server.md is made from them."""

from __future__ import annotations

import argparse
import re
from collections.abc import Mapping, Sequence
from contextvars import ContextVar
from pathlib import Path
from typing import Annotated, Any, Literal
from urllib.parse import urlsplit

from pydantic import Field, ValidationError, field_validator, model_validator
from pydantic_settings import (
    BaseSettings,
    EnvSettingsSource,
    NoDecode,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
)

from twin.arguments import Parser
from twin.cell.packml import Shifts
from twin.errors import InvalidInput

#: a Sparkplug group, edge node or host id as armtwin takes them
SPARKPLUG_ID = re.compile(r"[A-Za-z0-9_.-]{1,64}")

#: settings that are secrets: never a flag, which every user of the machine sees in `ps`
SECRETS = ("admin_token", "webhook_secret")
#: the environment `Settings.load` reads (None: the process's own)
_ENVIRON: ContextVar[Mapping[str, str] | None] = ContextVar("environ", default=None)


def _setting(default: object, text: str) -> Any:
    """A field with its help text (the one place each setting is described)."""
    return Field(default=default, description=text)


class Settings(BaseSettings):
    """The server's settings: defaults, then ARMTWIN_<NAME> environment variables, then
    --<name> flags. Each field's help text is its documentation (`armtwin serve --help`
    prints it; docs/server.md's table is checked against it).

    The admin token is a secret: it comes from ARMTWIN_ADMIN_TOKEN or from a file
    (--admin-token-file), never a flag, which every user of the machine would see in `ps`."""

    model_config = SettingsConfigDict(env_prefix="ARMTWIN_", frozen=True, extra="forbid",
                                      allow_inf_nan=False)

    host: str = _setting("127.0.0.1", "where the API listens (loopback only by default)")
    port: int = _setting(8080, "the API's port")
    viser_port: int = _setting(8081, "viser's own port, on 127.0.0.1 only, answering only the "
                               "API's proxy (a per-start secret): browsers reach the 3D view "
                               "through the API at /view/")
    data_dir: Path = _setting(Path("data"), "SQLite files (twin.db, cell.db, tokens.db), the "
                              "emulator's pty link and log; 0700")
    scenarios_dir: Path = _setting(Path("scenarios"), "the scenario files (TOML) the "
                                   "dashboard's Scenarios panel and POST /scenarios/runs "
                                   "offer; runs are kept in <data_dir>/scenarios")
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
    cors_origins: Annotated[tuple[str, ...], NoDecode] = _setting(
        (), "comma-separated browser origins allowed (unset: CORS closed)")
    allowed_hosts: Annotated[tuple[str, ...], NoDecode] = _setting(
        (), "comma-separated host names the API answers to besides loopback, the listen "
        "address and this machine's name (others: 400, against DNS rebinding)")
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
    mode: Literal["manual", "auto"] = _setting(
        "manual", "the operating mode at start: manual (the operator's jogs and plans own the "
        "arm) or auto (the cell's sequencer does); PUT /mode switches it")
    admin_token_file: Path | None = _setting(None, "a file holding the admin token (instead of "
                                             "ARMTWIN_ADMIN_TOKEN); it replaces the previous "
                                             "one")
    header_timeout: float = _setting(10.0, "seconds a client has to send a request's headers")
    body_timeout: float = _setting(30.0, "seconds a client has, once its headers are in, to "
                                   "send the request's body")
    max_connections: int = _setting(1000, "open connections at most for any request; 32 "
                                    "more serve only the e-stop; a new one beyond is closed "
                                    "at once")
    webhooks: Annotated[tuple[str, ...], NoDecode] = _setting(
        (), "comma-separated http(s) URLs told of each piece done and each job complete "
        "(signed with ARMTWIN_WEBHOOK_SECRET, retried with backoff; docs/server.md: webhooks)")
    webhook_secret: str | None = _setting(None, "the webhooks' shared secret (16+ "
                                          "characters), from ARMTWIN_WEBHOOK_SECRET only")
    opcua_port: int | None = _setting(None, "serve OPC UA (the Robotics companion "
                                      "specification and the cell; docs/plant-floor.md) on "
                                      "this port; unset: no OPC UA")
    opcua_host: str = _setting("127.0.0.1", "where OPC UA listens (loopback by default); "
                               "beyond loopback only Basic256Sha256 with trusted client "
                               "certificates is offered (`armtwin opcua trust`)")
    robot_manufacturer: str = _setting("armtwin", "the arm's manufacturer, as OPC UA tells it")
    robot_model: str = _setting("armtwin 4-axis suction handler", "the arm's model, as OPC UA "
                                "tells it")
    robot_serial: str = _setting("", "the arm's serial number, as OPC UA tells it")
    mqtt_url: str | None = _setting(None, "be a Sparkplug B edge node on this MQTT broker "
                                    "(mqtt://HOST[:PORT], mqtts:// with --mqtt-ca; "
                                    "docs/plant-floor.md); unset: no MQTT")
    mqtt_credentials: Path | None = _setting(None, "a file with the broker's user name and "
                                             "password, a line each")
    mqtt_ca: Path | None = _setting(None, "the CA certificate mqtts:// checks the broker with "
                                    "(default: the system's)")
    sparkplug_group: str = _setting("armtwin", "the Sparkplug group id (the line, the plant)")
    sparkplug_node: str = _setting("cell-1", "the Sparkplug edge node id: this cell's name on "
                                   "the broker")
    sparkplug_primary_host: str | None = _setting(None, "the primary host application's id: "
                                                  "births wait for its STATE online")
    dashboard_url: str | None = _setting(None, "where operators reach this cell's dashboard "
                                         "(http[s]://...), told to the fleet (armtwin fleet) "
                                         "in the Sparkplug birth; default: this server's own "
                                         "address")
    shifts: Annotated[tuple[str, ...], NoDecode] = _setting(
        ("06:00", "14:00", "22:00"), "comma-separated local times of day (HH:MM) the shifts "
        "start at: the OEE's periods (docs/plant-floor.md: the cell as a line machine)")
    ideal_cycle_s: float = _setting(5.0, "the cell's ideal cycle time, s a piece: the OEE's "
                                    "performance is measured against it")

    @field_validator("cors_origins", "allowed_hosts", "webhooks", "shifts", mode="before")
    @classmethod
    def _origins(cls, value: object) -> object:
        if isinstance(value, str):
            return tuple(o.strip() for o in value.split(",") if o.strip())
        return value

    @field_validator("serial_port", "admin_token", "firmware", "admin_token_file",
                     "webhook_secret", "mqtt_url", "mqtt_credentials", "mqtt_ca",
                     "sparkplug_primary_host", "dashboard_url", mode="before")
    @classmethod
    def _unset(cls, value: object) -> object:
        return None if value == "" else value  # an empty variable is an unset one

    @model_validator(mode="after")
    def _check(self) -> Settings:
        if not 0 < self.port < 65536 or not 0 < self.viser_port < 65536:
            raise InvalidInput("ports must be in 1..65535")
        if self.opcua_port is not None and not 0 < self.opcua_port < 65536:
            raise InvalidInput("opcua_port must be in 1..65535")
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
        for url in self.webhooks:
            parts = urlsplit(url)
            if parts.scheme not in ("http", "https") or not parts.hostname:
                raise InvalidInput(f"webhooks: {url!r} is not an http(s) URL")
        if self.webhooks and (self.webhook_secret is None or len(self.webhook_secret) < 16):
            raise InvalidInput("webhooks need ARMTWIN_WEBHOOK_SECRET, 16+ characters: the "
                               "receiver checks each call's signature with it")
        if not 0.1 <= self.header_timeout <= 600 or not 0.1 <= self.body_timeout <= 3600 or \
                self.max_connections < 10:
            raise InvalidInput("header_timeout in [0.1, 600] s, body_timeout in [0.1, 3600] s, "
                               "max_connections >= 10")
        Shifts(self.shifts)  # (InvalidInput names the bad one)
        if self.mqtt_url is not None:
            parts = urlsplit(self.mqtt_url)
            if parts.scheme not in ("mqtt", "mqtts") or not parts.hostname:
                raise InvalidInput(f"mqtt_url: {self.mqtt_url!r} is not mqtt://HOST[:PORT] "
                                   f"or mqtts://HOST[:PORT]")
        if self.dashboard_url is not None and (
                urlsplit(self.dashboard_url).scheme not in ("http", "https") or
                not urlsplit(self.dashboard_url).hostname):
            raise InvalidInput(f"dashboard_url: {self.dashboard_url!r} is not http[s]://HOST...")
        for name in ("mqtt_credentials", "mqtt_ca"):
            path = getattr(self, name)
            if path is not None and not path.is_file():
                raise InvalidInput(f"{name}: {path} is not a file")
        for name in ("sparkplug_group", "sparkplug_node", "sparkplug_primary_host"):
            value = getattr(self, name)
            if value is not None and not SPARKPLUG_ID.fullmatch(value):
                raise InvalidInput(f"{name}: {value!r} must be 1-64 of A-Z a-z 0-9 _ - . "
                                   f"(Sparkplug ids: no /, + or #)")
        if not 0.1 <= self.ideal_cycle_s <= 3600:
            raise InvalidInput("ideal_cycle_s must be in [0.1, 3600]")
        return self

    @classmethod
    def settings_customise_sources(cls, settings_cls: type[BaseSettings],
                                   init_settings: PydanticBaseSettingsSource,
                                   env_settings: PydanticBaseSettingsSource,
                                   dotenv_settings: PydanticBaseSettingsSource,
                                   file_secret_settings: PydanticBaseSettingsSource
                                   ) -> tuple[PydanticBaseSettingsSource, ...]:
        """The flags (given as init values), then the environment; no .env file."""
        environ = _ENVIRON.get()
        return (init_settings, env_settings if environ is None
                else _Environment(settings_cls, environ))

    @classmethod
    def load(cls, argv: Sequence[str] = (), environ: Mapping[str, str] | None = None
             ) -> Settings:
        """Defaults, overridden by ARMTWIN_<FIELD> variables (of `environ`, default the
        process's), overridden by --<field> flags; InvalidInput names a bad one."""
        argv = list(argv)
        if any(a == "--admin-token" or a.startswith("--admin-token=") for a in argv):
            raise InvalidInput("--admin-token would show the secret in `ps`: set "
                               "ARMTWIN_ADMIN_TOKEN or pass --admin-token-file FILE")
        if any(a == "--webhook-secret" or a.startswith("--webhook-secret=") for a in argv):
            raise InvalidInput("--webhook-secret would show the secret in `ps`: set "
                               "ARMTWIN_WEBHOOK_SECRET")
        parsed, unknown = parser().parse_known_args(argv)
        if unknown:
            raise InvalidInput(f"unknown option(s): {' '.join(unknown)} (armtwin serve --help "
                               f"lists them)")
        flags = {name: raw for name, raw in vars(parsed).items() if raw is not None}
        reset = _ENVIRON.set(environ)
        try:
            settings = cls(**flags)
            if settings.admin_token_file is not None:
                path = settings.admin_token_file
                try:
                    mode = path.stat().st_mode & 0o777
                    if mode & 0o077:
                        raise InvalidInput(f"admin_token_file: {path} can be read by others "
                                           f"(mode {mode:04o}): `chmod 600 {path}` first")
                    token = path.read_text().strip()
                except OSError as exc:
                    raise InvalidInput(f"admin_token_file: {exc}") from None
                settings = cls(**flags, admin_token=token)
        except ValidationError as exc:
            raise InvalidInput("; ".join(_problem(e) for e in exc.errors())) from None
        finally:
            _ENVIRON.reset(reset)
        return settings


class _Environment(EnvSettingsSource):
    """ARMTWIN_<NAME> variables of a given mapping instead of the process's."""

    def __init__(self, settings_cls: type[BaseSettings], environ: Mapping[str, str]) -> None:
        self._given = environ
        super().__init__(settings_cls)

    def _load_env_vars(self) -> Mapping[str, str | None]:
        return {key.lower(): value for key, value in self._given.items()}


def _problem(error: Any) -> str:
    """One validation error in words: the setting and what is wrong."""
    where = ".".join(str(p) for p in error["loc"]) or "settings"
    message = str(error["msg"]).removeprefix("Value error, ")
    return f"{where}: {message}" if error["loc"] else message


def parser() -> argparse.ArgumentParser:
    """`armtwin serve`'s flags, with each setting's help text and default."""
    described = Parser(
        prog="armtwin serve", add_help=False,
        description="Run the twin: the emulator (unless --serial-port), the control loop, the "
                    "HTTP API, the dashboard and the 3D view. Every setting is also read from "
                    "ARMTWIN_<NAME> (flags win).")
    for name, f in Settings.model_fields.items():
        if name in SECRETS:
            continue  # a secret: the environment (or --admin-token-file) only
        described.add_argument(f"--{name.replace('_', '-')}", dest=name, default=None,
                               metavar=name.upper(), help=f"{f.description} "
                               f"(default: {_shown(f.default, 'unset')}; "
                               f"ARMTWIN_{name.upper()})")
    return described


def settings_table() -> str:
    """The settings as docs/server.md's Markdown table (a test keeps the page equal to it)."""
    rows = ["Settings (flag, or the environment variable `ARMTWIN_<NAME>`; flags win; "
            "`armtwin serve --help`\nprints the same, from `server/settings.py`):", "",
            "| flag | default | meaning |", "| --- | --- | --- |"]
    for name, f in Settings.model_fields.items():
        flag = (f"`ARMTWIN_{name.upper()}` (environment only)" if name in SECRETS
                else f"`--{name.replace('_', '-')}`")
        rows.append(f"| {flag} | {_shown(f.default, '(unset)')} | {f.description} |")
    return "\n".join(rows)


def _shown(default: object, unset: str) -> str:
    """A setting's default as the help and docs/server.md show it."""
    if isinstance(default, tuple):
        default = ",".join(default)
    return unset if default in (None, "") else str(default)
