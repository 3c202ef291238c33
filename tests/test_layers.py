"""The layers of DESIGN.md, checked over the sources' import statements (the AST, so a lazy
import inside a function counts too): who may import whom."""

from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports(path: Path) -> list[tuple[str, list[str], int]]:
    """(module imported, the names taken from it, line) for every import in `path`,
    relative ones resolved; `from package import module` counts as importing the module."""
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
            names = [alias.name for alias in node.names]
            submodules = [n for n in names if f"{module}.{n}" in SOURCES]
            found += [(f"{module}.{n}", [], node.lineno) for n in submodules]
            if len(submodules) < len(names):
                found.append((module, [n for n in names if n not in submodules], node.lineno))
    return found


SOURCES = {module_name(p): p for folder in ("twin", "server")
           for p in sorted((ROOT / folder).rglob("*.py"))}
#: the one module in C (the maths' compiled scalar kinematics)
SCALAR_C = ROOT / "twin" / "arm" / "_scalar.c"

#: DESIGN.md's layers, lowest first: each a tuple of places (a package or a module, with
#: everything under it). A module belongs to the longest place that holds it; it imports
#: its own place and lower layers only, never a place beside it in its layer (siblings stay
#: apart) nor above it. Every module of the tree has a place: a new one is checked the day
#: it lands.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("twin.errors", "twin.clock", "twin.priority", "twin.arguments"),  # the standard library
    ("twin.arm",),  # the pure maths
    ("twin.description",),  # the robot, as its URDF says
    ("twin.layout",),  # its cell, as the layout file says
    ("twin",),  # the package's exports (the maths and the description, loaded on first use)
    ("twin.sim", "twin.record", "twin.link"),  # the shadow (pybullet), the record, the wire
    ("twin.emulator", "twin.sync"),  # the hardware's stand-in and the twin's loop
    ("twin.cell", "twin.health"),  # the pick-and-place cell and its condition monitor
    ("twin.lockstep",),  # the loop and the emulator on one clock
    ("twin.scenario_page",),
    ("twin.scenario",),
    ("twin.sweep", "twin.cli_maths"),
    ("twin.cli", "server"),  # the command line and the server: neither uses the other ...
    ("server.cli",),  # ... but `armtwin` is both: twin's commands and serve
)
#: what the layers' order allows but DESIGN.md does not: the cell works in the twin's terms,
#: never the wire's
NEVER = {"twin.cell": ("twin.link",)}
#: the pure maths: numpy, ruckig, the standard library and each other only (_scalar.c: the
#: CPython and numpy C APIs and libm)
MATHS_IMPORTS = ("numpy", "ruckig", "twin.errors", "__future__")
SCALAR_INCLUDES = ["Python.h", "math.h", "numpy/arrayobject.h"]


def place(module: str) -> str | None:
    """The layer entry a module belongs to (its longest matching place), or None. ("twin"
    is the package's own module: what lies under it are the layers.)"""
    held = [p for layer in LAYERS for p in layer if module == p or
            (p != "twin" and module.startswith(p + "."))]
    return max(held, key=len) if held else None


def level(entry: str) -> int:
    return next(k for k, layer in enumerate(LAYERS) if entry in layer)


def violations(rule) -> list[str]:
    return [f"{SOURCES[name].relative_to(ROOT)}:{line} imports {imported}"
            for name in SOURCES for imported, _, line in imports(SOURCES[name])
            if not rule(name, imported)]


def under(module: str, *packages: str) -> bool:
    return any(module == p or module.startswith(p + ".") for p in packages)


def allowed(name: str, imported: str) -> bool:
    """The layers' rule for `name` importing `imported` (anything outside twin and server:
    the third-party rules below)."""
    if not under(imported, "twin", "server"):
        return True
    mine, theirs = place(name), place(imported)
    assert mine is not None and theirs is not None, (name, imported)
    if under(imported, *NEVER.get(mine, ())):
        return False
    return mine == theirs or level(theirs) < level(mine)


def test_every_module_has_a_place_and_the_rules_see_the_tree():
    assert [name for name in SOURCES if place(name) is None] == []
    assert len({p for layer in LAYERS for p in layer}) == sum(len(layer) for layer in LAYERS)
    assert {"twin.arm.kinematics", "twin.sync.loop", "server.app", "twin.emulator"} <= set(SOURCES)
    assert place("twin.arm.ik") == "twin.arm" and place("server.cli") == "server.cli"
    assert place("twin.fleet") is None and place("twin") == "twin"  # (a new package: no place)
    found = {module: names for module, names, _ in imports(SOURCES["twin.emulator.firmware"])}
    assert found["twin.emulator.chip"] == ["CLOCK_HZ", "Chip"]  # from .chip import ...
    assert "decode" in found["twin.link.protocol"]  # from ..link.protocol import ...
    lazy = {module for module, _, _ in imports(SOURCES["twin.cli"])}
    assert "twin.emulator.firmware" in lazy  # an import inside a function counts
    taken = {module for module, _, _ in imports(SOURCES["server.cli"])}
    assert "twin.cli" in taken  # from twin import cli
    # the rule refuses what it should: upwards, sideways, the declared exception
    assert not allowed("twin.record.store", "twin.cell.sequencer")
    assert not allowed("twin.sync.loop", "twin.emulator.plant")
    assert not allowed("twin.cell.cycle", "twin.link.protocol")
    assert not allowed("server.settings", "twin.cli")
    assert not allowed("twin.arm.ik", "server.app")
    assert allowed("twin.cell.cycle", "twin.sync.loop") and allowed("twin.arm.ik", "twin.arm")


def test_every_import_goes_down_the_layers():
    assert violations(allowed) == []


def test_the_maths_imports_only_numpy_ruckig_and_itself():
    def rule(name: str, imported: str) -> bool:
        return place(name) != "twin.arm" or under(imported, "twin.arm", *MATHS_IMPORTS) or \
            imported.split(".")[0] in sys.stdlib_module_names
    assert violations(rule) == []
    includes = re.findall(r'^#include [<"]([^>"]+)[>"]', SCALAR_C.read_text(), re.MULTILINE)
    assert includes == SCALAR_INCLUDES


def test_no_module_takes_another_ones_private_names():
    taken = [f"{SOURCES[name].relative_to(ROOT)}:{line} takes {module}.{n}"
             for name in SOURCES for module, names, line in imports(SOURCES[name])
             for n in names if n.startswith("_") and n != "__future__"]
    assert taken == []


#: ~400 lines is what a reader takes in one sitting: the files allowed longer, each with its
#: reason and the length it may not grow past (a file that shrinks under LONG_LINES leaves)
LONG_LINES = 420
LONG = {
    # FK, the Jacobians, singularities and velocity kinematics, single and batch, share the
    # input checks and the batch's planar-chain helpers
    "twin/arm/kinematics.py": 469,
    # every kind of joint trajectory shares the one base class, the sampling, the limit
    # budgets and the planners' one entry, plan_joint
    "twin/arm/trajectory.py": 455,
}


def test_no_source_file_is_long_unless_listed_and_none_grows_past_its_length():
    lengths = {str(path.relative_to(ROOT)): path.read_text().count("\n")
               for path in SOURCES.values()}
    unlisted = {f: n for f, n in lengths.items() if n > LONG_LINES and f not in LONG}
    grown = {f: (lengths[f], cap) for f, cap in LONG.items() if lengths[f] > cap}
    shrunk = [f for f in LONG if lengths[f] <= LONG_LINES]
    assert (unlisted, grown, shrunk) == ({}, {}, [])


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
