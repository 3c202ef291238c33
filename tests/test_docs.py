"""The documentation as a newcomer meets it: the site builds with no broken page or anchor
(MkDocs, strict), every repository file the README and the docs name exists, and every
command sample they show runs and prints what they say."""

from __future__ import annotations

import glob
import json
import math
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = sorted([ROOT / "README.md", ROOT / "firmware" / "README.md",
                ROOT / "twin" / "link" / "PROTOCOL.md", *(ROOT / "docs").glob("*.md")])
#: a backticked repository path: a top folder of the tree, then a file or folder name
PATH = re.compile(r"`((?:twin|server|tests|web|urdf|firmware|docs|scenarios|\.ci)/[\w./*-]*)`")
#: a Markdown link to a file (not a web address, not an anchor alone)
LINK = re.compile(r"\]\(((?!https?:|#|mailto:)[^)#\s]+)(?:#[^)]*)?\)")


def test_the_site_builds_with_no_broken_page_or_anchor(tmp_path):
    built = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-d",
                            str(tmp_path / "site")], cwd=ROOT, capture_output=True, text=True,
                           timeout=120)
    assert built.returncode == 0, built.stderr[-3000:]
    assert (tmp_path / "site" / "design" / "index.html").is_file()


def generated(name: str) -> bool:
    """A path git ignores: what a build or a test writes (tests/artifacts/, ...)."""
    return subprocess.run(["git", "check-ignore", "-q", name], cwd=ROOT,
                          check=False).returncode == 0


def test_every_file_the_docs_name_exists():
    missing = []
    for page in PAGES:
        text = page.read_text()
        for name in PATH.findall(text):
            name = name.rstrip(".,:;")
            if not glob.glob(str(ROOT / name)) and not generated(name):
                missing.append(f"{page.relative_to(ROOT)}: `{name}`")
        for target in LINK.findall(text):
            if not (page.parent / target).exists():
                missing.append(f"{page.relative_to(ROOT)}: ({target})")
    assert missing == []


def console_samples() -> list[tuple[str, str, list[str]]]:
    """(page, command, the lines shown after it) of every `$ armtwin ...` in a console block."""
    samples = []
    for page in PAGES:
        for block in re.findall(r"```console\n(.*?)```", page.read_text(), re.DOTALL):
            for command in re.split(r"(?m)^\$ ", block)[1:]:
                first, *shown = command.rstrip("\n").split("\n")
                samples.append((page.name, first, shown))
    return samples


def same_numbers(a: object, b: object) -> bool:
    """Equal, numbers to 1e-9 (the last digits are the platform's libm)."""
    if isinstance(a, float | int) and isinstance(b, float | int):
        return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(same_numbers(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(same_numbers(a[k], b[k]) for k in a)
    return a == b


def test_there_are_samples_to_run():
    assert len(console_samples()) >= 2


@pytest.mark.parametrize(("page", "command", "shown"), console_samples(),
                         ids=[c for _, c, _ in console_samples()])
def test_a_command_sample_prints_what_the_docs_show(page, command, shown):
    words = shlex.split(command)
    assert words[0] == "armtwin", f"{page}: only armtwin's commands are run ({command})"
    ran = subprocess.run([sys.executable, "-m", "server.cli", *words[1:]], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert ran.returncode == 0, ran.stderr
    printed = ran.stdout.rstrip("\n").split("\n")
    assert len(printed) == len(shown), (printed, shown)
    for got, want in zip(printed, shown, strict=True):
        key, _, value = got.partition(": ")
        want_key, _, want_value = want.partition(": ")
        assert key == want_key and same_numbers(json.loads(value), json.loads(want_value)), \
            f"{page}: `{command}` prints {got!r}, the docs say {want!r}"
