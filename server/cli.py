"""The `armtwin` command: `armtwin serve` runs the server, `armtwin token` makes and lists
tokens, `armtwin opcua` keeps the OPC UA gateway's certificates, `armtwin fleet` watches
every cell on an MQTT broker, `armtwin openapi` prints the API's document; every other
subcommand is the core's (`twin.cli`: fk, ik, plan, demo, emulate), which knows nothing of
the server."""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from twin import cli as twin_cli
from twin.arguments import Parser
from twin.errors import ArmtwinError

SERVER_COMMANDS = {
    "serve": "run the twin: emulator (or --serial-port), control loop, API, dashboard, 3D view "
             "(armtwin serve --help lists its settings)",
    "token": "create or list tokens in the data folder (e.g. a new admin token)",
    "opcua": "the OPC UA gateway's certificates: trust a client's, list them, print the "
             "server's (for the PLC's trust list)",
    "fleet": "every armtwin cell on an MQTT broker on one page (a Sparkplug B host "
             "application: armtwin fleet --mqtt-url mqtt://HOST; armtwin fleet --help)",
    "openapi": "print the API's OpenAPI document (JSON) without starting anything: for a "
               "gateway's integrator, and the dashboard's generated types (web/api.d.ts)",
}


def _token_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="armtwin token", description=SERVER_COMMANDS["token"]
                                     + "; a running server takes a new token at once")
    sub = parser.add_subparsers(dest="action", required=True)
    create = sub.add_parser("create", help="make a token and print it (only its SHA-256 is "
                            "stored)")
    create.add_argument("--name", required=True, help="who or what uses it, e.g. plc-gateway")
    create.add_argument("--role", choices=("viewer", "operator", "admin"), default="viewer",
                        help="viewer < operator < admin (default: viewer)")
    listing = sub.add_parser("list", help="the tokens' ids, names and roles (never secrets)")
    for command in (create, listing):
        command.add_argument("--data-dir", type=Path, default=Path("data"),
                             help="the server's data folder (default: data)")
    return parser


def token(argv: Sequence[str]) -> int:
    """`armtwin token create|list ...`."""
    from twin.record.database import make_private

    from .auth import Role, TokenStore

    args = _token_parser().parse_args(argv)
    path = args.data_dir / "tokens.db"
    if args.action == "list" and not path.exists():
        print(f"armtwin token: no tokens in {args.data_dir} yet", file=sys.stderr)
        return 2
    make_private(args.data_dir)
    store = TokenStore(path)
    make_private(args.data_dir)
    try:
        if args.action == "create":
            secret, principal = store.add(args.name, Role[args.role.upper()])
            print(secret)
            print(f"armtwin token: {args.role} token {principal.token_id} ({args.name!r}) "
                  f"created; log in with it, or open http://HOST:PORT/?token=<it>",
                  file=sys.stderr)
        else:
            for row in store.list():
                print(f"{row.id}\t{row.role}\t{row.name}")
    except ArmtwinError as exc:
        print(f"armtwin token: {exc}", file=sys.stderr)
        return 2
    finally:
        store.close()
    return 0


def _opcua_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="armtwin opcua", description=SERVER_COMMANDS["opcua"]
                    + "; a running gateway honours a change at the next connection")
    sub = parser.add_subparsers(dest="action", required=True)
    trust = sub.add_parser("trust", help="trust a client's certificate (DER or PEM) for "
                           "Basic256Sha256; prints its SHA-256 fingerprint")
    trust.add_argument("file", type=Path)
    untrust = sub.add_parser("untrust", help="trust a certificate no more, by its fingerprint")
    untrust.add_argument("fingerprint")
    listing = sub.add_parser("list", help="the trusted certificates: fingerprint, subject, "
                             "end of validity")
    certificate = sub.add_parser("certificate", help="the gateway's own certificate (made on "
                                 "the first start, or now): its path and fingerprint")
    for command in (trust, untrust, listing, certificate):
        command.add_argument("--data-dir", type=Path, default=Path("data"),
                             help="the server's data folder (default: data)")
    return parser


def opcua(argv: Sequence[str]) -> int:
    """`armtwin opcua trust|untrust|list|certificate ...`."""
    import asyncio

    from twin.record.database import make_private

    from .opcua import pki

    args = _opcua_parser().parse_args(argv)
    make_private(args.data_dir)
    try:
        if args.action == "trust":
            print(pki.trust(args.data_dir, args.file))
        elif args.action == "untrust":
            if not pki.untrust(args.data_dir, args.fingerprint):
                print(f"armtwin opcua: no trusted certificate {args.fingerprint}",
                      file=sys.stderr)
                return 2
        elif args.action == "list":
            for digest, found in pki.trusted(args.data_dir).items():
                print(f"{digest}\t{found.subject.rfc4514_string()}\t"
                      f"{found.not_valid_after_utc:%Y-%m-%d}")
        else:
            _, path = asyncio.run(pki.ensure_server_certificate(args.data_dir))
            print(f"{path}\t{pki.fingerprint(pki.load(path))}")
    except ArmtwinError as exc:
        print(f"armtwin opcua: {exc}", file=sys.stderr)
        return 2
    return 0


def openapi(argv: Sequence[str]) -> int:
    """Print the OpenAPI document of the app `armtwin serve` would run (nothing started)."""
    Parser(prog="armtwin openapi", description=SERVER_COMMANDS["openapi"]
                    ).parse_args(argv)
    from .app import create_app
    from .settings import Settings

    # (the defaults: building the app touches no file; only its start would)
    document = create_app(Settings.load([], {})).openapi()
    try:
        print(json.dumps(document, indent=2, sort_keys=True), flush=True)
    except BrokenPipeError:  # a reader that took what it wanted (`| head`): no traceback
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # (for the exit's
        # flush of what is left: Python's own recipe)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if args[:1] == ["serve"]:
        if {"-h", "--help"} & set(args):  # without starting anything (or importing pybullet)
            from .settings import parser

            parser().print_help()
            return 0
        from .app import serve

        return serve(args[1:])
    if args[:1] == ["token"]:
        return token(args[1:])
    if args[:1] == ["openapi"]:
        return openapi(args[1:])
    if args[:1] == ["opcua"]:
        return opcua(args[1:])
    if args[:1] == ["fleet"]:
        from .fleet.app import main as fleet

        return fleet(args[1:])
    return twin_cli.main(args, SERVER_COMMANDS)


if __name__ == "__main__":
    sys.exit(main())
