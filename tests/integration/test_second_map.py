"""The whole stack on a map that is not Helsinki, given by path once (`causalnav up --map`): a
small town south of the equator and west of Greenwich, every service on it (their health says
which map by its sha256), a goal in words reached; and a service on another map than the
robot's stops the stack with one line naming both."""

from __future__ import annotations

import asyncio
import signal
import subprocess
import sys
import time

import pytest

from shared.bus import Bus
from shared.certs import TOOL, make_certs
from shared.config import ZenohSettings
from shared.http_client import post_goal
from shared.keys import SERVICES, KeySpace
from shared.messages import Health, NavState, NavStatus
from shared.router import wait_for_port
from shared.secure import client_zenoh
from shared.world.identity import identify
from tests.campus import write_campus
from tests.conftest import free_port, spawn
from tests.town import FAR_TOWN, write_town

# a light crowd: the test is about the map reaching every service, not about crowds
LIGHT = {"CAUSALNAV_SIM__PEDESTRIANS": "4", "CAUSALNAV_SIM__VEHICLES": "0", "CAUSALNAV_SIM__QUASI_STATIC": "2",
         "CAUSALNAV_SIM__LOCKSTEP": "true"}


def up(hub: str, *args: str, env: dict[str, str] | None = None) -> subprocess.Popen:
    return spawn([sys.executable, "-m", "shared.cli", "up", "--hub", hub, *args], env=env)


async def until_the_goal_ends(health, statuses, goal_id: str, timeout: float, at_least_s: float = 0.0):
    """Follow the bus until the goal is reached or failed and every service has reported its
    health since (`timeout` at most, `at_least_s` at least): (the goal's last status or None,
    each service's newest health)."""
    outcome, reports = None, {}
    started = time.monotonic()
    while time.monotonic() < started + timeout:
        for got in health.take_all():
            reports[got.message.service] = got.message
        for got in statuses.take_all():
            if got.message.goal_id == goal_id and got.message.state in (NavState.REACHED, NavState.FAILED):
                outcome = got.message
        if outcome is not None and len(reports) == len(SERVICES) and time.monotonic() >= started + at_least_s:
            break
        await asyncio.sleep(0.2)
    return outcome, reports


def ended(process: subprocess.Popen, timeout: float) -> tuple[int, str]:
    """The launcher's exit status and output, SIGINT (Ctrl-C) first if it is still running."""
    try:
        out, _ = process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.send_signal(signal.SIGINT)
        try:
            out, _ = process.communicate(timeout=40)
        except subprocess.TimeoutExpired:
            process.kill()
            out, _ = process.communicate()
    return process.returncode, out


@pytest.mark.timeout(600)
@pytest.mark.parametrize("secure", [False, True], ids=["loopback", "secure"])
async def test_a_goal_on_a_town_in_another_hemisphere_is_reached_with_every_service_on_its_map(tmp_path, secure):
    """Also in the secure mode (`up --secure`): every service a TLS client of the router under
    its own certificate, the router's access control on, and the mission goes as on loopback."""
    town = write_town(tmp_path, FAR_TOWN, "far-town.geojson")
    sha = identify(town).sha256
    port = free_port()
    certs = []
    if secure:
        make_certs(tmp_path / "certs")
        certs = ["--secure", str(tmp_path / "certs")]
    hub = f"{'tls' if secure else 'tcp'}/127.0.0.1:{free_port()}"
    stack = up(hub, "--sim", "--map", str(town), *certs, env={**LIGHT, "CAUSALNAV_RETRIEVAL__HTTP_PORT": str(port)})
    outcome, maps = None, {}
    watcher = client_zenoh(tmp_path / "certs", TOOL, [hub]) if secure else ZenohSettings(mode="client", connect=[hub],
                                                                                            listen=[])
    try:
        assert await asyncio.to_thread(wait_for_port, hub, 30), "the hub did not start"
        async with Bus(watcher) as bus:
            keys = KeySpace()
            health = bus.subscribe(keys.all_health, Health, queue_size=256)
            statuses = bus.subscribe(keys.nav_status, NavStatus, queue_size=256)
            # retried while the graph service fills retrieval's replica
            reply = await post_goal(port, {"instruction": "take me to the library"}, wait_s=180.0)
            assert reply.goal is not None, reply.why
            target = reply.goal["target"]
            assert target["label"] == "Library" and target["lat"] < 0 and target["lon"] < 0  # the far town's
            outcome, reports = await until_the_goal_ends(health, statuses, reply.goal["goal_id"], 240)
            maps = {service: h.extra.get("map_sha256") for service, h in reports.items()}
    finally:
        stack.send_signal(signal.SIGINT)
        code, out = ended(stack, 60)
    assert outcome is not None and outcome.state == NavState.REACHED, (outcome, out[-4000:])
    assert maps == {service: sha for service in SERVICES}, maps
    assert code == 0, out[-4000:]
    # every loader said which map it loaded; nobody loaded Helsinki
    assert "Helsinki" not in out and "helsinki" not in out
    for service in ("sim", "graph", "planner"):
        assert any(line.startswith(service) and f"{town} (sha256 {sha[:12]})" in line for line in out.splitlines()), service


@pytest.mark.timeout(600)
def test_a_planner_on_another_map_than_the_robots_stops_the_stack_with_one_line_naming_both(tmp_path):
    town, campus = write_town(tmp_path, FAR_TOWN, "far-town.geojson"), write_campus(tmp_path)
    # at start: `map` and a section's own map that name two files
    hub = f"tcp/127.0.0.1:{free_port()}"
    stack = up(hub, "--sim", "--only", "planner", "--map", str(town), env={"CAUSALNAV_PLANNER__MAP": str(campus)})
    code, out = ended(stack, 120)
    assert code == 2, out[-3000:]
    [line] = [line for line in out.splitlines() if "stopped: planner cannot run as configured" in line]
    assert str(campus) in line and str(town) in line, line

    # on the bus: the simulator drives on the town, the planner was told the campus
    hub = f"tcp/127.0.0.1:{free_port()}"
    stack = up(hub, "--sim", "--only", "planner",
               env={"CAUSALNAV_SIM__MAP": str(town), "CAUSALNAV_PLANNER__MAP": str(campus)})
    code, out = ended(stack, 180)
    assert code == 2, out[-3000:]
    [line] = [line for line in out.splitlines() if "stopped: planner cannot run as configured" in line]
    assert str(campus) in line and str(town) in line and identify(town).sha256[:12] in line, line
    assert "km of footpaths" not in out  # it stopped before it loaded the campus's footpaths
