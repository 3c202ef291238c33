"""The install as a stranger meets it without npm: a wheel built from a checkout whose
web/node_modules was never filled stops with what to run, rather than installing a dashboard
with no charts and no /docs in silence. (The whole product from a wheel, with them, is
.ci/first_contact.py's: CI builds one from the clone and serves it from a clean venv.)"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.timeout(900)
def test_a_wheel_without_the_browser_libraries_is_refused_with_what_to_run(tmp_path):
    tracked = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True,
                             check=True).stdout.decode().split("\0")
    checkout = tmp_path / "checkout"  # the tracked files as they are: no node_modules
    for name in filter(None, tracked):
        if (ROOT / name).is_file():
            (checkout / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, checkout / name)
    assert not (checkout / "web" / "node_modules").exists()
    dist = tmp_path / "dist"
    built = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet",
                            "-w", str(dist), str(checkout)], capture_output=True, text=True,
                           timeout=850)
    said = built.stdout + built.stderr
    assert built.returncode != 0, said
    assert "npm ci --prefix web" in said and "uPlot.iife.min.js" in said, said
    assert not list(dist.glob("*.whl"))


def test_every_package_of_the_source_is_in_the_wheel():
    """A package left out of pyproject's list installs without it (the wheel's `armtwin serve
    --mqtt-url` would end on an ImportError): every folder with an __init__.py is named."""
    import tomllib

    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
                 ["packages"])
    found = {".".join(init.parent.relative_to(ROOT).parts)
             for top in ("twin", "server") for init in (ROOT / top).rglob("__init__.py")
             if "__pycache__" not in init.parts}
    assert found - listed == set(), "add these to [tool.setuptools] packages"
