"""The armtwin command, run as a user would: JSON fields, exit codes, CSV, the demo."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys

import numpy as np

from twin.arm.kinematics import tool_point


def armtwin(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "twin.cli", *args], capture_output=True,
                          text=True, check=False, timeout=60)


def test_fk_json(model):
    out = armtwin("fk", "0.1", "0.2", "-0.3", "0.4", "--json")
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    assert set(doc) == {"joints", "point", "pitch", "T", "position"}
    assert doc["position"] == doc["point"]  # its name before, kept for scripts reading it
    assert np.allclose(doc["point"], tool_point(model, [0.1, 0.2, -0.3, 0.4]), atol=1e-15)
    assert math.isclose(doc["pitch"], 0.3)
    assert np.allclose(np.array(doc["T"])[:3, 3], doc["point"])


def test_ik_json_all_solutions_and_near(model):
    out = armtwin("ik", "0", "0.9", "0.3", "--pitch", str(-math.pi / 2), "--all", "--json",
                  "--near", "1.5", "0", "1", "-2.5")
    doc = json.loads(out.stdout)
    assert [s["branch"] for s in doc["solutions"]] == ["front/elbow-down", "front/elbow-up"]
    for s in doc["solutions"]:
        assert np.allclose(tool_point(model, s["joints"]), [0, 0.9, 0.3], atol=1e-12)
    assert doc["point"] == doc["position"] == [0, 0.9, 0.3]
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
    line = ("plan", "line", "--from", "0", "0.9", "0.3", "--to", "0", "0.9", "0", "--timing",
            "constant", "--duration", "3", "--dt", "0.1")
    assert armtwin(*line, "--csv", str(path)).returncode == 0
    out = armtwin(*line, "--json")
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    to_stdout = armtwin(*line, "--csv", "-")  # "-" is stdout, not a file named "-"
    assert to_stdout.stdout == path.read_text() and not (tmp_path / "-").exists()
    both = armtwin(*line, "--csv", str(path), "--json")
    assert both.returncode == 2 and "choose one" in both.stderr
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


def server_cli(*args: str) -> subprocess.CompletedProcess:
    """`armtwin` as installed (server.cli wraps twin.cli)."""
    return subprocess.run([sys.executable, "-m", "server.cli", *args], capture_output=True,
                          text=True, check=False, timeout=60)


def test_every_command_has_help_with_its_flags():
    top = server_cli("--help")
    assert top.returncode == 0
    for command in ("serve", "token", "fk", "ik", "plan", "demo", "emulate"):
        assert f"    {command}" in top.stdout, command
    assert "tells more." in top.stdout  # the description is whole
    serve = server_cli("serve", "--help")
    assert serve.returncode == 0 and serve.stderr == ""  # nothing started to print help
    for flag in ("--port", "--data-dir", "--serial-port", "--header-timeout",
                 "--admin-token-file"):
        assert flag in serve.stdout, flag
    assert "(default: 8080; ARMTWIN_PORT)" in " ".join(serve.stdout.split())
    assert "--admin-token " not in serve.stdout  # a secret is never a flag
    assert server_cli("token", "create", "--help").returncode == 0
    unknown = server_cli("serve", "--no-such-flag")
    assert unknown.returncode == 2 and "unknown option" in unknown.stderr


def test_overflowing_and_wrong_inputs_are_one_line_exit_2():
    for args in (("plan", "joint", "--from", "home", "--to", "zero", "--dt", "1e-320"),
                 ("plan", "joint", "--from", "home", "--to", "zero", "--duration", "1e308",
                  "--dt", "1e-300"),
                 ("plan", "line", "--from", "0.6", "0", "0.2", "--to", "0.7", "0", "0.2",
                  "--duration", "1e307"),
                 ("plan", "line", "--from", "0.6", "0", "0.2", "--to", "0.7", "0", "0.2",
                  "--timing", "sideways"),
                 ("fk", "1e308", "1e308", "1e308", "1e308"),
                 ("plan", "joint", "--from", "home", "--to", "1", "2")):
        out = armtwin(*args)
        assert out.returncode == 2 and out.stderr.count("\n") == 1, (args, out.stderr)
        assert "Traceback" not in out.stderr and out.stderr.startswith("armtwin")


def test_plan_joint_to_a_point_is_cup_down_ik(model):
    out = armtwin("plan", "joint", "--from", "home", "--to", "0", "0.9", "0.3", "--json")
    assert out.returncode == 0, out.stderr
    end = np.array(json.loads(out.stdout)["samples"]["q"][-1])
    assert np.allclose(tool_point(model, end), [0, 0.9, 0.3], atol=1e-12)
    assert math.isclose(float(end[1:].sum()), -math.pi / 2, abs_tol=1e-12)


def test_the_core_refuses_what_would_overflow(model):
    from twin.arm.line import plan_line
    from twin.errors import InvalidInput

    for call in (lambda: tool_point(model, [1e308] * 4, check_limits=False),
                 lambda: plan_line(model, (0.6, 0, 0.2), (0.7, 0, 0.2), timing="x"),
                 lambda: plan_line(model, (0.6, 0, 0.2), (0.7, 0, 0.2), duration=1e307)):
        try:
            call()
        except InvalidInput:
            continue
        raise AssertionError("accepted")
    long = plan_line(model, (0.6, 0, 0.2), (0.7, 0, 0.2), duration=1e6)  # no dt asked for
    assert long.duration == 1e6


def test_the_docs_list_the_settings_as_the_server_describes_them():
    from pathlib import Path

    from server.settings import settings_table

    page = (Path(__file__).parents[1] / "docs" / "server.md").read_text()
    assert settings_table() in page  # regenerate with server.settings.settings_table()


def test_the_openapi_document_piped_into_a_reader_that_stops_early_ends_quietly():
    """`armtwin openapi | head`: the reader closes the pipe after a few bytes; the command
    ends 0 without a traceback (it once ended in a BrokenPipeError traceback, exit 1)."""
    command = subprocess.Popen([sys.executable, "-m", "server.cli", "openapi"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert command.stdout is not None and command.stderr is not None
    assert command.stdout.read(10) == b'{\n  "compo'  # (the document is far over a pipe's)
    command.stdout.close()
    assert command.wait(timeout=60) == 0
    said = command.stderr.read().decode()
    command.stderr.close()
    assert "Traceback" not in said and "Error" not in said, said  # (pybullet's banner only)
    whole = subprocess.run([sys.executable, "-m", "server.cli", "openapi"],
                           capture_output=True, check=True, timeout=60)
    assert json.loads(whole.stdout)["info"]["title"] == "armtwin"


def test_help_loads_no_numerics():
    """`armtwin --help` and a command's help import what parsing needs and no more: no
    numpy, pybullet or the server's app (it took 1.7-7.7 s on a busy machine when the
    package loaded its maths eagerly)."""
    for args in (("--help",), ("fk", "--help"), ("scenario", "run", "--help"),
                 ("emulate", "--help"), ("openapi", "--help")):
        run = subprocess.run([sys.executable, "-X", "importtime", "-m", "server.cli", *args],
                             capture_output=True, text=True, check=False, timeout=60)
        assert run.returncode == 0 and "usage: armtwin" in run.stdout, args
        loaded = {line.split("|")[-1].strip() for line in run.stderr.splitlines()
                  if line.startswith("import time:")}
        assert {"numpy", "pybullet", "fastapi", "twin.arm.kinematics"}.isdisjoint(loaded), \
            (args, sorted(loaded & {"numpy", "pybullet", "fastapi", "twin.arm.kinematics"}))
