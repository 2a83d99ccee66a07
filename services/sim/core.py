"""The simulation step: world, agents, robot and sensors joined, with no bus and no clock.

    sim = Simulation(world, SimulationConfig(), seed=3)
    out = sim.step(cmd_v, cmd_omega)      # advances dt; returns what the sensors saw
    out.messages["lidar"]                 # shared.messages.PointCloud, stamped out.stamp

Each step, in order: the robot moves under the command (unicycle limits), the agents move,
the movers' geometry follows them, contacts are counted as events, and the sensors that are
due this tick measure the new state. Randomness comes from one seed split into independent
streams (agents, each sensor), so a change in the camera model does not reshuffle the crowd.
Ground truth (robot pose, agents) is returned apart from the sensor messages: the shell puts
it only on `causalnav/sim/truth/...`.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Hashable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from services.sim.agents import AgentKind, Crowd, CrowdConfig
from services.sim.recorder import in_robot_frame
from services.sim.robot import RobotState, Unicycle, UnicycleLimits
from services.sim.scene import Scene
from services.sim.scoring import ContactCounter, PathMeter, StaticObstacles, contacts
from services.sim.sensors.camera import Camera, CameraConfig, Detector, DetectorConfig
from services.sim.sensors.inertial import (
    GnssConfig,
    GnssModel,
    ImuConfig,
    ImuModel,
    OdometryConfig,
    OdometryModel,
)
from services.sim.sensors.lidar import Lidar, LidarConfig
from services.sim.sensors.rgb import render_rgb
from shared.messages import (
    Box3D,
    EgoState,
    Image,
    LidarInfo,
    MapInfo,
    MotionState,
    MoverTrack,
    MoverTracks,
    Pose,
    Vec3,
)
from shared.world.labels import CATEGORIES
from shared.world.model import World

# what each agent looks like to the sensors and the detector
MOVER_SHAPES = {
    "person": ("cylinder", (0.3, 1.75)),
    "car": ("box", (4.2, 1.8, 1.5)),
    "parked car": ("box", (4.2, 1.8, 1.5)),
    "shopping cart": ("box", (0.9, 0.6, 1.0)),
    "scooter": ("box", (1.2, 0.4, 1.1)),
}
MOVER_PARAPHRASES = {
    "person": ("person", "pedestrian"),
    "car": ("car", "vehicle"),
    "parked car": ("car", "parked car", "vehicle"),
    "shopping cart": ("shopping cart", "cart", "trolley"),
    "scooter": ("scooter", "e-scooter", "kick scooter"),
}


@dataclass
class SimulationConfig:
    dt: float = 0.1
    camera_every: int = 1  # camera frames every n ticks
    camera_images: bool = False  # also paint an RGB image of each camera frame
    gnss_every: int = 1
    limits: UnicycleLimits = field(default_factory=UnicycleLimits)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    gnss: GnssConfig = field(default_factory=GnssConfig)
    imu: ImuConfig = field(default_factory=ImuConfig)
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    crowd: CrowdConfig = field(default_factory=CrowdConfig)
    contact_separation_ticks: int = 5


@dataclass
class StepOutput:
    tick: int
    stamp: float
    messages: dict[str, Any]  # KeySpace attribute name → message (only the sensors due now)
    truth_robot: EgoState
    agents: tuple  # the crowd as it stood at `stamp` (`agent_rows`); `truth_agents` as tracks
    new_contacts: set
    timings_ms: dict[str, float]
    # what lies behind each camera detection (aligned with messages["camera_detections"]),
    # for scoring perception; never published
    detection_truth: list | None = None

    @functools.cached_property
    def truth_agents(self) -> MoverTracks:
        """Every agent as a track, built only when asked for: a few hundred messages a tick
        were a tenth of the simulator's time, for a topic nobody listened to but a viewer."""
        return agent_tracks(self.agents, self.stamp)


class Simulation:
    def __init__(self, world: World, config: SimulationConfig | None = None, seed: int = 0, start: RobotState | None = None) -> None:
        self.world = world
        self.config = config = config or SimulationConfig()
        self.seed = seed
        agents_seed = self._seed_streams(np.random.SeedSequence(seed))

        self.scene = Scene(world.bounds)
        catalog: dict[int, tuple[str, tuple[str, ...]]] = {}
        static_items = []
        for b in world.buildings:
            self.scene.add_extruded_polygon(b.footprint, b.height_m, ("building", b.id))
            static_items.append((("building", b.id), b.footprint))
        for o in world.objects:
            if o.indoor:
                continue
            # a map object's position is the centre of its base: the box stands on it (placed
            # by its centre it was half underground, and the camera saw half of every object)
            x, y, z = o.position
            iid = self.scene.add_box((x, y, z + o.size[2] / 2), o.size, o.yaw, ("object", o.id))
            category = CATEGORIES.get(o.category)
            catalog[iid] = (o.label, (o.label, *(category.paraphrases if category else ())))
            static_items.append((("object", o.id), o.footprint()))
        self.static = StaticObstacles.from_items(static_items)

        walk = world.walk_network.largest_component()
        road = world.road_network if len(world.road_network) > 1 else None
        self._crowd_args = (walk.graph, road.graph if road is not None else None, _node_xy_of(walk, world.road_network))
        self.crowd = Crowd(*self._crowd_args, config.crowd, np.random.default_rng(agents_seed))
        self._mover_ids: dict[int, int] = {}
        for agent in self.crowd.agents:
            shape, dims = MOVER_SHAPES.get(agent.label, ("cylinder", (agent.radius, agent.height)))
            key = ("agent", agent.id)
            iid = self.scene.add_mover_cylinder(*dims, key) if shape == "cylinder" else self.scene.add_mover_box(dims, key)
            self._mover_ids[agent.id] = iid
            catalog[iid] = (agent.label, MOVER_PARAPHRASES.get(agent.label, (agent.label,)))
        self._update_movers()
        self.scene.commit()

        self.robot_model = Unicycle(config.limits)
        if start is None:
            x, y = walk.node_xy(walk.nearest_node(0.0, 0.0))
            start = RobotState(x, y, 0.0, 0.0, 0.0)
        self.state = start
        self.lidar = Lidar(config.lidar)
        self.camera = Camera(config.camera, config.lidar.T_base_lidar)
        self.detector = Detector(catalog, config.detector, self.camera)
        # the camera casts only what the detector can report (the catalogued objects, and the
        # movers) unless the images themselves are wanted
        self._camera_subjects = None if config.camera_images else [
            iid for iid in catalog if not self.scene.instance(iid).dynamic
        ]
        self.gnss = GnssModel(config.gnss, lambda x, y, z: tuple(float(v) for v in world.frame.to_wgs84(x, y, z)))
        self.imu = ImuModel(config.imu)
        self.odometry = OdometryModel.for_robot(config.odometry, self.rng_nav)
        self.contacts = ContactCounter(config.contact_separation_ticks)
        self.path = PathMeter()
        self.path.add(start.x, start.y)
        self.tick = 0

    def _seed_streams(self, sequence: np.random.SeedSequence) -> np.random.SeedSequence:
        """Independent streams per component; returns the agents' one."""
        agents_seed, lidar_seed, camera_seed, nav_seed = sequence.spawn(4)
        self.rng_lidar = np.random.default_rng(lidar_seed)
        self.rng_camera = np.random.default_rng(camera_seed)
        self.rng_nav = np.random.default_rng(nav_seed)
        return agents_seed

    def reseed(self, episode: int, clear_of: tuple[float, float] | None = None) -> None:
        """A fresh, reproducible start for one episode: the crowd re-spawned and every sensor's
        randomness re-drawn from (seed, episode), whatever ran before. The same agents (kinds,
        shapes, ids) are placed anew, so the scene keeps its movers; with `clear_of` (where the
        robot will start) none within its start clearance (`CrowdConfig.start_clearance_m`)."""
        agents_seed = self._seed_streams(np.random.SeedSequence([self.seed, episode]))
        old = self.crowd.agents
        self.crowd = Crowd(*self._crowd_args, self.config.crowd, np.random.default_rng(agents_seed))
        for before, after in zip(old, self.crowd.agents, strict=True):
            after.label, after.radius, after.height = before.label, before.radius, before.height
        if clear_of is not None:
            # a stream of its own: the rest of the crowd starts where it would have
            self.crowd.clear_around(*clear_of, np.random.default_rng(np.random.SeedSequence([self.seed, episode, 1])))
        self._update_movers()

    @property
    def stamp(self) -> float:
        return self.tick * self.config.dt

    def reset_robot(self, state: RobotState) -> None:
        """Put the robot somewhere (a new episode); the world keeps going."""
        self.state = state
        self.restart_meters()

    def restart_meters(self) -> None:
        """The robot's path and contacts count from where it is now (an episode begins)."""
        self.contacts = ContactCounter(self.config.contact_separation_ticks)
        self.path = PathMeter()
        self.path.add(self.state.x, self.state.y)

    def _update_movers(self) -> None:
        self.scene.set_mover_poses({self._mover_ids[a.id]: (a.x, a.y, a.yaw) for a in self.crowd.agents})

    def step(self, cmd_v: float, cmd_omega: float) -> StepOutput:
        c = self.config
        timings: dict[str, float] = {}
        started = time.perf_counter()
        previous = self.state
        self.state = self.robot_model.step(self.state, cmd_v, cmd_omega, c.dt)
        self.tick += 1
        stamp = self.stamp
        self.path.add(self.state.x, self.state.y)

        t = time.perf_counter()
        self.crowd.step(c.dt)
        self._update_movers()
        timings["agents_ms"] = (time.perf_counter() - t) * 1e3

        movers = [(("agent", a.id), a.x, a.y, MOVER_SHAPES.get(a.label, ("", (a.radius,)))[1][0] if a.kind is AgentKind.PEDESTRIAN else a.radius) for a in self.crowd.agents]
        new_contacts = self.contacts.update(contacts((self.state.x, self.state.y), c.limits.radius_m, self.static, movers),
                                            where=(round(self.state.x, 2), round(self.state.y, 2)))

        pose = (self.state.x, self.state.y, self.state.yaw)
        messages: dict[str, Any] = {}
        detection_truth = None
        t = time.perf_counter()
        messages["lidar"] = self.lidar.scan(self.scene, pose, self.rng_lidar).to_message(stamp)
        timings["lidar_ms"] = (time.perf_counter() - t) * 1e3
        if self.tick % c.camera_every == 0:
            t = time.perf_counter()
            frame = self.camera.render(self.scene, pose, only=self._camera_subjects)
            detected = self.detector.detect(frame, self.scene, self.rng_camera, stamp)
            messages["camera_detections"] = detected.message
            detection_truth = detected.truth
            if c.camera_images:
                messages["camera_image"] = Image(stamp=stamp, rgb=render_rgb(frame, self.scene))
            timings["camera_ms"] = (time.perf_counter() - t) * 1e3
        if self.tick % c.gnss_every == 0:
            messages["gnss"] = self.gnss.measure(stamp, self.state.x, self.state.y, 0.0, self.rng_nav)
        accel = (self.state.v - previous.v) / c.dt
        messages["imu"] = self.imu.measure(stamp, self.state.yaw, self.state.v, self.state.omega, accel, c.dt, self.rng_nav)
        messages["wheel_odometry"] = self.odometry.measure(stamp, self.state.v, self.state.omega, self.rng_nav)
        timings["tick_ms"] = (time.perf_counter() - started) * 1e3
        return StepOutput(self.tick, stamp, messages, self.truth_robot(stamp), agent_rows(self.crowd.agents), new_contacts, timings, detection_truth)

    def map_info(self, stamp: float, sha256: str = "") -> MapInfo:
        """The map frame's origin and the map's identity (`sha256` of its file, as the shell
        hashed it) and WGS84 bounds, for every service that loads the map to check its own by."""
        f = self.world.frame
        xmin, ymin, xmax, ymax = self.world.bounds
        lonlat = f.lonlat_from_xy(np.array([[xmin, ymin], [xmax, ymax]], dtype=float))
        bounds = (float(lonlat[0, 1]), float(lonlat[0, 0]), float(lonlat[1, 1]), float(lonlat[1, 0]))
        return MapInfo(stamp=stamp, lat0=f.lat0, lon0=f.lon0, h0=f.h0, source=self.world.source or "", sha256=sha256,
                       bounds=bounds)

    def lidar_info(self, stamp: float) -> LidarInfo:
        return LidarInfo(stamp=stamp, T_base_lidar=self.config.lidar.T_base_lidar.copy())

    def truth_robot(self, stamp: float) -> EgoState:
        s = self.state
        lat, lon, _ = self.world.frame.to_wgs84(s.x, s.y, 0.0)
        return EgoState(
            stamp=stamp, pose=Pose(x=s.x, y=s.y, yaw=s.yaw),
            velocity=Vec3(x=s.v * math.cos(s.yaw), y=s.v * math.sin(s.yaw)), yaw_rate=s.omega,
            lat=float(lat), lon=float(lon), covariance=np.zeros((4, 4)), sources=["truth"],
        )

    def describe(self, obstacle_id: Hashable) -> str:
        """What a contact was with, in words: "building", an object's label ("bench"), an
        agent's kind or label ("pedestrian", "vehicle", "parked car")."""
        kind, key = obstacle_id if isinstance(obstacle_id, tuple) and len(obstacle_id) == 2 else ("", obstacle_id)
        if kind == "building":
            return "building"
        if kind == "object":
            found = next((o for o in self.world.objects if o.id == key), None)
            return found.label if found is not None else "object"
        if kind == "agent":
            agent = next((a for a in self.crowd.agents if a.id == key), None)
            if agent is None:
                return "agent"
            return agent.label if agent.kind is AgentKind.QUASI_STATIC else agent.kind.value
        return str(obstacle_id)

    def contact_report(self, obstacle_id: Hashable) -> str:
        """A contact as it began, in words for the log: what, where, and for a mover how it
        came (its speed and heading, where it was in the robot's frame, the closing speed),
        so that a contact in a long run can be told apart as run into or run over."""
        s = self.state
        what = self.describe(obstacle_id)
        text = f"{what} at ({s.x:.2f}, {s.y:.2f}), robot v {s.v:.2f} m/s heading {math.degrees(s.yaw):.0f} deg"
        kind, key = obstacle_id if isinstance(obstacle_id, tuple) and len(obstacle_id) == 2 else ("", obstacle_id)
        agent = next((a for a in self.crowd.agents if a.id == key), None) if kind == "agent" else None
        if agent is None:
            return text
        dx, dy = agent.x - s.x, agent.y - s.y
        ahead, left = in_robot_frame(s, agent.x, agent.y)
        rvx, rvy = agent.vx - s.v * math.cos(s.yaw), agent.vy - s.v * math.sin(s.yaw)
        gap = math.hypot(dx, dy)
        closing = -(dx * rvx + dy * rvy) / gap if gap > 1e-9 else 0.0
        speed = math.hypot(agent.vx, agent.vy)
        heading = f"heading {math.degrees(math.atan2(agent.vy, agent.vx)):.0f} deg" if speed > 0 else "standing"
        return (f"{text}; the {what} {agent.id} at {speed:.1f} m/s {heading}, {ahead:+.2f} m ahead and {left:+.2f} m "
                f"to the left of the robot, closing at {closing:.1f} m/s")

    def truth_agents(self, stamp: float) -> MoverTracks:
        return agent_tracks(agent_rows(self.crowd.agents), stamp)


def agent_rows(agents) -> tuple:
    """What a truth track needs of each agent, copied now (the agents move on)."""
    return tuple((a.id, a.label, a.radius, a.height, a.x, a.y, a.yaw, a.vx, a.vy, a.kind) for a in agents)


def agent_tracks(rows: tuple, stamp: float) -> MoverTracks:
    tracks = []
    for track_id, label, radius, height, x, y, yaw, vx, vy, kind in rows:
        shape, dims = MOVER_SHAPES.get(label, ("cylinder", (radius, height)))
        size = Vec3(x=2 * dims[0], y=2 * dims[0], z=dims[1]) if shape == "cylinder" else Vec3(x=dims[0], y=dims[1], z=dims[2])
        moving = vx != 0.0 or vy != 0.0
        state = MotionState.DYNAMIC if moving else (MotionState.QUASI_STATIC if kind is not AgentKind.PEDESTRIAN else MotionState.STATIC)
        tracks.append(MoverTrack(
            track_id=track_id, label=label,
            box=Box3D(center=Vec3(x=x, y=y, z=size.z / 2), size=size, yaw=yaw),
            velocity=Vec3(x=vx, y=vy), motion_state=state,
        ))
    return MoverTracks(stamp=stamp, tracks=tracks)


def _node_xy_of(*networks):
    """One node → xy lookup over the walking and road networks (their node ids differ)."""
    def node_xy(node):
        for network in networks:
            if node in network.graph:
                return network.node_xy(node)
        raise KeyError(node)

    return node_xy
