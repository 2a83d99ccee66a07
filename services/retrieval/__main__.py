"""Shell of the retrieval service: the HTTP API inside the service's event loop, over a replica
of the Embodied Graph.

    python -m services.retrieval [--config FILE]

It keeps a `GraphReplica` in step with the graph service (`shared.graph_replica.follow_graph`),
the robot's latest position (`perception/ego`) and the planner's word on each goal
(`planner/status`); a resolved goal goes out on `retrieval/goal`, a new LLM setting on
`retrieval/llm` (the graph service follows it for its cluster summaries).
"""

from __future__ import annotations

import asyncio
import ipaddress
import time
from collections.abc import Callable
from typing import Any

from services.retrieval.api import ApiLimits, create_app
from services.retrieval.config import RetrievalSettings
from services.retrieval.core import GraphView, Retriever
from services.retrieval.goals import GoalBook, better_target
from services.retrieval.live import LiveState, map_layers
from shared.bus import Subscription
from shared.config import ConfigError
from shared.graph_replica import GraphReplica, follow_graph
from shared.keys import alive_key, alive_pattern
from shared.llm import EmbeddedModel, LanguageModel
from shared.llm_chat import LLMClients, LLMSettings
from shared.messages import (
    EgoState,
    GlobalPlan,
    GraphSnapshot,
    LLMSetting,
    LocalTrajectory,
    MapInfo,
    MoverTracks,
    NavGoal,
    NavStatus,
    Vec3,
)
from shared.service import ServiceContext, first_message, run, serve_http

NAME = "retrieval"


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class Backend:
    """What the API reads and does, on the service's bus and clock."""

    def __init__(self, ctx: ServiceContext) -> None:
        options = ctx.settings.retrieval
        self.ctx = ctx
        self.goals = GoalBook()
        self.retriever = Retriever(options.search)
        self.llm = ctx.settings.llm  # the operator's profiles; requests choose among them by name
        self.token = options.api_token.get_secret_value() if options.api_token else None
        self.default_k = options.default_k
        self.tolerance_m = options.goal_tolerance_m
        self.look_around = options.look_around
        self.max_text_chars = options.max_text_chars
        self.replica = GraphReplica()
        self.embedded = EmbeddedModel()
        self.models = LLMClients(self.llm, self.embedded)
        self._view: tuple[int | None, GraphView] = (None, GraphView({}, []))
        self._ego: EgoState | None = None
        # the robot's position, read when a goal or the map needs it (the newest estimate,
        # decoded then, not each of the ten or more a second)
        self._ego_input: Subscription[EgoState] | None = None
        # until its token is seen the graph service counts as starting, not down
        self._graph_down: str | None = None
        self._goal_pub = ctx.bus.publisher(ctx.keys.nav_goal, NavGoal)
        self.regrounded = 0
        self._live = LiveState()  # what the web map shows
        self._map_inputs: list[tuple[Subscription[Any], Callable[[Any], None]]] = []
        self._map_layers: dict[str, Any] | None = None
        self._map_why = "waiting for the map frame (map/info)"
        self._llm_pub = ctx.bus.publisher(ctx.keys.llm_setting, LLMSetting)

    async def warm_embeddings(self, every_s: float = 1.0) -> None:
        """The names of the map's buildings, places and streets embedded before anyone asks:
        the first query on a fresh graph would otherwise embed thousands of them (seconds)."""
        warmed: int | None = None
        while True:
            await asyncio.sleep(every_s)
            view, seq, in_sync = self.graph()
            if not in_sync or seq == warmed:
                continue
            texts = view.named_texts()
            t = time.perf_counter()
            await asyncio.to_thread(self.embedded.embedder.embed, texts)
            if warmed is None:
                self.ctx.log.info("embedded %d names of the graph in %.1f s", len(texts), time.perf_counter() - t)
            warmed = seq

    def graph(self) -> tuple[GraphView, int, bool]:
        seq = self.replica.seq
        if self._view[0] != seq or seq is None:  # rebuilt once per delta, not per request
            self._view = (seq, GraphView(dict(self.replica.nodes), list(self.replica.edges.values())))
        return self._view[1], seq or 0, self.replica.in_sync

    def snapshot(self) -> GraphSnapshot:
        return self.replica.snapshot()

    @property
    def llm_settings(self) -> LLMSettings:
        """The active profile's settings."""
        return self.llm.get()

    def model(self, profile: str | None = None) -> LanguageModel:
        """The model of a configured profile (None: the active one); KeyError for another name."""
        return self.models.get(profile)

    async def set_llm(self, profile: str) -> None:
        self.models.get(profile)  # KeyError for a profile the operator did not configure
        self.llm.active = profile
        self._llm_pub.put(LLMSetting(stamp=self.now(), profile=profile))
        self.ctx.health_extra["llm"] = self.llm_settings.name
        self.ctx.log.info("language model now profile %s (%s)", profile, self.llm_settings.name)

    def location(self) -> tuple[float, float] | None:
        ego = self._newest_ego()
        return None if ego is None else (ego.pose.x, ego.pose.y)

    def _newest_ego(self) -> EgoState | None:
        if self._ego_input is not None and (received := self._ego_input.latest()) is not None:
            self._ego = received.message
            self._live.on_ego(received.message)
        return self._ego

    def send_goal(self, goal: NavGoal) -> None:
        self._goal_pub.put(goal)
        self.ctx.log.info("goal %s%s: %r → %s", goal.goal_id, " cancelled" if goal.cancel else "", goal.instruction,
                          goal.target_node)

    def now(self) -> float:
        return self.ctx.clock.now()

    async def alive_keys(self) -> list[str]:
        return await self.ctx.bus.alive(alive_pattern(self.ctx.keys.robot), timeout=0.5)

    def uptime(self) -> float:
        return time.monotonic() - self.ctx.started_at

    def follow_the_robot(self) -> None:
        """Subscribe to the ego estimate (a goal's nearness, the map's robot) and to the movers,
        the global plan and the local trajectory (the web map). Only the newest sample of each
        is kept, undecoded until asked for: they come ten or more times a second, a goal now
        and then, and the page is throttled (and most of the time not open)."""
        keys, bus = self.ctx.keys, self.ctx.bus
        self._ego_input = bus.subscribe(keys.ego_state, EgoState, newest_only=True)
        self._map_inputs = [(bus.subscribe(keys.mover_tracks, MoverTracks, newest_only=True), self._live.on_movers),
                            (bus.subscribe(keys.global_plan, GlobalPlan, newest_only=True), self._live.on_plan),
                            (bus.subscribe(keys.local_trajectory, LocalTrajectory, newest_only=True), self._live.on_trajectory)]

    @property
    def live(self) -> LiveState:
        """What the web map shows, with the newest of each input decoded now (once: a sample
        taken stays in the state until a newer one comes)."""
        self._newest_ego()
        for subscription, handler in self._map_inputs:
            if (received := subscription.latest()) is not None:
                handler(received.message)
        return self._live

    async def load_map(self, map_file: Any, map_origin: tuple[float, float] | None) -> None:
        """The offline map's layers, once the map frame is known (from map/info, as the other
        services take it, unless configured)."""
        from shared.geodesy import EnuFrame
        from shared.world import load_world

        if map_origin is not None:
            frame = EnuFrame(*map_origin)
        else:
            info = await first_message(self.ctx, self.ctx.bus.subscribe(self.ctx.keys.map_info, MapInfo, queue_size=1),
                                       "the map frame")
            self.ctx.check_map(info)
            frame = EnuFrame(info.lat0, info.lon0, info.h0)
        self._map_why = "loading the map"
        try:
            world = await asyncio.to_thread(load_world, map_file, origin=frame, synthetic_density=0)
            self._map_layers = await asyncio.to_thread(map_layers, world)
        except Exception as exc:  # the API goes on without the map; the page says why
            self._map_why = f"the map could not be loaded: {exc}"
            self.ctx.log.warning("%s", self._map_why)
            return
        self.ctx.log.info("web map: %d buildings, %d footpaths", len(self._map_layers["buildings"]),
                          len(self._map_layers["paths"]))

    def map_layers(self) -> tuple[dict[str, Any] | None, str | None]:
        return self._map_layers, None if self._map_layers is not None else self._map_why

    def graph_down(self) -> str | None:
        return self._graph_down

    async def follow_graph_liveliness(self) -> None:
        """The graph service's liveliness token: gone, queries get a 503 with the reason."""
        key = alive_key(self.ctx.keys.robot, "graph")
        async for _, alive in self.ctx.bus.watch_liveliness(key):
            self._graph_down = None if alive else (
                f"the graph service is not running (gone since {self.ctx.clock.now():.1f}); it restarts by itself "
                "under the launcher: try again shortly")
            if alive:
                self.ctx.log.info("the graph service is up")
            else:
                self.ctx.log.warning("%s", self._graph_down)

    async def resend_to_restarted_planner(self) -> None:
        """The planner holds the goal it is driving to only in memory: when its liveliness token
        comes back after going, every goal still active is sent to it again."""
        key = alive_key(self.ctx.keys.robot, "planner")
        gone = False
        async for _, alive in self.ctx.bus.watch_liveliness(key):
            if not alive:
                gone = True
                continue
            if gone:
                self.ctx.spawn(self._resend(self.now()), "goals to the restarted planner")
            gone = False

    async def _resend(self, back_at: float, every_s: float = 2.0, give_up_s: float = 60.0) -> None:
        # a planner's token comes up before it listens for goals (it loads its map first): send
        # again until it reports on each goal, or give up
        waited = 0.0
        while waited <= give_up_s:
            pending = [r for r in self.goals.active() if r.sent is not None and r.updated < back_at]
            if not pending:
                return
            for record in pending:
                self.send_goal(record.sent.model_copy(update={"stamp": self.now()}))
            await asyncio.sleep(every_s)
            waited += every_s

    async def reground(self, every_s: float, margin: float) -> None:
        """The map grows while the robot drives: every `every_s`, if the graph has changed, each
        active goal is asked again (nearness weighed from where it was given), follows a clearly better
        target (`goals.better_target`): the mailbox it has just seen, not the one it was sent
        to across town. The planner takes a goal sent again under the same id as a new plan."""
        checked: int | None = None
        while True:
            await self.ctx.clock.sleep(every_s)
            view, seq, in_sync = self.graph()
            if seq == checked or not in_sync or self._graph_down is not None:
                continue
            checked = seq
            for record in self.goals.active():
                if record.sent is None or record.sent.cancel:
                    continue
                mode = record.answer.get("mode", "hierarchical")
                run = self.retriever.flat if mode == "flat" else self.retriever.query
                try:
                    answer = await run(view, record.instruction, self.models.get(), k=3, location=record.origin)
                except Exception as exc:  # a chat model that fails keeps the goal as it is
                    self.ctx.log.warning("asking %s again failed: %s", record.goal_id, exc)
                    continue
                current = record.target.get("node_id")
                hit = better_target(record, answer.hits, margin, still_there=current is None or current in view.nodes)
                if hit is None:
                    continue
                old = record.target.get("label")
                record.target = {"node_id": hit.node_id, "kind": hit.kind, "label": hit.label, "x": hit.x, "y": hit.y,
                                 "z": hit.z, "lat": hit.lat, "lon": hit.lon, "score": hit.score,
                                 "relevance": hit.relevance}
                record.sent = record.sent.model_copy(update={
                    "stamp": self.now(), "target_node": hit.node_id, "target": Vec3(x=hit.x, y=hit.y, z=hit.z),
                    "lat": hit.lat, "lon": hit.lon, "search": [Vec3(x=x, y=y, z=hit.z) for x, y in hit.search]})
                self.regrounded += 1
                self.ctx.health_extra["regrounded"] = self.regrounded
                self.ctx.log.info("goal %s now to %r (was %r): the graph at seq %d has a better match",
                                  record.goal_id, hit.label, old, seq)
                self.send_goal(record.sent)

    async def follow_status(self) -> None:
        async for received in self.ctx.bus.subscribe(self.ctx.keys.nav_status, NavStatus, queue_size=64):
            self.goals.on_status(received.message)


async def main(ctx: ServiceContext) -> None:
    options = ctx.settings.retrieval
    if options.api_token is None and not is_loopback(options.http_host):
        raise ConfigError(f"retrieval.http_host is {options.http_host}, reachable from other machines, but no "
                          "retrieval.api_token is set: set one (CAUSALNAV_RETRIEVAL__API_TOKEN) so goals need it")
    if options.api_token is None:
        ctx.log.warning("no retrieval.api_token: anyone on this machine can send goals")
    await asyncio.to_thread(ctx.expect_map, options.map)  # the web map's: checked against map/info from now on
    backend = Backend(ctx)
    keys = ctx.keys

    def on_change(replica: GraphReplica) -> None:
        ctx.health_extra.update({"graph_seq": replica.seq or 0, "graph_nodes": len(replica.nodes)})

    ctx.spawn(follow_graph(ctx.bus, keys.graph_deltas, keys.graph_snapshot, backend.replica, on_change), "graph replica")
    ctx.spawn(backend.warm_embeddings(), "embeddings of the map's names")
    ctx.spawn(backend.follow_status(), "planner status")
    backend.follow_the_robot()
    ctx.spawn(backend.load_map(options.map, options.map_origin), "web map layers")
    ctx.spawn(backend.follow_graph_liveliness(), "graph liveliness")
    ctx.spawn(backend.resend_to_restarted_planner(), "planner liveliness")
    if options.reground_s > 0:
        ctx.spawn(backend.reground(options.reground_s, options.reground_margin), "goals asked again")
    ctx.health_extra["llm"] = backend.llm_settings.name
    try:
        limits = ApiLimits(max_body_bytes=options.max_body_bytes, allowed_hosts=tuple(options.allowed_hosts),
                           cors_origins=tuple(options.cors_origins), live_max_clients=options.live_max_clients,
                           live_queue=options.live_queue, live_idle_s=options.live_idle_s, live_max_s=options.live_max_s)
        await serve_http(ctx, create_app(backend, limits), options.http_host, options.http_port)
    finally:
        await backend.models.aclose()  # one HTTP client per profile used, closed with the service


if __name__ == "__main__":
    run(NAME, main, RetrievalSettings)
