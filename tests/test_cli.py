"""The armtwin command, run as a user would: JSON fields, exit codes, CSV, the demo."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys

import numpy as np

from twin.kinematics import tool_point


def armtwin(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "twin.cli", *args], capture_output=True,
                          text=True, check=False, timeout=60)


def test_fk_json(model):
    out = armtwin("fk", "0.1", "0.2", "-0.3", "0.4", "--json")
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    assert set(doc) == {"joints", "position", "pitch", "T"}
    assert np.allclose(doc["position"], tool_point(model, [0.1, 0.2, -0.3, 0.4]), atol=1e-15)
    assert math.isclose(doc["pitch"], 0.3)
    assert np.allclose(np.array(doc["T"])[:3, 3], doc["position"])


def test_ik_json_all_solutions_and_near(model):
    out = armtwin("ik", "0", "0.9", "0.3", "--pitch", str(-math.pi / 2), "--all", "--json",
                  "--near", "1.5", "0", "1", "-2.5")
    doc = json.loads(out.stdout)
    assert [s["branch"] for s in doc["solutions"]] == ["front/elbow-down", "front/elbow-up"]
    for s in doc["solutions"]:
        assert np.allclose(tool_point(model, s["joints"]), [0, 0.9, 0.3], atol=1e-12)
    numeric = json.loads(armtwin("ik", "0", "0.9", "0.3", "--json").stdout)
    assert numeric["solutions"][0]["residual"] < 1e-9


def test_unreachable_ik_exits_2_with_one_line():
    out = armtwin("ik", "3", "0", "0", "--pitch", "0")
    assert out.returncode == 2 and out.stdout == ""
    assert out.stderr.count("\n") == 1 and "1.8 m outside" in out.stderr


def test_bad_input_exits_2():
    assert armtwin("fk", "0", "nan", "0", "0").returncode == 2
    assert armtwin("fk", "0", "9", "0", "0").returncode == 2
    assert armtwin("plan", "joint", "--from", "nowhere", "--to", "home").returncode == 2


def test_plan_line_csv_and_json(tmp_path):
    path = tmp_path / "line.csv"
    out = armtwin("plan", "line", "--from", "0", "0.9", "0.3", "--to", "0", "0.9", "0",
                  "--timing", "constant", "--duration", "3", "--dt", "0.1", "--csv", str(path),
                  "--json")
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    assert doc["profile"] == "constant" and doc["duration"] == 3.0
    rows = list(csv.DictReader(path.read_text().splitlines()))
    assert len(rows) == 31 == len(doc["samples"]["t"])
    for row in rows:
        assert math.isclose(float(row["z"]), 0.3 - 0.1 * float(row["t"]), abs_tol=1e-14)


def test_plan_joint_from_a_named_pose():
    out = armtwin("plan", "joint", "--from", "home", "--to", "0", "1", "-1", "0", "--profile",
                  "cubic", "--duration", "2", "--json")
    doc = json.loads(out.stdout)
    assert len(doc["coefficients"]) == 4 and len(doc["coefficients"][0]) == 4
    assert np.allclose(doc["samples"]["q"][-1], [0, 1, -1, 0])


def test_demo_plans_the_seed_motions():
    out = armtwin("demo")
    assert out.returncode == 0, out.stderr
    assert "quintic trajectory, 5.0000 s" in out.stdout
    assert "constant trajectory, 3.0000 s" in out.stdout
