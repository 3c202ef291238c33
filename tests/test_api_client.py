"""A gateway process's life beside the server (server/api_client.py): it ends when the server
closes its stdin, and a feed that fails ends it too, said, rather than leaving a gateway that
serves values nothing feeds any more (the OPC UA gateway's feed died so on its first lost
telemetry while an OEE figure was undefined, and served Bad_NoCommunication for ever)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

GATEWAY = textwrap.dedent("""
    import asyncio, sys
    from server.api_client import fed_until_parent_gone

    async def feed():
        if sys.argv[1] == "fails":
            await asyncio.sleep(0.2)
            raise ValueError("a feed's own bug")
        await asyncio.sleep(3600)

    asyncio.run(fed_until_parent_gone(feed()))
    print("ended with the server")
""")


def gateway(mode: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", GATEWAY, mode], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_a_failed_feed_ends_the_gateway_with_its_error_while_the_server_runs():
    with gateway("fails") as process:
        try:
            process.wait(timeout=20)  # (its stdin held open: the server runs on)
        finally:
            process.kill()
        err = process.stderr.read()
    assert process.returncode == 1 and "ValueError: a feed's own bug" in err, err


def test_the_gateway_ends_cleanly_when_the_server_closes_its_stdin():
    with gateway("runs") as process:
        try:
            try:
                process.wait(timeout=1.0)
                raise AssertionError("the gateway ended while the server ran")
            except subprocess.TimeoutExpired:
                pass
            process.stdin.close()  # (the server's end)
            process.wait(timeout=20)
        finally:
            process.kill()
        out, err = process.stdout.read(), process.stderr.read()
    assert process.returncode == 0 and out.strip() == "ended with the server", err
