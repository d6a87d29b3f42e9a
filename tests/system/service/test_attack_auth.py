"""Issue 12, tried as an attacker: who may move the arm. The whole service (a real simulated cell) with an
operator and a viewer token; every refusal's status, and that a refused action left nothing behind.

HTTP goes in-process (httpx ASGITransport); WebSockets and the refusals' statuses on the wire through a
real loopback uvicorn.
"""

from __future__ import annotations

import asyncio
import json
import os
import shutil
from pathlib import Path
from typing import Any

import httpx
import pytest
from websockets.asyncio.client import connect
from websockets.exceptions import InvalidStatus

from app.cli import main as cli_main
from app.security.bind import check_bind
from app.security.tokens import TokenStore
from app.settings import Settings
from tests.conftest import require_or_skip
from tests.system.conftest import (
    BASE_URL,
    FAST_RUN,
    JSON_HEADERS,
    ApiClientFactory,
    LiveServerFactory,
    RobotAtRest,
    SettingsFactory,
    run_lab_script,
)
from tests.system.service.conftest import (
    OPERATOR,
    VIEWER,
    AddTokens,
    Detail,
    GuardedClientFactory,
)

SHAPE = {"name": "my-disc", "kind": "circle", "center_mm": [380.0, 0.0], "radius_mm": 40.0}


@pytest.mark.asyncio
async def test_tokens_and_roles_decide_who_reads_and_who_acts(guarded_client: GuardedClientFactory,
                                                              settings: Settings, detail: Detail) -> None:
    async with guarded_client(settings) as (client, tokens):
        assert (await client.get("/api/health")).status_code == 200  # monitors and the HEALTHCHECK need none
        for method, path in (("GET", "/api/runs"), ("POST", "/api/shapes"), ("GET", "/api/session")):
            r = await client.request(method, path, json=SHAPE if method == "POST" else None)
            assert r.status_code == 401, (method, path)
            assert r.headers["www-authenticate"].startswith("Bearer")
        wrong = await client.get("/api/runs", headers={"Authorization": "Bearer tt_not-a-token"})
        assert wrong.status_code == 401 and "wrong or revoked" in detail(wrong)
        malformed = await client.get("/api/runs", headers={"Authorization": "Basic YWxpY2U6cHc="})
        assert malformed.status_code == 401

        viewer = tokens.auth("viewer")
        assert (await client.get("/api/runs", headers=viewer)).status_code == 200
        refused = await client.post("/api/shapes", json=SHAPE, headers=viewer)
        assert refused.status_code == 403 and VIEWER in detail(refused)
        assert (await client.post("/api/runs", json=FAST_RUN, headers=viewer)).status_code == 403
        assert (await client.get("/api/runs", headers=tokens.auth("operator"))).json() == []  # nothing started

        operator = tokens.auth("operator")
        assert (await client.post("/api/shapes", json=SHAPE, headers=operator)).status_code == 201
        me = (await client.get("/api/session", headers=operator)).json()
        assert me == {"auth_required": True, "signed_in": True, "name": OPERATOR, "role": "operator", "via": "bearer"}


@pytest.mark.asyncio
async def test_every_action_records_the_token_that_did_it(guarded_client: GuardedClientFactory,
                                                          settings: Settings) -> None:
    async with guarded_client(settings) as (client, tokens):
        operator = tokens.auth("operator")
        run = await client.post("/api/runs", json=FAST_RUN, headers=operator)
        assert run.status_code == 201 and run.json()["actor"] == OPERATOR
        stopped = await client.post(f"/api/runs/{run.json()['id']}/stop", headers=operator)
        assert stopped.json()["state"] == "stopped" and stopped.json()["actor"] == OPERATOR
        table = {"force_g": [0.0, 100.0, 170.0], "delta_mm": [0.0, 0.2, 0.4]}
        cal = await client.post("/api/calibrations", json={"table": table}, headers=operator)
        assert cal.status_code == 201 and cal.json()["actor"] == OPERATOR
        listed = (await client.get("/api/runs", headers=tokens.auth("viewer"))).json()
        assert [r["actor"] for r in listed] == [OPERATOR]
        assert (await client.get("/api/calibrations", headers=operator)).json()[0]["actor"] == OPERATOR


@pytest.mark.asyncio
async def test_the_jaw_procedures_record_their_actor_too(guarded_client: GuardedClientFactory,
                                                         loc_settings: Settings,
                                                         calibration_json: dict[str, Any]) -> None:
    async with guarded_client(loc_settings) as (client, tokens):
        operator = tokens.auth("operator")
        wrist = await client.post("/api/calibrations/wrist", json={"calibration": calibration_json}, headers=operator)
        assert wrist.status_code == 201 and wrist.json()["actor"] == OPERATOR
        loc = await client.post("/api/localizations", json={"shape": "bean"}, headers=operator)
        assert loc.status_code == 201 and loc.json()["actor"] == OPERATOR
        stopped = await client.post(f"/api/localizations/{loc.json()['id']}/stop", headers=operator)
        assert stopped.json()["state"] in ("stopped", "completed") and stopped.json()["actor"] == OPERATOR
        listed = await client.get("/api/localizations", headers=tokens.auth("viewer"))
        assert [x["actor"] for x in listed.json()] == [OPERATOR]


@pytest.mark.asyncio
async def test_a_revoked_token_is_refused_at_once(tmp_path: Path, guarded_client: GuardedClientFactory,
                                                  settings: Settings, detail: Detail) -> None:
    async with guarded_client(settings) as (client, tokens):
        operator = tokens.auth("operator")
        assert (await client.get("/api/runs", headers=operator)).status_code == 200
        with TokenStore.open(tmp_path / "touchtrace.sqlite3") as store:  # `touchtrace token revoke alice`
            store.revoke(OPERATOR)
        r = await client.post("/api/shapes", json=SHAPE, headers=operator)
        assert r.status_code == 401 and "wrong or revoked" in detail(r)
        assert (await client.get("/api/shapes/my-disc", headers=tokens.auth("viewer"))).status_code == 404


@pytest.mark.asyncio
async def test_the_dashboard_signs_in_with_a_cookie(guarded_client: GuardedClientFactory, settings: Settings) -> None:
    async with guarded_client(settings) as (client, tokens):
        wrong = await client.post("/api/session", json={"token": "tt_guess"})
        assert wrong.status_code == 401 and "set-cookie" not in wrong.headers
        r = await client.post("/api/session", json={"token": tokens.viewer})
        assert r.status_code == 200 and r.json()["name"] == VIEWER and r.json()["role"] == "viewer"
        set_cookie = r.headers["set-cookie"].lower()
        assert "httponly" in set_cookie and "samesite=strict" in set_cookie and tokens.viewer.lower() not in set_cookie
        # the client keeps the cookie: reads pass, acts do not (a viewer)
        assert (await client.get("/api/runs")).status_code == 200
        assert (await client.get("/api/session")).json()["via"] == "session"
        assert (await client.post("/api/shapes", json=SHAPE)).status_code == 403
        assert (await client.delete("/api/session")).status_code == 204
        client.cookies.clear()
        assert (await client.get("/api/runs")).status_code == 401


@pytest.mark.asyncio
async def test_a_cross_site_form_cannot_move_the_arm(guarded_client: GuardedClientFactory,
                                                     settings: Settings, robot_at_rest: RobotAtRest) -> None:
    """A plain HTML form: x-www-form-urlencoded, empty body, from the operator's browser (its cookie)."""
    async with guarded_client(settings) as (client, tokens):
        before = await robot_at_rest(client)
        pose0 = (before.x_mm, before.y_mm, before.yaw_deg)
        assert (await client.post("/api/session", json={"token": tokens.operator})).status_code == 200
        # the simulated cell's first-start calibration (virtual time) is the only record before the attack
        calibrations0 = (await client.get("/api/calibrations")).json()
        assert [c["reason"].startswith("measured in virtual time") for c in calibrations0] == [True]
        form = {"Content-Type": "application/x-www-form-urlencoded"}
        for path in ("/api/calibrations", "/api/calibrations/wrist", "/api/runs", "/api/localizations"):
            r = await client.post(path, content=b"", headers=form)
            assert r.status_code == 415, path
            assert client.services.lease.holder is None  # nothing took the robot
        text = await client.post("/api/calibrations", content=b"", headers={"Content-Type": "text/plain"})
        assert text.status_code == 415
        # the same request with the operator's cookie but from another site's page
        evil = await client.post("/api/calibrations", json={}, headers={"Origin": "http://evil.example"})
        assert evil.status_code == 403
        assert (await client.get("/api/calibrations")).json() == calibrations0  # nothing new was measured
        assert (await client.get("/api/calibrations/wrist")).json() == []
        after = await robot_at_rest(client)
        assert (after.x_mm, after.y_mm, after.yaw_deg) == pose0  # the arm did not move


@pytest.mark.asyncio
async def test_a_foreign_host_is_refused_but_a_configured_one_is_served(guarded_client: GuardedClientFactory,
                                                                        make_settings: SettingsFactory,
                                                                        detail: Detail) -> None:
    async with guarded_client(make_settings(allowed_hosts=("cell-pc",))) as (client, tokens):
        viewer = tokens.auth("viewer")
        rebinding = await client.get("/api/runs", headers={**viewer, "Host": "evil.example"})
        assert rebinding.status_code == 400 and "allowed_hosts" in detail(rebinding)
        assert (await client.get("/api/health", headers={"Host": "evil.example:8000"})).status_code == 400
        assert (await client.get("/api/runs", headers={**viewer, "Host": "cell-pc:8000"})).status_code == 200
        assert (await client.get("/", headers={"Host": "evil.example"})).status_code == 400  # the dashboard too


async def ws_open(host: str, path: str, **headers: str) -> dict:
    async with connect(f"ws://{host}{path}", additional_headers=headers, open_timeout=10, max_size=None) as ws:
        return json.loads(await ws.recv())


async def ws_refused(host: str, path: str, **headers: str) -> int:
    with pytest.raises(InvalidStatus) as denied:
        await ws_open(host, path, **headers)
    return denied.value.response.status_code


@pytest.mark.asyncio
async def test_websockets_need_a_token_and_our_origin_and_are_capped(make_settings: SettingsFactory,
                                                                     add_tokens: AddTokens,
                                                                     live_server: LiveServerFactory) -> None:
    settings = make_settings(max_ws_clients=2)
    tokens = add_tokens(settings.db_path)
    async with live_server(settings) as host:
        viewer = {"Authorization": f"Bearer {tokens.viewer}"}
        assert await ws_refused(host, "/api/events") == 401
        assert await ws_refused(host, "/api/events", Authorization="Bearer tt_wrong") == 401
        assert await ws_refused(host, "/api/events", **viewer, Origin="http://evil.example") == 403
        first = await ws_open(host, "/api/events", **viewer, Origin=f"http://{host}")  # viewers may watch
        assert first["type"] == "status"
        # the cap: two held open, the third is refused with 429, a place freed is taken again
        async with connect(f"ws://{host}/api/events", additional_headers=viewer) as a, \
                connect(f"ws://{host}/api/events", additional_headers=viewer) as b:
            await a.recv()
            await b.recv()
            assert await ws_refused(host, "/api/events", **viewer) == 429
        for _ in range(250):  # the server notices the two closes a moment after the client
            if host.app.state.ws_clients == 0:
                break
            await asyncio.sleep(0.02)
        assert (await ws_open(host, "/api/events", **viewer))["type"] == "status"
        async with httpx.AsyncClient(base_url=f"http://{host}", headers=JSON_HEADERS) as http:
            assert (await http.get("/api/runs", headers=viewer)).status_code == 200


def test_serve_on_a_network_address_needs_an_operator_token(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    db = tmp_path / "cell.sqlite3"
    code = cli_main(["serve", "--host", "0.0.0.0", "--db", str(db)])  # refused before anything binds
    err = capsys.readouterr().err
    assert code == 2
    assert "touchtrace token add --role operator" in err and "0.0.0.0" in err
    with TokenStore.open(db) as store:
        store.add("viewer", "only-a-viewer")
    assert cli_main(["serve", "--host", "192.168.1.20", "--db", str(db)]) == 2  # a viewer is not enough
    assert check_bind("127.0.0.1", db) is None and check_bind("localhost", db) is None  # the quickstart
    assert cli_main(["token", "add", "--role", "operator", "--db", str(db)]) == 0
    token = capsys.readouterr().out.strip().splitlines()[-1]
    assert token.startswith("tt_") and check_bind("0.0.0.0", db) is None
    assert cli_main(["token", "revoke", "operator-1", "--db", str(db)]) == 0
    assert check_bind("0.0.0.0", db) is not None


@pytest.mark.asyncio
async def test_the_loopback_quickstart_needs_no_token(api_client: ApiClientFactory, settings: Settings) -> None:
    async with api_client(settings) as client:
        assert str(client.base_url).startswith(BASE_URL)
        r = await client.post("/api/shapes", json=SHAPE)
        assert r.status_code == 201
        run = await client.post("/api/runs", json=FAST_RUN)
        assert run.status_code == 201 and run.json()["actor"] == "anonymous"
        assert (await client.post(f"/api/runs/{run.json()['id']}/stop")).status_code == 200


@pytest.mark.asyncio
async def test_the_lab_scripts_send_the_token_from_the_environment(tmp_path: Path, settings: Settings,
                                                                   add_tokens: AddTokens,
                                                                   live_server: LiveServerFactory) -> None:
    require_or_skip(shutil.which("curl") is not None, "curl")
    tokens = add_tokens(settings.db_path)

    async def script(host: str, token: str | None, *args: str) -> tuple[int, str, str]:
        env = {k: v for k, v in os.environ.items() if k != "TOUCHTRACE_TOKEN"} | {"TOUCHTRACE_URL": f"http://{host}"}
        if token is not None:
            env["TOUCHTRACE_TOKEN"] = token
        return await run_lab_script(args[0], *args[1:], cwd=tmp_path, env=env)

    async with live_server(settings) as host:
        code, _, err = await script(host, None, "start_run.sh", "circle", "10")
        assert code == 1 and "HTTP 401" in err
        code, _, err = await script(host, tokens.viewer, "start_run.sh", "circle", "10")
        assert code == 1 and "HTTP 403" in err
        code, out, err = await script(host, tokens.operator, "start_run.sh", "circle", "10")
        assert code == 0, err
        run_id = out.strip()
        code, out, err = await script(host, tokens.operator, "stop_run.sh", run_id)  # bodiless, still JSON
        assert code == 0 and out.strip() == "stopped", err
        code, out, err = await script(host, tokens.viewer, "watch_run.sh", run_id, "0.2")
        assert code == 0 and f"run {run_id} stopped" in out, err
