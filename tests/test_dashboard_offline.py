"""The dashboard losing its server and finding it again, in a real browser (Debian's
Chromium). A module of its own: its server is the only one running. Two whole stacks side by
side (each an emulator and a control loop in SCHED_FIFO, ~1 core between them, with the
kernel's real-time throttling off on this machine: sched_rt_runtime_us = period) left the
ordinary tasks so little that a second server's /health took 0.29 s median and 0.88 s at
worst with no browser running, and in a suite run it did not answer within 1 s for 60 s."""

from __future__ import annotations

import pytest
from playwright.sync_api import expect

from .browser import ARTIFACTS, chromium, view_off
from .served import free_port, serve_for_tests

ADMIN = "dashboard-offline-token-0123456789"


@pytest.fixture(scope="module")
def browser():
    yield from chromium()


def test_a_lost_server_is_shown_over_everything_within_a_second_and_recovers(
        tmp_path_factory, browser):
    """The server stops: within 1 s the page says so in a banner over everything, greys its
    values and disables every control but the e-stop; the server comes back on the same
    port: the page reconnects by itself and the controls return."""
    data = tmp_path_factory.mktemp("offline")
    port = free_port()
    first = serve_for_tests(data, ADMIN, "--holed", "0", port=port)
    base, _, _ = next(first)
    context = browser.new_context(viewport={"width": 1280, "height": 900})
    page = context.new_page()
    try:
        page.goto(f"{base}/?token={ADMIN}")
        view_off(page)  # (holding the page's thread, it would rightly be shown as a lost link)
        expect(page.locator("#lifecycle")).to_have_text("connected", timeout=20000)
        expect(page.locator("#offline")).to_be_hidden(timeout=5000)
        expect(page.locator("#take")).to_be_enabled(timeout=5000)
        first.close()  # the server stops (its process ends: a slow machine takes seconds)
        ended = page.evaluate("Date.now()")
        expect(page.locator("#offline")).to_be_visible(timeout=5000)
        shown = int(page.locator("#offline").get_attribute("data-since"))
        assert shown - ended < 1000, shown - ended  # (or before: its socket closed first)
        page.screenshot(path=ARTIFACTS / "offline.png")
        assert page.locator("#lifecycle").inner_text() == "-"
        for control in ("#take", "#enable", "#stop", "#reset", "#cell-start", "#replay-load"):
            assert page.locator(control).is_disabled(), control
        assert page.locator("#estop").is_enabled()
        again = serve_for_tests(data, ADMIN, "--holed", "0", port=port)
        next(again)
        try:
            expect(page.locator("#offline")).to_be_hidden(timeout=20000)
            expect(page.locator("#lifecycle")).to_have_text("connected", timeout=10000)
            expect(page.locator("#take")).to_be_enabled(timeout=5000)
        finally:
            again.close()
    finally:
        context.close()
        first.close()  # (the server stopped, whatever failed: never left running to the end)
