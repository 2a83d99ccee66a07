"""The live web map in a real browser (Debian's headless chromium, driven by selenium through
Debian's chromedriver; `make test` installs both): the whole stack on the test campus in real
time; the page loads the map and the robot, a goal typed in the box is found and started, the
robot is seen moving on the page, and a screenshot is saved."""

from __future__ import annotations

import asyncio
import shutil
import time
from pathlib import Path

import pytest

from shared.bus import Bus
from shared.config import ZenohSettings
from shared.http_client import get_text
from shared.keys import SERVICES, KeySpace
from shared.launcher import Supervisor, service_specs
from shared.messages import EgoState
from tests.campus import write_campus
from tests.conftest import free_port

CHROMIUM, DRIVER = shutil.which("chromium") or "/usr/bin/chromium", shutil.which("chromedriver") or "/usr/bin/chromedriver"
SCREENSHOTS = Path("var/test-screenshots")


def browser():
    webdriver = pytest.importorskip("selenium.webdriver")
    if not (Path(CHROMIUM).exists() and Path(DRIVER).exists()):
        pytest.skip(f"no {CHROMIUM} or {DRIVER}: `make test` installs Debian's chromium and chromium-driver")
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    # headless, as root, on a machine whose network is closed: no background connections
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--disable-quic",
                 "--no-first-run", "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--window-size=1280,860"):
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(service=Service(executable_path=DRIVER), options=options)


def wait_for(driver, condition, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition(driver)
        if value:
            return value
        time.sleep(0.25)
    raise AssertionError(f"the page never showed {what}: {driver.find_element('id', 'panel').text!r}")


@pytest.mark.timeout(420)
async def test_the_map_shows_the_robot_moving_to_a_goal_typed_in_its_box(tmp_path):
    driver = browser()
    campus = write_campus(tmp_path)
    hub, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    env = {"CAUSALNAV_RETRIEVAL__HTTP_PORT": str(port), "CAUSALNAV_GRAPH__STORE": str(tmp_path / "graph.sqlite"),
           "CAUSALNAV_SIM__PEDESTRIANS": "0", "CAUSALNAV_SIM__VEHICLES": "0", "CAUSALNAV_SIM__QUASI_STATIC": "0",
           **{f"CAUSALNAV_{s.upper()}__MAP": str(campus) for s in ("sim", "graph", "planner", "retrieval")}}
    supervisor = Supervisor(service_specs(list(SERVICES), hub=hub, extra_env=env), grace_s=8.0, out=lambda line: None)
    await supervisor.start()
    try:
        async with Bus(ZenohSettings(mode="client", connect=[hub], listen=[])) as bus:
            await bus.subscribe(KeySpace().ego_state, EgoState).recv(timeout=180)
        for _ in range(120):  # the map loaded (it needs the map frame from the simulator)
            try:
                await asyncio.to_thread(get_text, f"http://127.0.0.1:{port}/v1/map")
                break
            except OSError:
                await asyncio.sleep(1.0)
        url = f"http://127.0.0.1:{port}/"

        def drive_the_page() -> tuple[float, float, str]:
            driver.get(url)
            wait_for(driver, lambda d: d.find_element("id", "connection").text.startswith("live"), 60, "live frames")
            robot = driver.find_element("id", "robot")
            wait_for(driver, lambda d: robot.get_attribute("data-x"), 60, "the robot")
            box = driver.find_element("id", "instruction")
            box.send_keys("the Labs")
            driver.find_element("id", "find").click()
            hits = wait_for(driver, lambda d: d.find_elements("css selector", "#hits li"), 60, "the answer")
            assert "Labs" in hits[0].text, [h.text for h in hits]
            x0, y0 = float(robot.get_attribute("data-x")), float(robot.get_attribute("data-y"))
            driver.find_element("id", "go").click()
            # the goal's lines are redrawn with every frame: read them in one script, not by element
            goal_state = "return document.getElementById('goal-state')?.textContent"
            wait_for(driver, lambda d: d.execute_script(goal_state), 30, "the goal")

            def moved(d) -> float:
                x, y = float(robot.get_attribute("data-x")), float(robot.get_attribute("data-y"))
                return ((x - x0) ** 2 + (y - y0) ** 2) ** 0.5 > 3.0

            wait_for(driver, moved, 120, "the robot moving")
            state = driver.execute_script(goal_state)
            SCREENSHOTS.mkdir(parents=True, exist_ok=True)
            driver.save_screenshot(str(SCREENSHOTS / "web-map.png"))
            driver.save_screenshot(str(tmp_path / "web-map.png"))
            return x0, y0, state

        _, _, state = await asyncio.to_thread(drive_the_page)
        assert state in ("planning", "navigating", "reached")
        assert (tmp_path / "web-map.png").stat().st_size > 20_000
        errors = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
        assert not errors, errors
    finally:
        driver.quit()
        await supervisor.stop()
