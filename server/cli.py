"""The `armtwin` command: `armtwin serve` runs the server; every other subcommand is the
core's (`twin.cli`: fk, ik, plan, demo, emulate), which knows nothing of the server."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from twin import cli as twin_cli


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if args[:1] == ["serve"]:
        from .app import serve

        return serve(args[1:])
    return twin_cli.main(args)


if __name__ == "__main__":
    sys.exit(main())
