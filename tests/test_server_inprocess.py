"""The same app in-process (httpx's ASGI transport inside the app's lifespan: emulator and
loop process started): routes, problems and roles without a socket; and the settings."""

from __future__ import annotations

import asyncio

import httpx
import pytest

from server.app import create_app
from server.settings import Settings

from .served import free_port

ADMIN = "inprocess-admin-token-0123456789"


async def _in_process(settings: Settings) -> None:
    """Every check inside one lifespan of the app (emulator and loop process started once)."""
    app = create_app(settings)
    headers = {"Authorization": f"Bearer {ADMIN}"}
    async with app.router.lifespan_context(app), httpx.AsyncClient(
            transport=httpx.ASGITransport(app=app), base_url="http://twin",
            headers=headers) as api:
        fk = await api.post("/api/v1/kinematics/fk", json={"joints": [0, 0, 0, 0]})
        assert fk.status_code == 200 and fk.json()["point"] == pytest.approx([1.2, 0, 0])
        jac = await api.post("/api/v1/kinematics/jacobian",
                             json={"joints": [0, 1.2, -1.6, -1.17]})
        assert jac.json()["singular"] is False
        limit = await api.post("/api/v1/kinematics/fk", json={"joints": [9, 0, 0, 0]})
        assert limit.status_code == 422 and limit.json()["type"] == "/problems/joint-limit"
        assert limit.headers["content-type"] == "application/problem+json"
        anonymous = await api.get("/api/v1/robot", headers={"Authorization": ""})
        assert anonymous.status_code == 401
        assert anonymous.headers["www-authenticate"] == "Bearer"
        viewer = (await api.post("/api/v1/tokens", json={"name": "screen",
                                                          "role": "viewer"})).json()
        denied = await api.post("/api/v1/lease",
                                headers={"Authorization": f"Bearer {viewer['token']}"})
        assert denied.status_code == 403 and denied.json()["type"] == "/problems/forbidden"
        schema = (await api.get("/openapi.json")).json()
        assert "Problem" in schema["components"]["schemas"]


def test_the_app_in_process(tmp_path):
    settings = Settings(data_dir=tmp_path, admin_token=ADMIN, viser_port=free_port(),
                        allowed_hosts=("twin",))  # the base URL's name
    asyncio.run(_in_process(settings))


def test_settings_from_flags_and_environment(tmp_path):
    s = Settings.load(["--port", "9000", "--cors-origins", "http://a,http://b"],
                      {"ARMTWIN_PORT": "7000", "ARMTWIN_RATE_HZ": "250",
                       "ARMTWIN_DATA_DIR": str(tmp_path)})
    assert s.port == 9000 and s.rate_hz == 250.0 and s.data_dir == tmp_path  # flags win
    assert s.cors_origins == ("http://a", "http://b") and s.host == "127.0.0.1"
    from twin.errors import InvalidInput

    with pytest.raises(InvalidInput, match="unknown option"):
        Settings.load(["--colour", "red"], {})
    with pytest.raises(InvalidInput, match="16 characters"):
        Settings.load([], {"ARMTWIN_ADMIN_TOKEN": "short"})
    with pytest.raises(InvalidInput):
        Settings.load(["--port", "http"], {})
