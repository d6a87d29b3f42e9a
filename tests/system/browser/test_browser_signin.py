"""Signing in to the dashboard in real headless Chromium: with an operator token the page asks for it,
refuses a wrong one with a message, signs in with the right one (badge: name and role, the status socket
connects, the reads refused before sign-in arrive), keeps the token out of storage and URLs, and signs
out back to the dialog; a viewer sees the action buttons disabled and a read-only message when an action
is refused; with no token there is no dialog and the badge says no sign-in is needed."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator
from typing import Any

import pytest

from app.security.tokens import TokenStore
from tests.system.browser.chromium import dashboard_page
from tests.system.conftest import LiveServerFactory, SettingsFactory

pytestmark = [pytest.mark.browser, pytest.mark.asyncio]


def make_token(settings: Any, role: str, name: str) -> str:
    """A token in the service's own database, made before the server starts (as `touchtrace token add`)."""
    with TokenStore.open(settings.db_path) as store:
        return store.add(role, name).token


@contextlib.asynccontextmanager
async def dashboard(settings: Any, live_server: LiveServerFactory) -> AsyncIterator[tuple[Any, list[str]]]:
    """The dashboard of a live server in Chromium: (page, its uncaught errors); `settings` has its tokens."""
    async with live_server(settings) as host, dashboard_page(host, viewport={"width": 1400, "height": 1000}) as seen:
        yield seen


async def sign_in(page: Any, token: str) -> None:
    await page.fill("#signin-token", token)
    await page.click("#signin-submit")


async def test_operator_signs_in_watches_and_signs_out(make_settings: SettingsFactory, live_server: LiveServerFactory) -> None:
    from playwright.async_api import expect

    settings = make_settings(time_scale=2.0)  # gentle: Chromium shares the CPU with the control loop
    token = make_token(settings, "operator", "alice")
    async with dashboard(settings, live_server) as (page, errors):
        urls: list[str] = []
        page.on("request", lambda req: urls.append(req.url))
        await page.reload()  # from the start again, every request seen
        dialog = page.locator("#signin")
        await expect(dialog).to_be_visible(timeout=10_000)
        assert await page.get_attribute("#signin-token", "type") == "password"
        await expect(page.locator("#session-badge")).to_have_text("signed out")
        await expect(page.locator("#events-link")).to_have_class("badge off")
        assert await page.locator("#shape option").count() == 0  # the shapes' read waits for a token

        await sign_in(page, "not-the-token")
        await expect(page.locator("#signin-message")).to_contain_text("sign-in refused (401)", timeout=10_000)
        await expect(page.locator("#signin-message")).to_have_class("message error")
        await expect(dialog).to_be_visible()

        await sign_in(page, token)
        await expect(dialog).to_be_hidden(timeout=10_000)
        await expect(page.locator("#session-badge")).to_have_text("alice · operator")
        await expect(page.locator("#sign-out")).to_be_visible()
        # the status socket connected and statuses arrive; the refused read came back after sign-in
        await expect(page.locator("#events-link")).to_have_class("badge on", timeout=10_000)
        await expect(page.locator("#hardware")).to_contain_text("simulated cell", timeout=10_000)
        await expect(page.locator("#dev-robot")).to_have_class("badge on", timeout=10_000)
        await expect(page.locator("#shape option")).to_have_count(7, timeout=10_000)
        await expect(page.locator("#start")).to_be_enabled()
        assert await page.get_attribute("#start", "title") != "viewer: read-only"

        # the token lives only in the HttpOnly cookie on /api: not in storage, the input or any URL
        stored = await page.evaluate(
            "() => JSON.stringify([{...localStorage}, {...sessionStorage}, document.cookie,"
            " document.getElementById('signin-token').value])")
        assert token not in stored, stored
        assert not any(token in u for u in urls)
        cookies = await page.context.cookies()
        session = [c for c in cookies if c["name"] == "touchtrace_session"]
        assert len(session) == 1 and session[0]["httpOnly"] and session[0]["path"] == "/api", cookies
        assert session[0]["sameSite"] == "Strict"

        # a run streams its points; signing out closes the sockets, the run goes on in the service
        await page.select_option("#shape", "ellipse")
        await page.fill("#speed", "5")
        await page.click("#start")
        await page.wait_for_function(
            "() => window.touchtrace.state.points.length > 20 && window.touchtrace.state.streamStatus === 'live'",
            timeout=30_000)
        await page.click("#sign-out")
        await expect(dialog).to_be_visible(timeout=10_000)
        await expect(page.locator("#session-badge")).to_have_text("signed out")
        await expect(page.locator("#events-link")).to_have_class("badge off", timeout=10_000)
        await page.wait_for_function("() => window.touchtrace.state.streamStatus !== 'live'", timeout=10_000)
        assert not [c for c in await page.context.cookies() if c["name"] == "touchtrace_session"]
        before = await page.evaluate("() => window.touchtraceSession.dialogShown")
        n_before = await page.evaluate("() => window.touchtrace.state.points.length")

        # signing in again reconnects the status socket and the run's stream, which carries on
        await sign_in(page, token)
        await expect(dialog).to_be_hidden(timeout=10_000)
        await expect(page.locator("#events-link")).to_have_class("badge on", timeout=10_000)
        await page.wait_for_function(
            f"() => window.touchtrace.state.points.length > {n_before + 20}"
            " && window.touchtrace.state.streamStatus === 'live'", timeout=30_000)
        seqs = await page.evaluate("() => window.touchtrace.state.points.map(p => p.seq)")
        assert seqs == list(range(len(seqs)))  # the new snapshot: nothing lost or doubled
        assert await page.evaluate("() => window.touchtraceSession.dialogShown") == before
        await page.click("#stop")
        await expect(page.locator("#run-state")).to_have_text("stopped", timeout=15_000)
        assert not errors, errors


async def test_a_read_refused_before_sign_in_and_answered_after_it_is_retried_without_asking_again(
        make_settings: SettingsFactory, live_server: LiveServerFactory) -> None:
    """A slow reply: a read sent while signed out gets its 401 only after the sign-in succeeded. The page
    must send it again with the cookie and give the caller the real answer, not bring the dialog back."""
    from playwright.async_api import expect

    settings = make_settings()
    token = make_token(settings, "operator", "alice")
    async with dashboard(settings, live_server) as (page, errors):
        dialog = page.locator("#signin")
        await expect(dialog).to_be_visible(timeout=10_000)
        shown = await page.evaluate("() => window.touchtraceSession.dialogShown")
        refused_early, release = asyncio.Event(), asyncio.Event()
        statuses: list[int] = []

        async def answer_late(route: Any) -> None:
            if refused_early.is_set():  # the page's second try
                await route.continue_()
                return
            reply = await route.fetch()  # the service's own answer now, without a cookie: 401
            statuses.append(reply.status)
            refused_early.set()
            await release.wait()
            await route.fulfill(response=reply)

        await page.route(lambda url: "late-probe=1" in url, answer_late)
        read = asyncio.ensure_future(page.evaluate(
            "async () => { const r = await fetch('/api/shapes/ellipse?late-probe=1');"
            " return [r.status, (await r.json()).name]; }"))
        await asyncio.wait_for(refused_early.wait(), 10)
        await sign_in(page, token)
        await expect(dialog).to_be_hidden(timeout=10_000)
        await expect(page.locator("#session-badge")).to_have_text("alice · operator")
        release.set()
        try:
            status, name = await asyncio.wait_for(read, 15)
        except TimeoutError:
            shown_now = await page.evaluate("() => window.touchtraceSession.dialogShown")
            pytest.fail(f"the read never came back; the dialog was shown {shown_now - shown} more time(s)")
        assert statuses == [401]
        assert (status, name) == (200, "ellipse")
        await expect(dialog).to_be_hidden()
        assert await page.evaluate("() => window.touchtraceSession.dialogShown") == shown
        assert not errors, errors


async def test_viewer_sees_actions_disabled(make_settings: SettingsFactory, live_server: LiveServerFactory) -> None:
    from playwright.async_api import expect

    settings = make_settings()
    operator = make_token(settings, "operator", "alice")
    token = make_token(settings, "viewer", "vera")
    async with dashboard(settings, live_server) as (page, errors):
        await expect(page.locator("#signin")).to_be_visible(timeout=10_000)
        await sign_in(page, token)
        await expect(page.locator("#signin")).to_be_hidden(timeout=10_000)
        await expect(page.locator("#session-badge")).to_have_text("vera · viewer")
        # statuses arrive (each one re-renders the run form's buttons) and the actions stay disabled
        await expect(page.locator("#dev-robot")).to_have_class("badge on", timeout=10_000)
        await expect(page.locator("#shape option")).to_have_count(7, timeout=10_000)
        await page.evaluate(
            "() => { window.__statuses = 0;"
            " document.addEventListener('touchtrace:event', () => { window.__statuses += 1; }); }")
        await page.wait_for_function("() => window.__statuses >= 3", timeout=10_000)
        for sel in ("#start", "#calibrate", "#loc-start", "#wrist-calibrate", "#jog-run-start",
                    "#pos-form button", "#estop", "#panel-jog button.jog-move >> nth=0"):
            button = page.locator(sel)
            await expect(button).to_be_disabled()
            await expect(button).to_have_attribute("title", "viewer: read-only")
        # reading stays open: the tabs and the history refresh still work
        await expect(page.locator("#tabs button").first).to_be_enabled()
        await expect(page.locator("#refresh-history")).to_be_enabled()
        # an action the viewer still sends (here by hand) is refused with a message that says why
        status = await page.evaluate(
            "async () => (await fetch('/api/runs', {method: 'POST', headers: {'Content-Type': 'application/json'},"
            " body: JSON.stringify({shape: 'ellipse'})})).status")
        assert status == 403
        await expect(page.locator("#session-notice")).to_be_visible(timeout=5_000)
        await expect(page.locator("#session-notice")).to_contain_text("viewer: read-only")
        await expect(page.locator("#session-notice")).to_contain_text("vera")

        # signed out and in again as an operator, the page comes back with its own buttons' states
        await page.click("#sign-out")
        await expect(page.locator("#signin")).to_be_visible(timeout=10_000)
        await sign_in(page, operator)
        await expect(page.locator("#session-badge")).to_have_text("alice · operator", timeout=10_000)
        await expect(page.locator("#signin")).to_be_hidden()
        await expect(page.locator("#dev-robot")).to_have_class("badge on", timeout=10_000)
        await expect(page.locator("#start")).to_be_enabled(timeout=10_000)
        await expect(page.locator("#estop")).to_be_enabled()
        assert await page.get_attribute("#start", "title") != "viewer: read-only"
        assert not errors, errors


async def test_no_tokens_no_dialog(make_settings: SettingsFactory, live_server: LiveServerFactory) -> None:
    from playwright.async_api import expect

    async with dashboard(make_settings(), live_server) as (page, errors):
        await expect(page.locator("#session-badge")).to_have_text("no sign-in needed", timeout=10_000)
        await expect(page.locator("#events-link")).to_have_class("badge on", timeout=10_000)
        await expect(page.locator("#shape option")).to_have_count(7, timeout=10_000)
        await expect(page.locator("#signin")).to_be_hidden()
        await expect(page.locator("#sign-out")).to_be_hidden()
        await expect(page.locator("#start")).to_be_enabled()
        assert await page.evaluate("() => window.touchtraceSession.dialogShown") == 0
        assert not errors, errors
