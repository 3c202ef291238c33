"""The URDF is valid and is the same robot as the DH model: check_urdf, yourdfpy, pybullet."""

from __future__ import annotations

import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pybullet
import pytest
import yourdfpy

from twin.arm.ik import ik_closed_form
from twin.arm.kinematics import frames
from twin.description import DEFAULT_LIMITS, DEFAULT_URDF, TOOL_LINK, load_model
from twin.errors import DescriptionError
from twin.sim.pybullet_arm import load_arm

SEED_POINTS = [(0.91971765, -0.03076838, 0.27), (0.0, 0.9, 0.3), (0.0, 0.9, 0.0)]


def rx(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def tx(a: float) -> np.ndarray:
    T = np.eye(4)
    T[0, 3] = a
    return T


def urdf_frames_as_dh(model, link_pose) -> np.ndarray:
    """DH frames 1..4 from URDF link poses: DH_i = T(link_i) Tx(L_i) Rx(pi/2); DH_4 = tool."""
    out = [link_pose(f"link{i}") @ tx(model.lengths[i - 1]) @ rx(math.pi / 2) for i in (1, 2, 3)]
    out.append(link_pose(TOOL_LINK))
    return np.array(out)


def test_check_urdf_accepts_the_description():
    tool = shutil.which("check_urdf")
    assert tool, "check_urdf missing: install Debian's liburdfdom-tools (.ci/run does)"
    result = subprocess.run([tool, str(DEFAULT_URDF)], capture_output=True, text=True, check=False)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "root Link: base_link" in result.stdout


def test_model_reads_lengths_and_limits_from_the_urdf(model):
    assert model.lengths == (0.1, 0.5, 0.5, 0.1)
    robot = yourdfpy.URDF.load(str(DEFAULT_URDF), load_meshes=False)
    for i, name in enumerate(model.joint_names):
        limit = robot.joint_map[name].limit
        assert (limit.lower, limit.upper) == (model.limits.lower[i], model.limits.upper[i])
        assert limit.velocity == model.limits.velocity[i]
        assert limit.effort == model.limits.effort[i]


def test_links_have_plausible_mass_and_inertia():
    robot = yourdfpy.URDF.load(str(DEFAULT_URDF), load_meshes=False)
    for link in robot.robot.links:
        assert link.inertial is not None and link.inertial.mass > 0, link.name
        eig = np.linalg.eigvalsh(link.inertial.inertia)
        assert np.all(eig > 0), link.name
        # principal moments of a real body obey the triangle inequality
        assert eig[0] + eig[1] >= eig[2] - 1e-12, link.name
        assert link.collisions and link.visuals, link.name


def test_dh_model_equals_yourdfpy_to_1e_9(model, random_q):
    robot = yourdfpy.URDF.load(str(DEFAULT_URDF), load_meshes=False)
    worst = 0.0
    for q in random_q(1000, seed=1):
        robot.update_cfg(dict(zip(model.joint_names, q, strict=True)))
        ref = urdf_frames_as_dh(model, lambda name: robot.get_transform(name, "base_link"))
        dh = frames(model, q)[1:]
        worst = max(worst, float(np.abs(dh - ref).max()))
    assert worst < 1e-9


def test_dh_model_equals_pybullet_to_1e_6(model, random_q):
    client = pybullet.connect(pybullet.DIRECT)
    try:
        arm = load_arm(client)
        worst = 0.0
        for q in random_q(1000, seed=2):
            arm.set_joints(q)
            ref = urdf_frames_as_dh(model, arm.pose)
            worst = max(worst, float(np.abs(frames(model, q)[1:] - ref).max()))
        assert worst < 1e-6
    finally:
        pybullet.disconnect(client)


@pytest.mark.parametrize("point", SEED_POINTS)
def test_seed_points_reachable_cup_down_away_from_the_boundary(model, point):
    result = ik_closed_form(model, point, -math.pi / 2)
    assert result.success and result.residual < 1e-12
    # the wrist (L4 above the cup) must be inside the two-link annulus by 5 % of its reach
    x, y, z = point
    wrist = math.hypot(math.hypot(x, y) - model.L1, z + model.L4)
    outer = model.L2 + model.L3
    assert abs(model.L2 - model.L3) + 0.05 * outer <= wrist <= 0.95 * outer


def test_a_description_of_another_robot_is_refused(tmp_path: Path):
    text = DEFAULT_URDF.read_text().replace('<axis xyz="0 -1 0"/>', '<axis xyz="1 0 0"/>', 1)
    (tmp_path / "other.urdf").write_text(text)
    with pytest.raises(DescriptionError, match="j2"):
        load_model(tmp_path / "other.urdf", DEFAULT_LIMITS)
    with pytest.raises(DescriptionError, match="cannot read"):
        load_model(tmp_path / "missing.urdf", DEFAULT_LIMITS)
    (tmp_path / "bad.toml").write_text("[limits]\nacceleration = [1.0, 2.0]\njerk = [1, 2, 3, 4]\n")
    with pytest.raises(DescriptionError, match="acceleration"):
        load_model(DEFAULT_URDF, tmp_path / "bad.toml")
