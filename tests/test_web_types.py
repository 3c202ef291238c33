"""The dashboard's JavaScript against the API's own types: web/api.d.ts is what
openapi-typescript makes of the app's OpenAPI today (so a changed shape is a changed
file), and tsc --checkJs finds the page's modules consistent with it (a field read that the
API does not have, a null not handled)."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

from server.app import create_app
from server.settings import Settings

WEB = Path(__file__).resolve().parents[1] / "web"
BIN = WEB / "node_modules"


def node(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["node", *map(str, args)], capture_output=True, text=True,
                          timeout=120, cwd=WEB)


def test_the_dashboards_types_are_generated_from_todays_openapi(tmp_path):
    document = create_app(Settings.load([], {})).openapi()
    spec = tmp_path / "openapi.json"
    spec.write_text(json.dumps(document, indent=2, sort_keys=True))
    made = node(BIN / "openapi-typescript/bin/cli.js", spec, "-o", tmp_path / "api.d.ts")
    assert made.returncode == 0, made.stderr
    assert (tmp_path / "api.d.ts").read_text() == (WEB / "api.d.ts").read_text(), \
        "web/api.d.ts is out of date with the API: run make web-types"
    schemas = document["components"]["schemas"]
    # the twin's dataclasses' shapes, not open objects (shapes.py)
    assert schemas["TwinState"]["additionalProperties"] is False
    assert set(schemas["TwinState"]["required"]) >= {"q", "motion", "faults", "clearance",
                                                     "loop", "link", "part", "session"}
    assert schemas["Fault"]["properties"]["severity"]["enum"] == [
        "info", "advisory", "warning", "error", "critical"]


def test_the_dashboard_type_checks_against_the_api():
    checked = node(BIN / "typescript/bin/tsc", "-p", WEB / "tsconfig.json")
    assert checked.returncode == 0, checked.stdout + checked.stderr


def test_a_wrong_field_fails_the_check(tmp_path):
    """The check can fail: a copy of app.js reading a field the state does not have."""
    source = (WEB / "app.js").read_text()
    assert "s.pitch.toFixed(3)" in source
    for module in WEB.glob("*.js"):  # app.js imports the page's other modules
        (tmp_path / module.name).write_text(module.read_text())
    (tmp_path / "app.js").write_text(source.replace("s.pitch.toFixed(3)", "s.pich.toFixed(3)"))
    for name in ("api.d.ts", "globals.d.ts"):
        (tmp_path / name).write_text((WEB / name).read_text())
    (tmp_path / "tsconfig.json").write_text((WEB / "tsconfig.json").read_text())
    checked = node(BIN / "typescript/bin/tsc", "-p", tmp_path / "tsconfig.json")
    assert checked.returncode != 0
    assert "Property 'pich' does not exist" in checked.stdout
