"""Reads the robot description in `urdf/` (package data `twin.robot`) into an ArmModel (the
only I/O of the model).

The URDF must be the seed's kind of arm: j1 about +z at the base origin, j2..j4 about -y at
(a, 0, 0) offsets, a fixed tool joint at (L4, 0, 0) turned by rpy (pi/2, 0, 0). Anything else
is a DescriptionError, so the DH maths can never silently describe another robot.
"""

from __future__ import annotations

import math
import tomllib
import xml.etree.ElementTree as ET
from importlib.resources import files
from pathlib import Path

import numpy as np

from .arm.model import ArmModel, JointLimits
from .errors import DescriptionError

#: the packaged description (urdf/ in the repository, the package `twin.robot` once
#: installed: pybullet and viser need real files, which an installed wheel has)
URDF_DIR = Path(str(files("twin.robot")))
DEFAULT_URDF = URDF_DIR / "armtwin.urdf"
DEFAULT_LIMITS = URDF_DIR / "armtwin.toml"
TOOL_LINK = "tool"

_JOINTS = ("j1", "j2", "j3", "j4")
_AXES = ((0.0, 0.0, 1.0), (0.0, -1.0, 0.0), (0.0, -1.0, 0.0), (0.0, -1.0, 0.0))
_TOL = 1e-12


def _floats(text: str | None, default: str) -> tuple[float, ...]:
    return tuple(float(v) for v in (text or default).split())


def _attribute(element: ET.Element, child: str, name: str) -> str | None:
    """The attribute `name` of element's first `child`, or None when either is missing."""
    found = element.find(child)
    return None if found is None else found.get(name)


def _close(a: tuple[float, ...], b: tuple[float, ...], tol: float = _TOL) -> bool:
    return len(a) == len(b) and all(abs(x - y) <= tol for x, y in zip(a, b, strict=True))


def load_model(urdf: Path = DEFAULT_URDF, limits: Path = DEFAULT_LIMITS) -> ArmModel:
    """The ArmModel described by `urdf` (geometry, position/velocity/effort limits) and
    `limits` (a TOML file with acceleration and jerk limits and named poses)."""
    try:
        root = ET.parse(urdf).getroot()
        extra = tomllib.loads(Path(limits).read_text())
    except (OSError, ET.ParseError, tomllib.TOMLDecodeError) as exc:
        raise DescriptionError(f"cannot read the robot description: {exc}") from exc
    joints = {j.get("name"): j for j in root.iter("joint")}
    lengths: list[float] = []
    bounds: dict[str, list[float]] = {"lower": [], "upper": [], "velocity": [], "effort": []}
    for index, (name, axis) in enumerate(zip(_JOINTS, _AXES, strict=True)):
        joint = joints.get(name)
        if joint is None or joint.get("type") != "revolute":
            raise DescriptionError(f"{urdf}: no revolute joint {name!r}")
        xyz = _floats(_attribute(joint, "origin", "xyz"), "0 0 0")
        rpy = _floats(_attribute(joint, "origin", "rpy"), "0 0 0")
        axis_found = _floats(_attribute(joint, "axis", "xyz"), "1 0 0")
        if not _close(axis_found, axis) or not _close(rpy, (0.0, 0.0, 0.0)):
            raise DescriptionError(f"{urdf}: joint {name} must turn about {axis} with rpy 0")
        if not _close(xyz[1:], (0.0, 0.0)) or (index == 0) != (abs(xyz[0]) <= _TOL):
            raise DescriptionError(f"{urdf}: joint {name} origin {xyz} is not a DH offset")
        if index > 0:
            lengths.append(xyz[0])
        limit = joint.find("limit")
        if limit is None:
            raise DescriptionError(f"{urdf}: joint {name} has no <limit>")
        for key in bounds:
            bounds[key].append(float(limit.get(key, "nan")))
    tool = next((j for j in joints.values() if _attribute(j, "child", "link") == TOOL_LINK),
                None)
    if tool is None or tool.get("type") != "fixed" or tool.find("origin") is None:
        raise DescriptionError(f"{urdf}: no fixed joint to the {TOOL_LINK!r} link")
    xyz = _floats(_attribute(tool, "origin", "xyz"), "0 0 0")
    rpy = _floats(_attribute(tool, "origin", "rpy"), "0 0 0")
    if not _close(xyz[1:], (0.0, 0.0)) or not _close(rpy, (math.pi / 2, 0.0, 0.0)):
        raise DescriptionError(f"{urdf}: tool joint must be at (L4, 0, 0) with rpy (pi/2, 0, 0)")
    lengths.append(xyz[0])
    try:
        table = extra["limits"]
        joint_limits = JointLimits(
            lower=np.array(bounds["lower"]), upper=np.array(bounds["upper"]),
            velocity=np.array(bounds["velocity"]), effort=np.array(bounds["effort"]),
            acceleration=np.array(table["acceleration"], dtype=float),
            jerk=np.array(table["jerk"], dtype=float),
        )
        L1, L2, L3, L4 = lengths
        return ArmModel(
            name=root.get("name", "arm"), lengths=(L1, L2, L3, L4), limits=joint_limits,
            joint_names=_JOINTS, named_poses=extra.get("poses", {}),
        )
    except (KeyError, ValueError, TypeError) as exc:
        raise DescriptionError(f"{urdf} / {limits}: {exc}") from exc
