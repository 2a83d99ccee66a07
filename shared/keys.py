"""The key space: every Zenoh key the system uses is built here and nowhere else.

Layout (see DESIGN.md, "The bus"):

    causalnav/<robot>/<service>/<topic>      data a service publishes
    causalnav/<robot>/alive/<service>        liveliness token of a running service
    causalnav/sim/<topic>                    simulator-only keys (clock, truth, control)
    causalnav/sim/truth/<topic>              ground truth: scorer and viewer only

A robot id or service name is one key segment, so it may not contain '/', wildcards ('*'),
or the characters Zenoh reserves ('$', '#', '?'); a typo there would silently subscribe to
the wrong set of keys, so it is rejected early.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

ROOT = "causalnav"
SIM = "sim"
ALIVE = "alive"

SERVICES = ("sim", "perception", "graph", "retrieval", "planner", "control")

_SEGMENT = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")


class InvalidKey(ValueError):
    """A key segment that is not a plain name."""


def segment(value: str, what: str = "segment") -> str:
    if not isinstance(value, str) or not _SEGMENT.match(value):
        raise InvalidKey(f"invalid {what} {value!r}: use letters, digits, '_', '-', '.'")
    return value


def topic_key(robot: str, service: str, topic: str) -> str:
    """`causalnav/<robot>/<service>/<topic>`; topic may have several '/'-separated parts."""
    parts = [segment(p, "topic part") for p in topic.split("/")]
    return "/".join([ROOT, segment(robot, "robot id"), segment(service, "service"), *parts])


def alive_key(robot: str, service: str) -> str:
    return "/".join([ROOT, segment(robot, "robot id"), ALIVE, segment(service, "service")])


def alive_pattern(robot: str | None = None) -> str:
    """Key expression matching every liveliness token (of one robot, or of all)."""
    return "/".join([ROOT, segment(robot, "robot id") if robot else "*", ALIVE, "*"])


def parse_alive(key: str) -> tuple[str, str]:
    """(robot, service) from a liveliness key."""
    parts = str(key).split("/")
    if len(parts) != 4 or parts[0] != ROOT or parts[2] != ALIVE:
        raise InvalidKey(f"not a liveliness key: {key!r}")
    return parts[1], parts[3]


def sim_key(topic: str) -> str:
    return "/".join([ROOT, SIM, *[segment(p, "topic part") for p in topic.split("/")]])


def health_pattern(robot: str | None = None) -> str:
    """Key expression matching every service's health (of one robot, or of all)."""
    return "/".join([ROOT, segment(robot, "robot id") if robot else "*", "*", "health"])


def everything(robot: str | None = None) -> str:
    return f"{ROOT}/{segment(robot, 'robot id')}/**" if robot else f"{ROOT}/**"


@dataclass(frozen=True)
class KeySpace:
    """All keys of one robot. Services take their keys from here, by name."""

    robot: str = "r1"

    def __post_init__(self) -> None:
        segment(self.robot, "robot id")

    def topic(self, service: str, topic: str) -> str:
        return topic_key(self.robot, service, topic)

    def alive(self, service: str) -> str:
        return alive_key(self.robot, service)

    def health(self, service: str) -> str:
        return self.topic(service, "health")

    @property
    def all_health(self) -> str:
        return f"{ROOT}/{self.robot}/*/health"

    # sensors (published by the simulator or a robot driver)
    @property
    def lidar(self) -> str:
        return self.topic("sensors", "lidar/points")

    @property
    def camera_detections(self) -> str:
        return self.topic("sensors", "camera/detections")

    @property
    def camera_info(self) -> str:
        return self.topic("sensors", "camera/info")

    @property
    def lidar_info(self) -> str:
        return self.topic("sensors", "lidar/info")

    @property
    def camera_image(self) -> str:
        return self.topic("sensors", "camera/image")

    @property
    def map_info(self) -> str:
        """The map frame's origin (`MapInfo`)."""
        return self.topic("map", "info")

    @property
    def gnss(self) -> str:
        return self.topic("sensors", "gnss")

    @property
    def imu(self) -> str:
        return self.topic("sensors", "imu")

    @property
    def wheel_odometry(self) -> str:
        return self.topic("sensors", "odometry")

    # perception
    @property
    def ego_state(self) -> str:
        return self.topic("perception", "ego")

    @property
    def initial_pose(self) -> str:
        """In: relocalise here (a robot placed by hand, or by the simulator's harness)."""
        return self.topic("perception", "initial_pose")

    @property
    def object_observations(self) -> str:
        return self.topic("perception", "objects")

    @property
    def mover_tracks(self) -> str:
        return self.topic("perception", "movers")

    # graph
    @property
    def graph_deltas(self) -> str:
        return self.topic("graph", "deltas")

    @property
    def graph_snapshot(self) -> str:
        """Queryable: answers with the full graph and the sequence number it is at."""
        return self.topic("graph", "snapshot")

    # retrieval
    @property
    def nav_goal(self) -> str:
        return self.topic("retrieval", "goal")

    @property
    def llm_setting(self) -> str:
        return self.topic("retrieval", "llm")

    # planner
    @property
    def global_plan(self) -> str:
        return self.topic("planner", "global_plan")

    @property
    def local_trajectory(self) -> str:
        return self.topic("planner", "local_trajectory")

    @property
    def nav_status(self) -> str:
        return self.topic("planner", "status")

    # control
    @property
    def control_cmd(self) -> str:
        return self.topic("control", "cmd")

    @property
    def control_state(self) -> str:
        return self.topic("control", "state")

    @property
    def emergency_stop(self) -> str:
        """Engage an e-stop here (anyone may stop the robot); a release here is refused."""
        return self.topic("control", "estop")

    @property
    def estop_release(self) -> str:
        """The operator's: an `EmergencyStop(engaged=False)` here releases the robot (in the
        secure mode only the operator's certificate may put under `operator/`)."""
        return self.topic("operator", "estop")

    # simulator-only
    @property
    def sim_clock(self) -> str:
        return sim_key("clock")

    def sim_truth(self, topic: str) -> str:
        return sim_key(f"truth/{topic}")

    @property
    def sim_episode_goal(self) -> str:
        """In (a benchmark harness): an episode's goal was posted; its clock starts (`EpisodeGoal`)."""
        return sim_key("episode/goal")
