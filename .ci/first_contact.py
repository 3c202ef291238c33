"""The README's quick start as a stranger meets it, twice: a fresh clone's `make run` (only
the run-time install), and the wheel installed in a clean venv and run from an unrelated
folder. Each time: wait for the printed URL, log in with its token, check /api/v1/health, the
dashboard and /docs (and that nothing they load comes from elsewhere), stop with Ctrl-C and
check the stop prints no traceback. Standard library only; bounded in time.

Run: `python3 .ci/first_contact.py` (CI runs it after `make test`).
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
START_TIMEOUT = 600.0  # s: a first `make run` creates a venv and installs the run-time deps


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def get(url: str, token: str | None = None) -> tuple[int, str]:
    request = urllib.request.Request(url, headers={"Authorization": f"Bearer {token}"}
                                     if token else {})
    try:
        with urllib.request.urlopen(request, timeout=20) as answer:
            return answer.status, answer.read().decode(errors="replace")
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read().decode(errors="replace")


def check_served(command: list[str], cwd: Path, env: dict[str, str], what: str) -> None:
    """Start `command`, wait for the dashboard URL it prints, check the product, stop it."""
    log = cwd / f"{what}.log"
    with log.open("w") as out:
        process = subprocess.Popen(command, cwd=cwd, env=env, stdout=out,
                                   stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + START_TIMEOUT
        while not (found := re.search(r"dashboard (http://\S+?)/\?token=(\S+)",
                                      log.read_text())):
            if process.poll() is not None or time.monotonic() > deadline:
                raise SystemExit(f"{what}: no dashboard URL with a token:\n"
                                 f"{log.read_text()[-3000:]}")
            time.sleep(0.5)
        base, token = found.group(1), found.group(2)
        status, body = get(f"{base}/api/v1/health")
        assert status == 200 and json.loads(body)["ready"], (what, status, body)
        status, body = get(f"{base}/api/v1/twin/state", token)
        assert status == 200 and "lifecycle" in body, (what, status, body)
        for page in ("/", "/docs"):
            status, html = get(base + page)
            assert status == 200, (what, page, status)
            sources = re.findall(r'(?:src|href)="([^"]+)"', html)
            outside = [s for s in sources if s.startswith(("http:", "https:", "//"))]
            assert not outside, (what, page, "loads from elsewhere:", outside)
            for source in sources:  # every script and stylesheet it names is served here
                if source.endswith((".js", ".css")):
                    url = source if source.startswith("/") else f"/{source}"
                    assert get(base + url)[0] == 200, (what, page, source)
        os.killpg(process.pid, signal.SIGINT)  # Ctrl-C in the terminal
        process.wait(timeout=60)
        text = log.read_text()
        assert "Traceback" not in text, (what, "the stop printed a traceback:", text[-3000:])
        print(f"first contact, {what}: {base} ready, logged in, dashboard and /docs served "
              f"from the server itself; stopped cleanly")
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()


def main() -> None:
    with tempfile.TemporaryDirectory() as folder:
        tmp = Path(folder)
        clone = tmp / "clone"
        subprocess.run(["git", "clone", "--quiet", str(ROOT), str(clone)], check=True)
        env = {k: v for k, v in os.environ.items() if not k.startswith(("ARMTWIN_", "VIRTUAL"))}
        served = {**env, "ARMTWIN_PORT": str(free_port()),
                  "ARMTWIN_VISER_PORT": str(free_port())}
        check_served(["make", "run"], clone, served, "make run on a fresh clone")
        # the wheel, built from the clone (its web/node_modules came from `npm ci`)
        dist = tmp / "dist"
        subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w",
                        str(dist), str(clone)], check=True)
        wheel = next(dist.glob("armtwin-*.whl"))
        venv = tmp / "venv"
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
        subprocess.run([str(venv / "bin" / "pip"), "install", "--quiet", str(wheel)],
                       check=True)
        elsewhere = tmp / "elsewhere"
        elsewhere.mkdir()
        check_served([str(venv / "bin" / "armtwin"), "serve", "--port", str(free_port()),
                      "--viser-port", str(free_port())], elsewhere, env,
                     f"{wheel.name} in a clean venv")
        carried = subprocess.run([str(venv / "bin" / "python"), "-c",  # (OPC UA's nodesets)
                                  "from server.opcua.space import nodeset_paths; "
                                  "print(len(nodeset_paths()))"], cwd=elsewhere, env=env,
                                 capture_output=True, text=True, check=False)
        if carried.returncode != 0 or carried.stdout.strip() != "3":
            raise SystemExit(f"first contact: the wheel lacks the OPC UA nodesets: "
                             f"{carried.stdout}{carried.stderr}")
        print(f"first contact, {wheel.name}: the OPC UA nodesets are in the wheel")


if __name__ == "__main__":
    main()
