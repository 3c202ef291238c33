"""The layers of DESIGN.md, checked over the sources' import statements (the AST, so a lazy
import inside a function counts too): who may import whom."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports(path: Path) -> list[tuple[str, list[str], int]]:
    """(module imported, the names taken from it, line) for every import in `path`,
    relative ones resolved."""
    package = module_name(path).split(".")
    if path.name != "__init__.py":
        package.pop()
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [(alias.name, [], node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package[:len(package) - node.level + 1] if node.level else []
            module = ".".join([*base, *([node.module] if node.module else [])])
            found.append((module, [alias.name for alias in node.names], node.lineno))
    return found


SOURCES = {module_name(p): p for folder in ("twin", "server")
           for p in sorted((ROOT / folder).rglob("*.py"))}
#: the pure maths, every module of twin/arm as the tree holds them: numpy, ruckig, the
#: standard library and each other only (twin.arm._scalar is C: the CPython and numpy C APIs
#: and libm only)
MATHS = {name for name in SOURCES if name == "twin.arm" or name.startswith("twin.arm.")} | {
    "twin.arm._scalar"}


def violations(rule) -> list[str]:
    return [f"{SOURCES[name].relative_to(ROOT)}:{line} imports {imported}"
            for name in SOURCES for imported, _, line in imports(SOURCES[name])
            if not rule(name, imported)]


def under(module: str, *packages: str) -> bool:
    return any(module == p or module.startswith(p + ".") for p in packages)


def test_the_module_names_resolve():
    assert {"twin.arm.kinematics", "twin.sync.loop", "server.app", "twin.emulator"} <= set(SOURCES)
    assert {"twin.arm", "twin.arm.ik", "twin.arm.line", "twin.arm.names"} <= MATHS
    found = {module: names for module, names, _ in imports(SOURCES["twin.emulator.firmware"])}
    assert found["twin.emulator.chip"] == ["CLOCK_HZ", "Chip"]  # from .chip import ...
    assert "decode" in found["twin.link.protocol"]  # from ..link.protocol import ...
    lazy = {module for module, _, _ in imports(SOURCES["twin.cli"])}
    assert "twin.emulator.firmware" in lazy  # an import inside a function counts


def test_twin_never_imports_server():
    assert violations(lambda name, imported: not (under(name, "twin")
                                                  and under(imported, "server"))) == []


def test_the_maths_imports_only_numpy_ruckig_and_itself():
    allowed = MATHS | {"twin.errors", "numpy", "ruckig", "__future__"}

    def rule(name: str, imported: str) -> bool:
        return name not in MATHS or imported in allowed or \
            imported.split(".")[0] in sys.stdlib_module_names
    assert violations(rule) == []


@pytest.mark.parametrize(("layer", "never"), [
    # the emulator is the hardware: it never sees the twin (its loop, shadow, cell, record)
    ("twin.emulator", ("twin.sync", "twin.sim.shadow", "twin.cell", "twin.record")),
    ("twin.link", ("twin.sync", "twin.cell", "twin.emulator")),  # the wire is below them
    ("twin.sync", ("twin.cell", "twin.emulator")),  # the loop is below the cell
    ("twin.cell", ("twin.link", "twin.emulator")),  # the cell works in the twin's terms
    # the command, the lockstep rig and the scenarios sit on top of it all, beside server/
    *((layer, ("twin.cli", "twin.lockstep", "twin.scenario")) for layer in (
        "twin.arm", "twin.link", "twin.emulator", "twin.sim", "twin.record", "twin.sync",
        "twin.cell")),
])
def test_a_layer_never_reaches_up(layer, never):
    assert violations(lambda name, imported: not (under(name, layer)
                                                  and under(imported, *never))) == []


def test_no_module_takes_another_ones_private_names():
    taken = [f"{SOURCES[name].relative_to(ROOT)}:{line} takes {module}.{n}"
             for name in SOURCES for module, names, line in imports(SOURCES[name])
             for n in names if n.startswith("_") and n != "__future__"]
    assert taken == []


def test_no_source_file_is_long_without_saying_why():
    """~400 lines is what a reader takes in one sitting; a longer module says why in its
    docstring ("Long (...) for a reason: ...")."""
    long = []
    for path in SOURCES.values():
        text = path.read_text()
        if text.count("\n") > 420 and "for a reason:" not in (ast.get_docstring(
                ast.parse(text)) or ""):
            long.append(f"{path.relative_to(ROOT)}: {text.count(chr(10))} lines")
    assert long == []


#: what reads the machine's clocks or waits on them
CLOCK_READS = {"monotonic", "monotonic_ns", "time", "time_ns", "perf_counter", "perf_counter_ns",
               "sleep", "process_time"}


def clock_reads(path: Path) -> list[str]:
    """Every `time.<a clock or sleep>` and `from time import <one>` in `path`."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if (isinstance(node, ast.Attribute) and node.attr in CLOCK_READS
                and isinstance(node.value, ast.Name) and node.value.id == "time"):
            found.append(f"{path.relative_to(ROOT)}:{node.lineno} time.{node.attr}")
        elif isinstance(node, ast.ImportFrom) and node.module == "time":
            found += [f"{path.relative_to(ROOT)}:{node.lineno} from time import {a.name}"
                      for a in node.names if a.name in CLOCK_READS]
    return found


def test_the_twin_reads_the_time_only_through_its_clock():
    """One clock, injected (DESIGN.md, time): only twin/clock.py reads the machine's."""
    reads = [r for name, path in SOURCES.items()
             if under(name, "twin") and name != "twin.clock" for r in clock_reads(path)]
    assert reads == []
    # the check sees what it is meant to: the clock's own reads, and a sleep in a test
    assert len(clock_reads(SOURCES["twin.clock"])) == 3  # monotonic, time, sleep
    assert clock_reads(Path(__file__).parent / "clocks.py") == []
    assert any("time.sleep" in r for r in clock_reads(Path(__file__).parent / "test_sync.py"))
