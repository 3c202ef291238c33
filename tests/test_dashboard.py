"""The dashboard in a real browser (Debian's Chromium, headless, driven by Playwright)
against a real server with the emulator: log in, live state, hold-to-run jog, e-stop,
acknowledge and reset, and the cell sorting pieces. Screenshots of each step go to
tests/artifacts/."""

from __future__ import annotations

import json
import re
import socket
import time
from pathlib import Path

import httpx
import pytest
from PIL import Image
from playwright.sync_api import expect

from .browser import ARTIFACTS, chromium, view_off
from .served import recovered, serve_for_tests, wait_for

ADMIN = "dashboard-admin-token-0123456789"
#: the Scenarios panel's file: one piece on the Python model
ONE_PIECE = "[run]\nseed = 2\npieces = 1\nmax_time = 120.0\n\n[cell]\nspeed = 0.8\n"


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """The server the pages use: (base URL, port, data folder)."""
    # a 10 s lease: the page renews it every few seconds even on a loaded machine
    scenarios = tmp_path_factory.mktemp("dashboard-scenarios")
    (scenarios / "one.toml").write_text(ONE_PIECE)
    yield from serve_for_tests(tmp_path_factory.mktemp("dashboard"), ADMIN,
                               "--lease-seconds", "10", "--holed", "0",
                               "--scenarios-dir", str(scenarios),
                               # Chromium shares the 2 cores with the real-time emulator:
                               # the cell runs at a 60 % speed override here
                               "--cell-speed", "0.6")


@pytest.fixture(scope="module")
def browser_page(served):
    for browser in chromium():
        # (a context of its own, so that a test can open a second tab beside the page)
        yield served[0], browser.new_context(viewport={"width": 1280, "height": 900}
                                             ).new_page()


def emulator_command(data: Path, **command: object) -> dict:
    """A command on the server's emulator's control socket (its fault injection)."""
    with socket.socket(socket.AF_UNIX) as control:
        control.settimeout(10)
        control.connect(str(data / "emulator" / "emulator.sock"))
        control.sendall((json.dumps(command) + "\n").encode())
        reply = json.loads(control.makefile().readline())
    assert reply["ok"], reply
    return reply


def banner_shows(page, base: str, text: str, timeout: float = 10.0) -> None:
    """The state banner comes to show `text` within `timeout` s. A LOOP_SLOW alarm standing
    in its way (a loaded machine slows the loop: the banner rightly shows a warning first) is
    acknowledged, by id, as an operator would; nothing else is: the test is about `text`."""
    banner = page.locator("#state-banner")
    headers = {"Authorization": f"Bearer {ADMIN}"}
    deadline = time.monotonic() + timeout
    while text not in (shown := banner.inner_text()) and time.monotonic() < deadline:
        if "ALARM: LOOP_SLOW" in shown:
            for fault in httpx.get(f"{base}/api/v1/faults", headers=headers, timeout=10).json():
                if fault["code"] == "LOOP_SLOW" and not fault["acknowledged"]:
                    httpx.post(f"{base}/api/v1/faults/{fault['id']}/ack", headers=headers,
                               timeout=10)
        time.sleep(0.1)
    expect(banner).to_contain_text(text, timeout=1000)


def test_dashboard_login_jog_estop_and_reset(browser_page):
    base, page = browser_page
    requested: list[str] = []
    page.on("request", lambda request: requested.append(request.url))
    page.goto(f"{base}/?token={ADMIN}")
    expect(page.locator("#app")).to_be_visible()
    assert "token" not in page.url  # the token left the address bar
    page.screenshot(path=ARTIFACTS / "0-opened.png")
    view_off(page)  # (the next test draws the view)
    expect(page.locator("#lifecycle")).to_have_text("connected", timeout=15000)
    # what the controller drives, from its STATE: nothing yet
    expect(page.locator("#pump")).to_have_text("off")
    expect(page.locator("#belt")).to_have_text("stop")
    page.screenshot(path=ARTIFACTS / "1-connected.png")

    page.click("#take")
    expect(page.locator("#message")).to_have_text("take control: done", timeout=10000)
    expect(page.locator("#lease")).to_have_text("admin", timeout=10000)
    page.click("#enable")
    expect(page.locator("#lifecycle")).to_have_text("enabled", timeout=10000)
    # after power-up the joints' angles are not known: the page says so, and Home finds them
    # (each joint to its switch and back, then the twin's move to the park pose)
    expect(page.locator("#homed")).to_have_text("not homed: j1 j2 j3 j4")
    banner_shows(page, base, "NOT HOMED", 5)
    page.click("#home")
    expect(page.locator("#lifecycle")).to_have_text("homing", timeout=5000)
    expect(page.locator("#state-banner")).to_contain_text("HOMING")
    expect(page.locator("#homed")).to_have_text("homed", timeout=30000)
    expect(page.locator("#motion")).to_contain_text("succeeded", timeout=15000)
    banner_shows(page, base, "READY", 5)
    before = float(page.locator("#q0").inner_text())

    jog = page.locator("#jog-j1-plus")
    jog.hover()
    page.mouse.down()  # hold to run
    expect(page.locator("#lifecycle")).to_have_text("jogging", timeout=5000)
    page.wait_for_timeout(800)
    page.screenshot(path=ARTIFACTS / "2-jogging.png")
    page.mouse.up()  # released: the jog stops
    expect(page.locator("#lifecycle")).to_have_text("enabled", timeout=5000)
    page.wait_for_timeout(600)
    moved = float(page.locator("#q0").inner_text()) - before
    assert 0.1 < moved < 0.5, moved  # ~0.3 rad/s for ~0.8 s
    settled = page.locator("#q0").inner_text()
    page.wait_for_timeout(500)
    assert page.locator("#q0").inner_text() == settled  # it stays stopped

    # plan the seed's motions from the current state and execute them
    page.click("#plan")  # joint move to the default goal, the seed's [0, 0.9, 0.3]
    expect(page.locator("#plan-info")).to_contain_text("joint quintic", timeout=5000)
    # the seed's figures: q(t) and qd(t) of the four joints, drawn by uPlot
    for plot in ("#plot-q", "#plot-qd"):
        expect(page.locator(f"{plot} canvas")).to_be_visible(timeout=5000)
        legend = page.locator(f"{plot} .u-legend").inner_text()
        assert all(joint in legend for joint in ("j1", "j2", "j3", "j4")), legend
    page.locator("#plots").screenshot(path=ARTIFACTS / "2a-plan-plots.png")
    plan_id = int(page.locator("#plan-info").inner_text().split()[0].lstrip("#"))
    page.click("#execute")
    expect(page.locator("#motion")).to_contain_text("succeeded", timeout=15000)
    # its execution traced over the plan from telemetry: the cursor at the end, and the
    # last measured joints where the plan ends (the drives' 1-count deadband, 0.4 mrad)
    planned = httpx.get(f"{base}/api/v1/trajectories/{plan_id}", timeout=10,
                        headers={"Authorization": f"Bearer {ADMIN}"}).json()
    trace = page.locator("#plot-q")
    page.wait_for_function(f"() => Math.abs(Number(document.getElementById('plot-q')"
                           f".dataset.cursor) - {planned['duration']}) < 0.02", timeout=5000)
    assert int(trace.get_attribute("data-measured")) >= 10 * planned["duration"] - 3
    end = json.loads(trace.get_attribute("data-end"))
    assert max(abs(a - b) for a, b in zip(end, planned["data"]["q"][-1], strict=True)) < 0.003
    page.locator("#plots").screenshot(path=ARTIFACTS / "2a-plan-measured.png")
    page.select_option("#plan-kind", "line")
    page.select_option("#timing", "constant")
    page.fill("#goal-z", "0")
    page.fill("#duration", "3")
    page.click("#plan")
    expect(page.locator("#plan-info")).to_contain_text("line constant, 3.000 s")
    page.click("#execute")
    expect(page.locator("#motion")).to_contain_text("running", timeout=5000)
    page.screenshot(path=ARTIFACTS / "2b-line.png")
    expect(page.locator("#motion")).to_contain_text("succeeded", timeout=15000)
    tool = [float(v) for v in page.locator("#tool").inner_text().split(",")]
    assert abs(tool[0]) < 2e-3 and abs(tool[1] - 0.9) < 2e-3 and abs(tool[2]) < 2e-3

    # a preview from a named pose to joints: plotted, not executable from here
    page.select_option("#start-kind", "pose")
    page.fill("#start-value", "home")
    page.select_option("#plan-kind", "joint")
    page.select_option("#goal-kind", "joints")
    page.fill("#goal-pose", "0.5, 1.0, -1.4, -1.1708")
    page.click("#plan")
    expect(page.locator("#plan-info")).to_contain_text("joint quintic", timeout=5000)
    expect(page.locator("#execute")).to_be_disabled()
    page.select_option("#start-kind", "current")

    z0 = float(page.locator("#tool").inner_text().split(",")[2])
    page.keyboard.down("PageUp")  # Cartesian jog up at the slider's 50 mm/s, held
    expect(page.locator("#lifecycle")).to_have_text("jogging", timeout=5000)
    page.wait_for_timeout(1000)
    page.keyboard.up("PageUp")
    expect(page.locator("#lifecycle")).to_have_text("enabled", timeout=5000)
    page.wait_for_timeout(400)
    rise = float(page.locator("#tool").inner_text().split(",")[2]) - z0
    assert 0.02 < rise < 0.09, rise  # ~50 mm/s for ~1 s

    page.keyboard.press("Escape")  # the e-stop shortcut
    expect(page.locator("#lifecycle")).to_have_text("estop", timeout=5000)
    expect(page.locator('#faults tr[data-code="ESTOP"]')).to_be_visible()
    expect(page.locator("#events li", has_text="estop")).not_to_have_count(0, timeout=5000)
    page.screenshot(path=ARTIFACTS / "3-estop.png")
    page.click("#ack-all")
    expect(page.locator("#reset")).to_be_enabled(timeout=5000)
    page.click("#reset")
    expect(page.locator("#lifecycle")).to_have_text("connected", timeout=10000)
    expect(page.locator("#faults-none")).to_be_visible()
    page.screenshot(path=ARTIFACTS / "4-reset.png")

    # the cell: a MES job, started from the page, pieces sorted, pause, resume, stop
    job = httpx.post(f"{base}/api/v1/cell/jobs", headers={"Authorization": f"Bearer {ADMIN}"},
                     json={"id": "MES-D", "pieces": [{"id": 1001, "kind": "scrap"},
                                                     {"id": 1002, "kind": "blank"}],
                           "at_end": "run_on"})  # the line's pieces go on after the job
    assert job.status_code == 201, job.text
    queued = page.locator('#jobs tr[data-job="MES-D"]')
    assert "manual mode: switch to Auto first" in gated(page, "#cell-start")
    page.click("#mode-auto")  # the operating mode: the cell owns the arm in auto
    expect(page.locator("#mode-auto")).to_have_attribute("aria-pressed", "true")
    page.click("#cell-start")
    expect(page.locator("#cell-mode")).to_have_text("running", timeout=10000)
    expect(page.locator("#cell-phase")).to_have_text("descend", timeout=30000)
    # its own moves: the current one's plan (fetched by its motion id) and its trace
    expect(page.locator("#plot-q")).to_have_attribute("data-mode", "cell")
    page.wait_for_function("() => document.getElementById('plot-q').dataset.motion !== '' && "
                           "Number(document.getElementById('plot-q').dataset.measured) > 0",
                           timeout=10000)
    traced = int(page.locator("#plot-q").get_attribute("data-motion"))
    move = httpx.get(f"{base}/api/v1/motion/{traced}/plan", timeout=10,
                     headers={"Authorization": f"Bearer {ADMIN}"})
    assert move.status_code == 200 and move.json()["duration"] > 0, move.text
    page.screenshot(path=ARTIFACTS / "5-cell-descend.png")
    expect(page.locator("#pieces tbody tr").first).to_be_visible(timeout=30000)
    page.wait_for_function(
        "() => Number(document.getElementById('cell-placed').textContent) + "
        "Number(document.getElementById('cell-scrapped').textContent) >= 2", timeout=60000)
    expect(queued).to_contain_text("done", timeout=10000)
    expect(queued).to_contain_text("2/2")
    expect(page.locator("#job-notice")).to_contain_text(
        "Job MES-D is complete: 2 pieces (1 placed, 1 scrapped); the cell runs on.")
    page.locator("#cell-panel").screenshot(path=ARTIFACTS / "5a-job-done.png")
    page.click("#job-notice-close")
    page.click("#cell-pause")
    expect(page.locator("#cell-mode")).to_have_text("paused", timeout=10000)
    page.screenshot(path=ARTIFACTS / "6-cell-paused.png")
    page.click("#cell-resume")
    expect(page.locator("#cell-mode")).not_to_have_text("paused", timeout=10000)
    page.click("#cell-stop")
    expect(page.locator("#cell-mode")).to_have_text("stopped", timeout=30000)
    page.click("#mode-manual")  # back to the operator's motion
    expect(page.locator("#mode-manual")).to_have_attribute("aria-pressed", "true")
    statuses = page.locator("#pieces tbody td:nth-child(2)").all_inner_texts()
    assert {"placed", "scrapped"} & set(statuses), statuses
    assert page.locator("#cell-cycle").inner_text() != "- s"
    page.screenshot(path=ARTIFACTS / "7-cell-stopped.png", full_page=True)
    # offline: every request the page made went to this server
    own = (base, base.replace("http://", "ws://"), "about:", "blob:", "data:")
    assert requested and all(url.startswith(own) for url in requested), \
        [url for url in requested if not url.startswith(own)]


def test_login_form_and_bad_token(browser_page):
    base, page = browser_page
    context = page.context.browser.new_context()
    fresh = context.new_page()
    fresh.goto(f"{base}/")
    expect(fresh.locator("#login")).to_be_visible()
    # the server is up: the banner asks for the token (it said DISCONNECTED, in magenta)
    expect(fresh.locator("#state-banner")).to_contain_text("LOG IN")
    assert fresh.locator("#state-banner").get_attribute("data-level") == "normal"
    fresh.fill("#token", "not-a-token")
    fresh.click("#login-form button")
    expect(fresh.locator("#login-error")).to_contain_text("unknown token")
    fresh.fill("#token", ADMIN)
    fresh.click("#login-form button")
    expect(fresh.locator("#app")).to_be_visible()
    context.close()


def in_control(page, base: str) -> None:
    """The dashboard opened afresh (the 3D view unloaded: it renders WebGL in software, ~1.2
    of the 2 cores) and control taken."""
    recovered(base, ADMIN)
    page.goto(f"{base}/?token={ADMIN}")
    expect(page.locator("#app")).to_be_visible()
    view_off(page)
    page.click("#take")
    expect(page.locator("#lease")).to_have_text("admin", timeout=10000)
    # this page holds it (the holder's name alone may be another page's lease); if not, the
    # page's message says why
    page.wait_for_function("() => document.getElementById('lease').dataset.lease || "
                           "document.getElementById('message').textContent.startsWith("
                           "'take control:')", timeout=10000)
    assert page.locator("#lease").get_attribute("data-lease"), \
        page.locator("#message").inner_text()
    expect(page.locator("#lifecycle")).not_to_have_text("-", timeout=10000)
    if page.locator("#lifecycle").inner_text() in ("fault", "estop"):  # say which
        faults = httpx.get(f"{base}/api/v1/faults", timeout=10,
                           headers={"Authorization": f"Bearer {ADMIN}"}).json()
        raise AssertionError(f"the twin is {page.locator('#lifecycle').inner_text()}: "
                             f"{[(f['code'], f['message']) for f in faults]}")


def test_control_is_kept_with_the_page_in_a_background_tab_and_its_loss_is_loud(
        browser_page, request):
    """The page holds the lease (10 s, renewed every ~3 s by its worker's timer) while
    another tab is in front for 30 s, three lease lifetimes; when the lease is taken away
    it says so in a banner. (Headless Chromium keeps every tab "visible", so the background
    tab's slowed timers, which the worker's timer escapes, are not reproduced here.)"""
    base, page = browser_page
    api = httpx.Client(base_url=f"{base}/api/v1", headers={"Authorization": f"Bearer {ADMIN}"})
    request.addfinalizer(api.close)  # also when an assertion fails (its socket would be
    in_control(page, base)           # collected in a later test, as a ResourceWarning)
    other = page.context.new_page()
    other.goto(f"{base}/api/v1/health")
    other.bring_to_front()
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:  # three lease lifetimes, checked from outside
        assert api.get("/lease").json()["holder"] == "admin"
        time.sleep(1)
    page.bring_to_front()
    other.close()
    assert page.locator("#lease-lost").is_hidden()
    lease = page.locator("#lease").get_attribute("data-lease")
    assert api.delete(f"/lease/{lease}").status_code == 204  # taken away (released for it)
    expect(page.locator("#lease-lost")).to_be_visible(timeout=10000)
    page.screenshot(path=ARTIFACTS / "lease-lost.png")
    page.click("#take")
    expect(page.locator("#lease-lost")).to_be_hidden(timeout=10000)
    # a reload (or another tab with the same token) finds its own token's lease still live:
    # it is offered back at once, not refused as someone else's until it lapses
    before = page.locator("#lease").get_attribute("data-lease")
    page.goto(f"{base}/?token={ADMIN}")
    view_off(page)
    banner_shows(page, base, "Your token holds control in another page")
    expect(page.locator("#take")).to_be_enabled(timeout=5000)
    assert api.get("/lease").json()["holder"] == "admin"  # (the old page's lease, live)
    page.click("#take")
    expect(page.locator("#lease")).to_have_attribute("data-lease", re.compile("."),
                                                     timeout=10000)
    assert page.locator("#lease").get_attribute("data-lease") != before


def stall(page, seconds: float) -> None:
    """Keep the page's main thread busy for `seconds` (a long render, a collection, a slow
    machine), from a task of its own, so that this call returns at once."""
    page.evaluate(f"setTimeout(() => {{ const t = Date.now(); while (Date.now() - t < "
                  f"{seconds * 1000:.0f}) {{}} }}, 0)")


def test_a_page_that_stalls_keeps_control_within_the_lease_and_says_when_it_lost_it(
        browser_page, request):
    """The page in control (a 10 s lease, renewed every 2 s by its worker's timer) has its
    main thread busy for 6 s (issue 32's report: the lease was gone a second later; with
    renewals every 3.3 s, 0.7 s were left in the worst case): it keeps control throughout,
    checked from outside. Busy for 13 s, longer than the lease: the lease lapses, and the
    page says so when it wakes."""
    base, page = browser_page
    api = httpx.Client(base_url=f"{base}/api/v1", headers={"Authorization": f"Bearer {ADMIN}"})
    request.addfinalizer(api.close)
    in_control(page, base)
    lease = page.locator("#lease").get_attribute("data-lease")
    stall(page, 6.0)
    deadline = time.monotonic() + 9.0  # the stall and 3 s after it
    while time.monotonic() < deadline:
        current = api.get("/lease").json()
        assert current["holder"] == "admin" and current["expires_in"] > 0, current
        time.sleep(0.5)
    assert page.locator("#lease").get_attribute("data-lease") == lease
    assert page.locator("#lease-lost").is_hidden()
    stall(page, 13.0)
    time.sleep(11.0)
    assert api.get("/lease").json()["holder"] is None  # lapsed while the page was away
    expect(page.locator("#lease-lost")).to_be_visible(timeout=10000)
    expect(page.locator("#message")).to_contain_text("no longer have control")


def test_releasing_a_jog_wins_over_a_renewal_still_in_flight(browser_page):
    """Every jog renewal is held 150 ms on its way to the server (a slow link, inside the
    200 ms deadman): the one in flight when the button is let go reaches the server before
    the stop, so once the stop is answered the arm stays stopped (a stop overtaken by that
    renewal restarted the jog for another deadman)."""
    base, page = browser_page
    in_control(page, base)
    expect(page.locator("#lifecycle")).not_to_have_text("-", timeout=10000)
    if page.locator("#lifecycle").inner_text() != "enabled":
        page.click("#enable")
    expect(page.locator("#lifecycle")).to_have_text("enabled", timeout=10000)
    stops: list[str] = []
    order: list[str] = []  # the wire's order: a stop sent, a renewal answered
    page.on("request", lambda r: order.append("stop sent") if "/motion/stop" in r.url else None)
    page.on("requestfinished",
            lambda request: stops.append(request.url) if "/motion/stop" in request.url else None)
    page.on("requestfinished",
            lambda r: order.append("jog answered") if "/motion/jog" in r.url else None)

    def slow(route):
        time.sleep(0.15)
        route.continue_()

    page.route("**/api/v1/motion/jog", slow)
    try:
        page.locator("#jog-j1-minus").hover()
        page.mouse.down()
        expect(page.locator("#lifecycle")).to_have_text("jogging", timeout=5000)
        page.wait_for_timeout(600)
        page.mouse.up()
        for _ in range(50):  # the stop goes out after the renewal in flight, and is answered
            if stops:
                break
            page.wait_for_timeout(100)
        assert stops, "no stop was sent"
        # no renewal reached the server after the stop went out
        assert "jog answered" not in order[order.index("stop sent"):], order[-6:]
        expect(page.locator("#lifecycle")).to_have_text("enabled", timeout=5000)
        seen = set()
        for _ in range(15):  # 1.5 s: longer than a renewal's delay plus the deadman
            seen.add(page.locator("#lifecycle").inner_text())
            page.wait_for_timeout(100)
        assert seen == {"enabled"}, seen
    finally:
        page.unroute("**/api/v1/motion/jog")


def test_the_3d_view_draws_the_robot_and_the_cell(browser_page):
    base, page = browser_page
    view = httpx.get(f"{base}/api/v1/view", headers={"Authorization": f"Bearer {ADMIN}"},
                     timeout=10).json()
    context = page.context.browser.new_context(viewport={"width": 900, "height": 700})
    scene = context.new_page()
    scene.goto(f"{base}{view['url']}?token={ADMIN}")  # behind the same token
    expect(scene.locator("canvas").first).to_be_visible(timeout=20000)
    scene.wait_for_timeout(4000)  # the scene arrives over viser's websocket; WebGL in software
    shot = ARTIFACTS / "8-3d-view.png"
    scene.screenshot(path=shot)
    context.close()
    with Image.open(shot) as image:
        colours = image.convert("RGB").resize((225, 175)).getcolors(maxcolors=1 << 16)
    assert colours is not None and len(colours) > 200, "the 3D view is blank"


@pytest.fixture
def api(browser_page):
    """The REST API as the admin, beside the page."""
    with httpx.Client(base_url=f"{browser_page[0]}/api/v1", timeout=10,
                      headers={"Authorization": f"Bearer {ADMIN}"}) as client:
        yield client


def homed(api: httpx.Client) -> None:
    """The arm homed (over REST, if the page has not homed it already)."""
    if all(api.get("/twin/state").json()["homed"]):
        return
    lease = {"X-Lease": api.post("/lease").json()["id"]}
    api.post("/motion/enable", headers=lease)
    assert api.post("/motion/home", headers=lease).json()["result"] == "homing"
    wait_for(api, "/twin/state", lambda s: all(s["homed"]) and s["lifecycle"] == "enabled"
             and s["motion"] is not None and s["motion"]["outcome"] == "succeeded", 40.0)
    api.delete(f"/lease/{lease['X-Lease']}")


def let_go(page, api: httpx.Client) -> None:
    """The fixture's page lets go of control (it leaves; its lease is released)."""
    lease = page.locator("#lease").get_attribute("data-lease") if page.url.startswith(
        "http") else None
    page.goto("about:blank")
    if lease:
        api.delete(f"/lease/{lease}")


def enabled_in_control(page, api: httpx.Client, base: str) -> None:
    """The page opened afresh (the fixture's page let go first), in control, drives on."""
    let_go(page, api)
    in_control(page, base)
    if page.locator("#lifecycle").inner_text() == "connected":
        page.click("#enable")
    expect(page.locator("#lifecycle")).to_have_text("enabled", timeout=10000)


def load_replay(page) -> None:
    """Press Replay and wait for the player to hold the record (or say why it does not)."""
    page.evaluate("document.getElementById('message').textContent = ''")
    page.click("#replay-load")
    # (a minute of the record is ~600 rows fetched in pages while the cell's emulator and a
    # browser share two cores: 10 s ran out once in a CI run that passed everything else)
    page.wait_for_function("() => document.getElementById('replay').dataset.state === "
                           "'paused' || document.getElementById('message').textContent !== ''",
                           timeout=30000)
    assert page.locator("#replay").get_attribute("data-state") == "paused", \
        page.locator("#message").inner_text()


def gated(page, control: str) -> str:
    """A control's tooltip once it is disabled (the reason it says), failing if enabled."""
    expect(page.locator(control)).to_be_disabled(timeout=5000)
    return page.locator(control).get_attribute("title") or ""


def test_the_state_banner_and_the_controls_follow_the_state(browser_page, api):
    """One banner says what the twin does and what to do next, in words and colour; each
    button is enabled only when its action is allowed and says why not on hover; the page's
    WebSocket carries no token in its URL."""
    base, page = browser_page
    sockets: list[str] = []
    page.on("websocket", lambda ws: sockets.append(ws.url))
    let_go(page, api)
    homed(api)
    # drives off to begin with (an e-stop, acknowledged and reset, over REST)
    api.post("/motion/estop")
    api.post("/faults/ack")
    lease = api.post("/lease").json()["id"]
    assert api.post("/motion/reset", headers={"X-Lease": lease}).json()["result"] == "connected"
    api.delete(f"/lease/{lease}")
    page.goto(f"{base}/?token={ADMIN}")
    expect(page.locator("#app")).to_be_visible()
    view_off(page)
    banner = page.locator("#state-banner")
    expect(banner).to_contain_text("Take control to command the arm", timeout=15000)
    assert banner.get_attribute("data-level") == "normal"  # grey: nothing is wrong
    for control in ("#enable", "#reset", "#cell-start", "#jog-j1-plus", "#cell-resume",
                    "#mode-auto"):
        assert "take control first" in gated(page, control), control
    assert "nothing is moving" in gated(page, "#stop")
    assert "plan a move first" in gated(page, "#execute")
    assert "no alarm to acknowledge" in gated(page, "#ack-all")
    page.screenshot(path=ARTIFACTS / "state-1-no-control.png")

    page.click("#take")
    expect(banner).to_contain_text("Press Enable", timeout=5000)
    assert "you have control" in gated(page, "#take")
    assert "press Enable first" in gated(page, "#jog-j1-plus")
    assert "nothing to reset" in gated(page, "#reset")
    expect(page.locator("#enable")).to_be_enabled()
    # the mode selector: the cell starts in auto, the arm is jogged and planned in manual
    assert "the mode is manual" in gated(page, "#mode-manual")
    assert "manual mode: switch to Auto first" in gated(page, "#cell-start")
    page.click("#mode-auto")
    expect(page.locator("#cell-start")).to_be_enabled(timeout=5000)
    expect(banner).to_contain_text("Start the cell (auto mode)")
    assert "auto mode: switch to Manual first" in gated(page, "#jog-j1-plus")
    page.click("#mode-manual")
    expect(banner).to_contain_text("(manual mode)", timeout=5000)
    page.click("#enable")
    expect(banner).to_have_attribute("data-level", "normal", timeout=5000)
    expect(banner).to_contain_text("READY", timeout=5000)
    assert "the drives are on" in gated(page, "#enable")
    expect(page.locator("#jog-j1-plus")).to_be_enabled()
    page.screenshot(path=ARTIFACTS / "state-2-ready.png")
    # measured moving with nothing commanded (a brake's last millimetres, an arm pushed):
    # the banner and Stop follow the measurement (the page's own modules, on a state frame
    # as the server sends it with `moving` set; nothing else runs in between)
    judged = page.evaluate("""async () => {
      const { live } = await import("./live.js");
      const { banner } = await import("./banner.js");
      const { reasons } = await import("./controls.js");
      const real = live.state;
      live.state = { ...real, moving: true };
      const moving = [banner().title, reasons().stop];
      live.state = { ...real, moving: false };
      const still = [banner().title, reasons().stop];
      live.state = real;
      return [moving, still]; }""")
    assert judged == [["MOVING", ""], ["READY", "nothing is moving"]], judged

    # a plan from here may run once; after it ran, the arm is elsewhere: plan again
    page.fill("#goal-z", "0.25")
    page.click("#plan")
    expect(page.locator("#execute")).to_be_enabled(timeout=5000)
    page.click("#execute")
    assert "plan a move first" in gated(page, "#execute")
    expect(banner).to_have_attribute("data-level", "running", timeout=5000)
    expect(banner).to_contain_text("MOVING", timeout=5000)
    expect(page.locator("#stop")).to_be_enabled()
    page.screenshot(path=ARTIFACTS / "state-3-moving.png")
    expect(banner).to_contain_text("READY", timeout=15000)

    page.click("#estop")
    expect(banner).to_have_attribute("data-level", "alarm", timeout=5000)
    expect(banner).to_contain_text("EMERGENCY STOP")
    expect(banner).to_contain_text("acknowledge the alarms, then press Reset",
                                   ignore_case=True)
    assert "acknowledge the alarms first" in gated(page, "#reset")
    assert "acknowledge the alarms and press Reset first" in gated(page, "#cell-start")
    expect(page.locator("#alarm-banner")).to_be_visible()
    expect(page.locator("#estop")).to_be_enabled()  # never gated
    page.screenshot(path=ARTIFACTS / "state-4-estop.png")
    page.click("#ack-all")
    expect(banner).to_contain_text("Press Reset", timeout=5000)
    expect(page.locator("#alarm-banner")).to_be_hidden()
    page.click("#reset")
    expect(banner).to_contain_text("DRIVES OFF", timeout=10000)
    # connected -> enabled -> moving -> enabled -> estop -> connected: one line in the log
    expect(page.locator("#events li").first).to_contain_text("changes)", timeout=5000)
    assert sockets and all("token" not in url for url in sockets), sockets


def test_an_alarm_is_acknowledged_while_state_frames_stream(browser_page):
    """The alarm list is the faults topic's, kept in place: the acknowledge button stays put
    (the same element, the same place) while state frames arrive at 10 Hz; acknowledging
    says by whom and when; Acknowledge all takes every alarm not acknowledged yet."""
    base, page = browser_page
    frames: list[float] = []  # state frames the page receives

    def count(ws) -> None:
        ws.on("framereceived", lambda payload: frames.append(time.monotonic())
              if '"topic":"state"' in str(payload) else None)

    page.on("websocket", count)
    in_control(page, base)
    page.click("#estop")
    row = page.locator('#faults tr[data-code="ESTOP"]')
    expect(row).to_be_visible(timeout=5000)
    button = row.locator("button")
    button.evaluate("b => { b.dataset.marked = 'yes'; }")
    boxes, streamed = set(), len(frames)
    for _ in range(10):  # a second of state frames
        box = button.bounding_box()
        boxes.add((round(box["x"]), round(box["y"])))
        page.wait_for_timeout(100)
    assert len(frames) - streamed >= 5, "no state frames streamed meanwhile"
    assert len(boxes) == 1, boxes
    assert button.get_attribute("data-marked") == "yes"  # not rebuilt
    expect(page.locator("#alarm-banner")).to_contain_text("ESTOP")
    page.screenshot(path=ARTIFACTS / "alarm-1-raised.png")
    button.click()
    expect(row.locator(".ack")).to_contain_text("admin", timeout=5000)
    assert re.search(r"admin \d{1,2}:\d{2}:\d{2}", row.locator(".ack").inner_text())
    expect(button).to_be_hidden()
    expect(page.locator("#alarm-banner")).to_be_hidden()
    page.click("#reset")
    expect(page.locator("#faults-none")).to_be_visible(timeout=10000)

    page.click("#estop")  # again, now acknowledged with Acknowledge all
    expect(page.locator("#alarm-banner")).to_be_visible(timeout=5000)
    page.click("#ack-all")
    expect(page.locator('#faults tr[data-code="ESTOP"] .ack')).to_contain_text("admin",
                                                                               timeout=5000)
    page.screenshot(path=ARTIFACTS / "alarm-2-acknowledged.png")
    page.click("#reset")
    expect(page.locator("#faults-none")).to_be_visible(timeout=10000)
    page.remove_listener("websocket", count)


def test_the_layout_fits_1366_and_1920_and_the_event_log_is_bounded(browser_page, api):
    """No sideways scrolling at 1366x768 and 1920x1080, with 250 events in the log: the log
    keeps its newest 200 in a box of its own, filters by kind, and folds a run of
    lifecycle changes into one line."""
    base, page = browser_page
    let_go(page, api)
    for size in ((1366, 768), (1920, 1080)):
        context = page.context.browser.new_context(viewport=dict(zip(("width", "height"),
                                                                     size, strict=True)))
        view = context.new_page()
        view.goto(f"{base}/?token={ADMIN}")
        expect(view.locator("#lifecycle")).not_to_have_text("-", timeout=15000)
        view_off(view)
        if size[0] == 1366:  # lease taken and released: two events each, 250 in all
            for _ in range(125):
                lease = api.post("/lease").json()["id"]
                api.delete(f"/lease/{lease}")
            expect(view.locator("#events li")).to_have_count(200, timeout=10000)
            api.post("/motion/estop")  # and an alarm in the list (its row is the widest)
            expect(view.locator('#faults tr[data-code="ESTOP"]')).to_be_visible(timeout=5000)
            table = view.evaluate("[document.getElementById('faults').scrollWidth, document"
                                  ".getElementById('faults').parentElement.clientWidth]")
            assert table[0] <= table[1], table  # the Ack button in view, no scrolling
        else:
            expect(view.locator("#events li")).not_to_have_count(0, timeout=10000)
        view.wait_for_timeout(500)
        width = view.evaluate("[document.documentElement.scrollWidth, "
                              "document.documentElement.clientWidth]")
        assert width[0] <= width[1], (size, width)
        log = view.evaluate("(() => { const e = document.getElementById('events'); "
                            "const rem = parseFloat(getComputedStyle(document.documentElement)"
                            ".fontSize); return [e.clientHeight, e.scrollHeight, 14 * rem]; })()")
        assert log[0] <= log[2] + 1, log  # its own box (14rem), scrolled inside
        view.screenshot(path=ARTIFACTS / f"layout-{size[0]}x{size[1]}.png")
        if size[0] == 1366:
            assert log[1] > log[0], log
            view.select_option("#events-filter", "lifecycle")
            kinds = view.evaluate("[...document.querySelectorAll('#events li')]"
                                  ".filter(li => !li.hidden).map(li => li.dataset.kind)")
            assert set(kinds) <= {"lifecycle"}, kinds
            view.select_option("#events-filter", "lease")
            shown = view.locator("#events li:visible")
            assert shown.count() > 100 and all("lease" in t for t in shown.all_inner_texts())
            api.post("/faults/ack")
            lease = api.post("/lease").json()["id"]
            assert api.post("/motion/reset", headers={"X-Lease": lease}).status_code == 200
            api.delete(f"/lease/{lease}")
        context.close()


AXE = Path(__file__).resolve().parents[1] / "web" / "node_modules" / "axe-core" / "axe.min.js"


def test_the_page_has_no_critical_accessibility_violations(browser_page, api):
    """axe-core (npm; the test injects it into a context that lets it past the page's
    script policy; the page never loads it) finds no critical or serious violation on the
    page in control, nor with an alarm up."""
    base, page = browser_page
    let_go(page, api)
    context = page.context.browser.new_context(viewport={"width": 1366, "height": 768},
                                               bypass_csp=True)
    checked = context.new_page()
    try:
        in_control(checked, base)
        expect(checked.locator("#offline")).to_be_hidden(timeout=10000)
        found = {}
        for stage in ("in control", "alarm"):
            if stage == "alarm":
                checked.click("#estop")
                expect(checked.locator("#alarm-banner")).to_be_visible(timeout=5000)
            checked.add_script_tag(path=str(AXE))
            result = checked.evaluate("axe.run(document, {resultTypes: ['violations']})")
            found[stage] = [(v["id"], v["impact"], len(v["nodes"]),
                             [n["target"] for n in v["nodes"][:3]])
                            for v in result["violations"]]
            bad = [v for v in found[stage] if v[1] in ("critical", "serious")]
            assert not bad, (stage, bad)
        print("axe-core, minor and moderate:", found)
        checked.click("#ack-all")
        checked.click("#reset")
        expect(checked.locator("#faults-none")).to_be_visible(timeout=10000)
    finally:
        context.close()


def test_a_pose_taught_from_the_page_is_planned_to(browser_page, api):
    """Teach a pose where the arm holds, jog away, plan to it by name and execute: the arm
    comes back to the taught joints (the drives' deadband: 1 count, 0.4 mrad)."""
    base, page = browser_page
    enabled_in_control(page, api, base)
    page.fill("#pose-name", "dash-taught")
    page.click("#teach")
    expect(page.locator("#message")).to_have_text("teach pose: done", timeout=5000)
    expect(page.locator("#pose-list")).to_contain_text("dash-taught (taught by admin)")
    taught = next(p for p in api.get("/poses").json() if p["name"] == "dash-taught")
    page.locator("#jog-j1-plus").hover()
    page.mouse.down()
    page.wait_for_timeout(700)
    page.mouse.up()
    expect(page.locator("#lifecycle")).to_have_text("enabled", timeout=5000)
    moved = float(page.locator("#q0").inner_text())
    assert abs(moved - taught["joints"][0]) > 0.05  # it went away
    page.select_option("#plan-kind", "joint")
    page.select_option("#start-kind", "current")
    page.select_option("#goal-kind", "pose")
    page.fill("#goal-pose", "dash-taught")
    page.click("#plan")
    expect(page.locator("#execute")).to_be_enabled(timeout=5000)
    page.click("#execute")
    expect(page.locator("#motion")).to_contain_text("succeeded", timeout=15000)
    # the goal tolerance is 2 mrad a joint; the hold then settles within the deadband (a
    # loaded machine's first half second after the goal may not be enough: up to 3 s)
    deadline = time.monotonic() + 3
    while (error := max(abs(a - b) for a, b in zip(api.get("/twin/state").json()["q"],
                                                   taught["joints"], strict=True))) >= 2e-3:
        assert time.monotonic() < deadline, error
        time.sleep(0.1)
    assert api.delete("/poses/dash-taught").status_code == 204


def test_a_recorded_minute_is_replayed_on_one_timeline(browser_page, api):
    """The last minute of the record played back: the plots (recorded joints and commands,
    a cursor), the event log (the record's events up to the replayed time) and the 3D view's
    replay arm move together when scrubbed and when played at a speed; the state banner
    stays live; Live brings the page back. The record's telemetry is on the wall clock, as
    its events are."""
    base, page = browser_page
    homed(api)  # (the banner it shows then is READY)
    enabled_in_control(page, api, base)
    expect(page.locator("#jog-j1-plus")).to_be_enabled(timeout=5000)  # (gated until then)
    page.locator("#jog-j1-plus").hover()
    jogged = time.time()
    page.mouse.down()  # a move to find in the record
    expect(page.locator("#lifecycle")).to_have_text("jogging", timeout=5000)
    page.wait_for_timeout(800)
    page.mouse.up()
    expect(page.locator("#lifecycle")).to_have_text("enabled", timeout=5000)
    page.wait_for_timeout(1500)  # recorded: 10 Hz, committed in batches
    now = time.time()
    recorded = api.get("/events", params={"table": "telemetry", "since": now - 60,
                                          "limit": 1000}).json()
    assert abs(recorded[-1]["t"] - now) < 3, recorded[-1:]  # on the wall clock, recent
    span = recorded[-1]["t"] - recorded[0]["t"]
    assert len(recorded) >= 8 * span, (len(recorded), span)  # 10 Hz, no gap
    q0 = [row["data"]["q"][0] for row in recorded]
    moving = [i for i in range(1, len(q0)) if q0[i] - q0[i - 1] > 0.01
              and recorded[i]["t"] >= jogged]
    assert moving, "the jog is not in the record"
    middle = recorded[moving[len(moving) // 2]]  # a sample in the middle of the jog

    page.select_option("#replay-span", "1")
    player, slider = page.locator("#replay"), page.locator("#replay-time")
    load_replay(page)
    assert int(player.get_attribute("data-samples")) >= len(recorded) - 30
    expect(page.locator("body")).to_have_class(re.compile("replaying"))
    expect(page.locator("#plot-q")).to_have_attribute("data-mode", "replay")
    t0 = float(slider.get_attribute("data-at"))  # the replay starts at its first sample
    assert now - 62 < t0 < middle["t"]

    slider.fill(f"{middle['t'] - t0:.1f}")  # scrubbed to the middle of the jog
    page.wait_for_function(f"() => Math.abs(Number(document.getElementById('replay-time')"
                           f".dataset.at) - {middle['t']}) < 0.06", timeout=5000)
    at = float(slider.get_attribute("data-at"))
    shown_q = json.loads(slider.get_attribute("data-q"))
    sample = max((row for row in recorded if row["t"] <= at), key=lambda row: row["t"])
    assert shown_q == pytest.approx(sample["data"]["q"], abs=1e-12)
    assert float(page.locator("#plot-q").get_attribute("data-cursor")) == pytest.approx(
        at - t0, abs=2e-3)
    upto = api.get("/events", params={"since": t0, "until": at, "limit": 1000}).json()
    replayed = page.locator("#events-replay")
    assert replayed.get_attribute("hidden") is None  # (shown, if empty)
    expect(page.locator("#events")).to_be_hidden()
    assert int(replayed.get_attribute("data-shown")) == len(upto)
    expect(replayed.locator("li", has_text="jogging")).not_to_have_count(0)
    deadline = time.monotonic() + 5
    while (view := api.get("/view/replay").json())["time"] != sample["t"]:
        assert time.monotonic() < deadline, view
        time.sleep(0.1)
    assert view["joints"] == pytest.approx(sample["data"]["q"], abs=1e-12)
    # the banner is the twin's now, not the replay's
    expect(page.locator("#state-banner")).to_contain_text("READY")
    page.screenshot(path=ARTIFACTS / "replay-scrubbed.png")

    slider.fill("0")  # from the start: the jog was just before the end
    page.select_option("#replay-speed", "5")
    page.click("#replay-play")
    expect(player).to_have_attribute("data-state", "playing")
    # the replayed time and the page's clock at the same step, twice, a second apart: five
    # times as much record as page time passed (judged step by step: a page held up by
    # rendering steps late, and further)
    clocks = ("() => { const s = document.getElementById('replay-time'); "
              "return [Number(s.dataset.at), Number(s.dataset.wall)]; }")
    at1, then = page.evaluate(clocks)
    page.wait_for_timeout(1000)
    at2, now = page.evaluate(clocks)
    assert player.get_attribute("data-state") == "playing"  # (not at the record's end yet)
    assert now - then > 0.5, (then, now)
    assert abs((at2 - at1) - 5 * (now - then)) < 0.1, (at2 - at1, now - then)
    page.click("#replay-play")
    expect(player).to_have_attribute("data-state", "paused")
    paused_at = slider.get_attribute("data-at")
    page.wait_for_timeout(400)
    assert slider.get_attribute("data-at") == paused_at  # paused holds still

    page.click("#replay-live")
    expect(player).to_have_attribute("data-state", "live")
    expect(page.locator("body")).not_to_have_class(re.compile("replaying"))
    expect(page.locator("#events")).to_be_visible()
    expect(replayed).to_be_hidden()
    expect(page.locator("#plot-q")).not_to_have_attribute("data-mode", "replay")
    deadline = time.monotonic() + 5
    while api.get("/view/replay").json()["joints"] is not None:
        assert time.monotonic() < deadline, "the replay arm stays after Live"
        time.sleep(0.1)

    # a range that ends at a given time (the page's local time): its last sample is before
    end = (recorded[0]["t"] + recorded[-1]["t"]) / 2  # inside what was recorded
    page.fill("#replay-end", time.strftime("%H:%M:%S", time.localtime(end)))
    load_replay(page)
    first = float(slider.get_attribute("data-at"))
    assert end - 62 < first and first + float(slider.get_attribute("max")) <= end + 0.2
    page.click("#replay-live")
    expect(player).to_have_attribute("data-state", "live")


@pytest.mark.background  # (a run at SCHED_IDLE waits while the machine is busy)
def test_a_scenario_is_run_from_the_page_compared_and_its_settings_applied(browser_page, api,
                                                                         tmp_path):
    """The Scenarios panel: the file's text edited (a slower speed), run on the server's
    worker with its progress in the runs' table, its report opened (figures, the cycle's
    phases, pieces over time) and downloaded as a page, and its settings applied to the
    stopped live cell, which then reports them. (Last: the live cell keeps them.)"""
    base, page = browser_page
    let_go(page, api)
    in_control(page, base)
    expect(page.locator("#scenario-file")).to_have_value("one.toml", timeout=10000)
    expect(page.locator("#cell-settings")).to_contain_text("speed 0.6,")
    expect(page.locator("#scenario-apply")).to_be_hidden()  # (no report open yet)
    page.click("#scenario-edit")
    text = page.locator("#scenario-text")
    expect(text).to_be_visible()
    assert text.input_value() == ONE_PIECE
    text.fill(ONE_PIECE.replace("speed = 0.8", "speed = 0.7"))
    page.click("#scenario-run")
    expect(page.locator("#message")).to_have_text("run scenario: done", timeout=10000)
    row = page.locator("#scenario-runs tbody tr").first
    expect(row).to_contain_text("one.toml (edited)")
    expect(row).to_contain_text("speed 0.7", timeout=5000)  # against the live cell's 0.6
    expect(row).to_have_attribute("data-state", "running", timeout=30000)
    expect(row).to_have_attribute("data-state", "done", timeout=180000)
    run_id = int(row.get_attribute("data-run"))
    summary = api.get(f"/scenarios/runs/{run_id}").json()["summary"]
    expect(row).to_contain_text(f"{summary['picks_per_minute']:.2f}")
    page.click(f"#scenario-open-{run_id}")
    expect(page.locator("#scenario-report-title")).to_have_text(
        f"Run {run_id}, one.toml: done", timeout=10000)
    report = api.get(f"/scenarios/runs/{run_id}/report").json()
    expect(page.locator("#scenario-phases .phase")).to_have_count(len(report["phases"]))
    expect(page.locator("#scenario-plot canvas")).to_be_visible()
    expect(page.locator("#scenario-figures")).to_contain_text(
        f"{report['picks_per_minute']:.2f}")
    page.locator("#scenarios-panel").screenshot(path=ARTIFACTS / "scenario-report.png")
    with page.expect_download() as downloading:
        page.click("#scenario-download")
    saved = tmp_path / "report.html"
    downloading.value.save_as(saved)
    assert saved.read_text().count("<svg") == 2
    apply = page.locator("#scenario-apply")
    expect(apply).to_be_enabled(timeout=5000)
    apply.click()
    expect(page.locator("#message")).to_have_text("apply the run's settings: done",
                                                  timeout=10000)
    expect(page.locator("#cell-settings")).to_contain_text("speed 0.7,")
    assert api.get("/cell/settings").json()["speed"] == 0.7
    events = api.get("/events", params={"limit": 20}).json()
    assert any(e["source"] == "admin" and f"scenario run {run_id} applied" in e["message"]
               for e in events)


def test_the_health_panel_shows_the_assets_and_records_a_maintenance(browser_page, api):
    """The Health panel: a row per asset as GET /health/assets has it (the cup's limits,
    its samples since its maintenance), and "Maintenance done" said by the page's operator:
    recorded as who and when, the row saying it."""
    base, page = browser_page
    let_go(page, api)
    in_control(page, base)
    cup = page.locator("#health-cup")
    expect(cup).to_be_visible(timeout=10000)
    expect(page.locator("#health-link")).to_be_visible()
    expect(page.locator("#health-vacuum_gauge")).to_contain_text("limit 2")
    expect(page.locator("#health-vacuum_pump")).to_contain_text("limit 5000")
    expect(page.locator("#health-link")).to_contain_text("limit 60")
    expect(page.locator("#health-input_belt")).to_contain_text("limit 2000")
    for maintained in ("cup", "vacuum_gauge", "vacuum_pump", "input_belt", "link"):
        expect(page.locator(f"#health-maintenance-{maintained}")).to_be_visible()
    expect(page.locator("#health-maintenance-j1")).to_have_count(0)  # (its figures run on)
    health = {a["name"]: a for a in api.get("/health/assets").json()}["cup"]
    expect(cup).to_contain_text(f"{health['count']} picks")
    expect(cup).to_contain_text("limit -50")
    expect(cup).to_contain_text("never recorded" if health["since"] is None else "by")
    page.click("#health-maintenance-cup")
    expect(page.locator("#message")).to_have_text("cup maintenance: done", timeout=10000)
    expect(cup).to_contain_text("by admin", timeout=10000)
    expect(cup).to_contain_text("0 picks")
    after = {a["name"]: a for a in api.get("/health/assets").json()}["cup"]
    assert after["by"] == "admin" and after["count"] == 0 and after["since"] is not None
    events = api.get("/events", params={"limit": 20}).json()
    assert any(e["kind"] == "maintenance" and e["data"] == {"asset": "cup", "by": "admin"}
               for e in events)
    expect(page.locator("#health-plot")).to_have_attribute("data-samples", "0")


CLOCK = re.compile(r"^\d\d:\d\d:\d\d$")  # 24-hour, whatever the browser's locale


def test_the_link_alarms_at_1366_put_the_error_first_and_gate_the_jog(served, browser_page,
                                                                      api):
    """The link lost for 1.5 s (the controller restarts behind it), then corrupted frames:
    LINK_DOWN and CONTROLLER_RESTARTED (errors, stops) and LINK_ERRORS (a warning, raised
    after them). At 1366x768 the banner names an error, not the newer warning; every Ack
    button shows its whole word inside the panel; the alarm list and the event log tell the
    time alike (24-hour, in a 12-hour locale); no number shows as numpy's repr; with every
    alarm acknowledged and nothing pressing, the jog buttons say to reset (the server would
    refuse: "nothing to relieve"). Last in the module: the controller's restart unhomes."""
    base, _ = browser_page
    data = served[2]
    let_go(browser_page[1], api)
    context = browser_page[1].context.browser.new_context(
        viewport={"width": 1366, "height": 768}, locale="en-US")  # a 12-hour locale
    page = context.new_page()
    try:
        page.goto(f"{base}/?token={ADMIN}")
        expect(page.locator("#lifecycle")).not_to_have_text("-", timeout=15000)
        view_off(page)
        page.click("#take")
        expect(page.locator("#lease")).to_have_text("admin", timeout=10000)
        emulator_command(data, cmd="vanish", seconds=1.5)
        expect(page.locator('#faults tr[data-code="LINK_DOWN"]')).to_be_visible(timeout=10000)
        expect(page.locator("#lifecycle")).not_to_have_text("disconnected", timeout=15000)
        emulator_command(data, cmd="faults", corrupt=0.5)
        try:
            expect(page.locator('#faults tr[data-code="LINK_ERRORS"]')).to_be_visible(
                timeout=15000)
        finally:
            emulator_command(data, cmd="faults", corrupt=0.0)
        page.screenshot(path=ARTIFACTS / "link-alarms-1366x768.png")
        shown = page.locator("#alarm-banner").get_attribute("data-code")
        severities = dict(zip(page.locator("#faults tr[data-code]").evaluate_all(
            "rows => rows.map(r => r.dataset.code)"), page.locator("#faults tr[data-code]")
            .evaluate_all("rows => rows.map(r => r.className)"), strict=True))
        assert "severity-error" in severities[shown], (shown, severities)  # not LINK_ERRORS
        assert "np.float64" not in page.locator("#faults").inner_text()  # numbers as numbers
        buttons = page.evaluate(
            "(() => { const panel = document.getElementById('faults').parentElement"
            ".getBoundingClientRect().right; return [...document.querySelectorAll("
            "'#faults button.ack-one')].filter(b => !b.hidden).map(b => [b.innerText, "
            "b.scrollWidth, b.clientWidth, b.getBoundingClientRect().right, panel]); })()")
        assert len(buttons) >= 2, buttons
        for text, scroll, client, right, panel in buttons:  # whole, inside the panel
            assert text == "Ack" and scroll <= client and right <= panel, buttons
        times = page.locator("#faults td.first").all_inner_texts() + [
            t.split(" ")[0] for t in page.locator("#events li").all_inner_texts()[:5]]
        assert times and all(CLOCK.match(t) for t in times), times
        page.click("#ack-all")
        expect(page.locator("#alarm-banner")).to_be_hidden(timeout=5000)
        if page.locator("#lifecycle").inner_text() == "fault":
            assert "nothing to relieve: press Reset" in gated(page, "#jog-j1-plus")
        else:  # (the twin's fault may have ended in a reset of the loop's own)
            pytest.fail(f"no fault to judge: {page.locator('#lifecycle').inner_text()}")
    finally:
        context.close()
        lease = api.post("/lease", params={"takeover": True}).json()["id"]
        api.post("/faults/ack")
        deadline = time.monotonic() + 15  # (a reset waits for fresh feedback, the arm at rest)
        while api.post("/motion/reset", headers={"X-Lease": lease}).status_code != 200:
            assert time.monotonic() < deadline, api.get("/faults").json()
            time.sleep(0.2)
        api.delete(f"/lease/{lease}")
