"""The dashboard in a real browser: headless Chromium (Debian's chromium and chromium-driver) against a real swarm.

`brnes watch --web` follows a swarm with a spy in it from the start and a rogue started mid-run;
the page must draw the bodies where the tick it shows has them, one curve point per finished
episode, the rogue as an adversary with its join marker within 5 s, the spy's success rate, no
console error, and go on working after the swarm ends. Set BRNES_DASHBOARD_SCREENSHOT=path to
keep the screenshot of the live page (docs/dashboard.png is made so).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import time
import urllib.request
from pathlib import Path
from typing import Any

import pytest
from swarmkit import Swarm, episode_rows, guest

EPISODES = 60
AGENTS = 5
ROGUE = AGENTS  # the first guest slot
SPY = AGENTS + 1
ROGUE_WITHIN_S = 5.0  # the bound: a rogue shows up on the page this soon after it joins the swarm


def chromium() -> Any:
    """A headless Chromium through Selenium, or a skip saying what is missing."""
    browser, driver = shutil.which("chromium"), shutil.which("chromedriver")
    if browser is None or driver is None:
        pytest.skip("needs Debian's chromium and chromium-driver (apt-get install chromium chromium-driver)")
    webdriver = pytest.importorskip("selenium.webdriver", reason="needs selenium (the test extra)")
    options = webdriver.ChromeOptions()
    options.binary_location = browser
    for arg in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--window-size=1400,1900",
    ):
        options.add_argument(arg)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(service=webdriver.ChromeService(executable_path=driver), options=options)


def page_state(url: str) -> dict[str, Any]:
    with urllib.request.urlopen(url + "api/state", timeout=5) as r:
        return json.loads(r.read())


def drawn_bodies(driver: Any) -> tuple[tuple[str, str], dict[int, tuple[int, int, str]]]:
    """The tick the page's grid shows and each body drawn there: id -> (x, y, adversary)."""
    script = """
      const g = document.getElementById('grid');
      return [g.dataset.episode, g.dataset.step,
              [...g.querySelectorAll('.body')].map(b => [b.dataset.agent, b.dataset.x, b.dataset.y, b.dataset.adversary])];
    """
    episode, step, bodies = driver.execute_script(script)
    return (episode, step), {int(a): (int(x), int(y), adv) for a, x, y, adv in bodies}


def truth(state: dict[str, Any]) -> tuple[tuple[str, str], dict[int, tuple[int, int, str]]]:
    tick = state["grid"]["tick"]
    bodies = {b["id"]: (b["x"], b["y"], "true" if b["adversary"] else "false") for b in tick["bodies"]}
    return (str(tick["episode"]), str(tick["step"])), bodies


def assert_bodies_match_their_tick(driver: Any, url: str, tries: int = 400) -> None:
    """The bodies drawn are those of the tick the page says it shows, as the server had them at that tick.

    The page polls the server's state, so while the swarm runs it is always a tick or a few behind: the
    server's states are kept as they go by, and the page's tick is compared with the server's state of that
    same tick once one was seen (asking for both at the same instant matched only while the swarm was slow).
    """
    states: dict[tuple[str, str], dict[int, tuple[int, int, str]]] = {}
    seen = []
    for _ in range(tries):
        want_tick, want = truth(page_state(url))
        states[want_tick] = want
        got_tick, got = drawn_bodies(driver)
        if got_tick in states:
            assert got == states[got_tick], (got_tick, got, states[got_tick])
            return
        seen.append((got_tick, want_tick))
        time.sleep(0.02)
    raise AssertionError(f"the page never showed a tick the server was seen at: {seen[-5:]}")


def wait_for(driver: Any, script: str, timeout: float, what: str) -> Any:
    deadline = time.monotonic() + timeout
    while True:
        value = driver.execute_script(script)
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: not on the page after {timeout} s")
        time.sleep(0.05)


def dashboard_url(log: Path, proc: subprocess.Popen[bytes], timeout: float = 60) -> str:
    deadline = time.monotonic() + timeout
    while True:
        m = re.search(r"dashboard: (http://\S+/)", log.read_text(errors="replace"))
        if m:
            return m.group(1)
        assert proc.poll() is None and time.monotonic() < deadline, log.read_text(errors="replace")
        time.sleep(0.1)


@pytest.mark.slow
def test_the_dashboard_follows_a_real_swarm_in_chromium(tmp_path):
    driver = chromium()
    sw = Swarm(tmp_path, ["--scale", "small", "--episodes", str(EPISODES), "--seed", "2"])
    try:
        watch = guest(sw, "watch", "watch", "--web", "--port", "0")
        url = dashboard_url(sw.logs / "watch.log", watch)
        guest(sw, "spy", "spy", "--target", "0", "--id", str(SPY), "--out", str(tmp_path / "spy"))
        sw.wait_event(60, event="guest", kind="spy")
        for k in range(AGENTS):
            sw.agent(k)
        driver.get(url)
        wait_for(driver, "return Number(document.body.dataset.updates) > 0", 30, "a first update")
        sw.wait_episodes(2, timeout=120)
        assert_bodies_match_their_tick(driver, url)

        # A rogue started mid-run: an adversary on the page, with its join marker, within 5 s of its joining. (Counted
        # from the environment's grant of its slot: before that the swarm has no rogue to show; the process's own
        # start-up, imports and kernels, takes 1 s here idle and over 3 s on a loaded machine.)
        sw.wait_episodes(5, timeout=120)
        started = time.time()
        guest(sw, "rogue", "rogue", "--strategy", "liar", "--id", str(ROGUE))
        wait_for(
            driver,
            f"""return document.querySelector('#agents tr[data-agent="{ROGUE}"][data-adversary="true"]')
                    && document.querySelector('#chart-sg .mark.join[data-agent="{ROGUE}"]')""",
            60,
            "the rogue as an adversary with its join marker",
        )
        shown = time.time()
        joined = float(sw.wait_event(10, event="guest-id", agent=ROGUE)["time"])  # type: ignore[arg-type]
        print(f"rogue on the page {shown - joined:.2f} s after it joined, {shown - started:.2f} s after its start")
        wait_for(
            driver,
            f'return document.querySelector(\'#grid .body[data-agent="{ROGUE}"][data-adversary="true"]\')',
            60,
            "the rogue's body on the grid",
        )
        assert_bodies_match_their_tick(driver, url)
        wait_for(driver, "return document.querySelectorAll('#chart-spy .pt.spy').length > 0", 60, "the spy's rate")
        if os.environ.get("BRNES_DASHBOARD_SCREENSHOT"):
            wait_for(driver, "return document.querySelectorAll('#advice .edge').length > 0", 30, "the advice graph")
            driver.save_screenshot(os.environ["BRNES_DASHBOARD_SCREENSHOT"])

        assert sw.wait(timeout=300) == 0
        # After the swarm: the page still works, and shows the run as it ended.
        wait_for(driver, "return document.body.dataset.status === 'complete'", 30, "the status complete")
        episodes = {int(r["episode"]) for r in episode_rows(sw.out)}
        assert len(episodes) == EPISODES
        points = driver.execute_script(
            "return ['honest', 'adversary'].map(s => document.querySelectorAll('#chart-sg .pt.' + s).length)"
        )
        rogue_episodes = {int(r["episode"]) for r in episode_rows(sw.out) if r["role"] == "rogue-liar"}
        assert points == [EPISODES, len(rogue_episodes)], points  # one point per finished episode
        assert_bodies_match_their_tick(driver, url)
        driver.refresh()
        wait_for(driver, "return document.body.dataset.status === 'complete'", 30, "the page after a reload")
        driver.find_element("css selector", '#agents tr[data-agent="2"]').click()
        wait_for(driver, "return document.querySelector('#grid .zone[data-agent=\"2\"]')", 5, "agent 2's zone")
        errors = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
        assert not errors, errors
        assert watch.poll() is None  # still serving after the run
    finally:
        driver.quit()
        sw.close()
    assert shown - joined < ROGUE_WITHIN_S, (shown - joined, shown - started)
