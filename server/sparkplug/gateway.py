"""The edge node's process (`armtwin serve --mqtt-url`, started by server/sidecar.py): its
command line, its token on stdin, its end when stdin closes."""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import sys
from pathlib import Path

from ..api_client import fed_until_parent_gone
from .broker import credentials
from .node import EdgeNode


async def serve(args: argparse.Namespace, feed_token: str) -> None:
    node = EdgeNode(args.url, args.group, args.node, args.api, feed_token,
                    credentials(args.credentials), str(args.ca) if args.ca else None,
                    args.primary_host, args.version, args.dashboard)
    node.start()
    try:
        await fed_until_parent_gone(node.run())  # (the node ends with the server)
    finally:
        node.stop()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m server.sparkplug",
                                     description="armtwin's Sparkplug B edge node (started "
                                                 "by `armtwin serve --mqtt-url`)")
    parser.add_argument("--api", required=True, help="the server's REST base, .../api/v1")
    parser.add_argument("--url", required=True, help="mqtt://HOST[:PORT] or mqtts://...")
    parser.add_argument("--group", required=True)
    parser.add_argument("--node", required=True)
    parser.add_argument("--credentials", type=Path, help="user name and password, a line each")
    parser.add_argument("--ca", type=Path, help="the broker's CA certificate (mqtts)")
    parser.add_argument("--primary-host", help="wait for this host application's STATE")
    parser.add_argument("--version", default="")
    parser.add_argument("--dashboard", default="", help="the cell's dashboard's address")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    feed_token = sys.stdin.readline().strip()  # the first line: the node's own token
    os.nice(10)  # after the server and the loop, always
    asyncio.run(serve(args, feed_token))
