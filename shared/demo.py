"""`make demo` for now: the whole stack with the simulator, alive and talking, then a clean stop.
It becomes the language-goal navigation demo once the services have their algorithms."""

from __future__ import annotations

import asyncio
import json
import time
import urllib.request
from collections import Counter

from shared.bus import Bus
from shared.config import ZenohSettings
from shared.graph_replica import fetch_snapshot
from shared.keys import SERVICES, KeySpace, alive_pattern, everything, parse_alive, sim_key
from shared.launcher import Supervisor, service_specs
from shared.messages import EgoState
from shared.monitor import RateMeter, describe

DEMO_GOAL = "the National Library, Kansalliskirjasto"


def _http_get(url: str) -> str:
    with urllib.request.urlopen(url, timeout=2) as reply:  # loopback only
        return reply.read().decode()


def _http_post(url: str, body: dict) -> dict:
    request = urllib.request.Request(url, data=json.dumps(body).encode(), headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(request, timeout=10) as reply:  # loopback only
        return json.loads(reply.read().decode())


async def run_demo(hub: str, seconds: float, http_port: int = 8088) -> int:
    env = {"CAUSALNAV_RETRIEVAL__HTTP_PORT": str(http_port)}
    supervisor = Supervisor(service_specs(list(SERVICES), hub=hub, extra_env=env), grace_s=8.0)
    print(f"== starting the hub on {hub} and {len(SERVICES)} services", flush=True)
    await supervisor.start()
    ok = False
    try:
        async with Bus(ZenohSettings(mode="client", connect=[hub], listen=[])) as bus:
            deadline = time.monotonic() + 30
            alive: set[str] = set()
            while time.monotonic() < deadline and alive != set(SERVICES):
                alive = {parse_alive(k)[1] for k in await bus.alive(alive_pattern(), timeout=0.5)}
                await asyncio.sleep(0.3)
            print(f"== alive: {', '.join(sorted(alive))}", flush=True)
            missing = set(SERVICES) - alive
            if missing:
                print(f"== NOT alive after 30 s: {', '.join(sorted(missing))}", flush=True)
                return 1

            # the simulator loads its map and builds the scene (a few seconds) before its first tick
            clock = bus.subscribe(sim_key("clock"))
            try:
                await clock.next_raw(60.0)
            except TimeoutError:
                print("== the simulator did not start ticking within 60 s", flush=True)
                return 1
            clock.close()
            # perception waits for the map frame and the LiDAR mount, then starts its odometry
            ego = bus.subscribe(KeySpace().ego_state, EgoState)
            try:
                state = (await ego.recv(timeout=60.0)).message
                print(f"== perception's first ego state: {state.lat:.6f}, {state.lon:.6f} from {', '.join(state.sources)}", flush=True)
            except TimeoutError:
                print("== perception published no ego state within 60 s", flush=True)
                return 1
            ego.close()
            await asyncio.sleep(2.0)  # past the first sweeps, which build kiss-icp's map
            print(f"== the bus for {seconds:.0f} s (causalnav monitor --rate shows the same)", flush=True)
            sub = bus.subscribe(everything(), queue_size=4096)
            meter = RateMeter()
            shown: set[str] = set()
            end = time.monotonic() + seconds
            while (left := end - time.monotonic()) > 0:
                try:
                    raw = await sub.next_raw(left)
                except TimeoutError:
                    break
                record = describe(raw, bus.max_payload)
                meter.add(raw.key, raw.size, record.get("type"))
                if record.get("type") == "Health" and raw.key not in shown:
                    shown.add(raw.key)
                    h = record["message"]
                    print(f"   health {h['service']:<10} pid {h['pid']:<7} uptime {h['uptime_s']:6.1f} s  loop lag {h['loop_lag_ms']:.1f} ms", flush=True)
            for line in meter.report(seconds):
                print(f"   {line['key']:<40} {line['type'] or '?':<10} {line['hz']:7.1f} Hz {line['bytes_per_s']:9.0f} B/s", flush=True)
            graph = await fetch_snapshot(bus, KeySpace().graph_snapshot, timeout=5.0)
            if graph is not None:
                kinds = Counter(n.kind.value for n in graph.nodes)
                print(f"== the Embodied Graph at seq {graph.seq}: " + ", ".join(f"{n} {k}" for k, n in sorted(kinds.items())), flush=True)
                for node in sorted((n for n in graph.nodes if n.kind.value == "object"), key=lambda n: -n.observations)[:5]:
                    print(f"   object {node.label!r} seen {node.observations}x at {node.lat:.6f}, {node.lon:.6f}", flush=True)
            else:
                print("== the graph service did not answer its snapshot query", flush=True)
            goal = await asyncio.to_thread(_http_post, f"http://127.0.0.1:{http_port}/v1/goals",
                                           {"instruction": DEMO_GOAL})
            target = goal["target"]
            print(f"== POST /v1/goals {{'instruction': {DEMO_GOAL!r}}} → goal {goal['goal_id']}: {target['kind']} "
                  f"{target['label']!r} at {target['lat']:.6f}, {target['lon']:.6f} (score {target['score']:.3f}, "
                  f"{goal['backend']}); alternatives: {', '.join(repr(a['label']) for a in goal['alternatives'][:2])}", flush=True)
            reply = await asyncio.to_thread(_http_get, f"http://127.0.0.1:{http_port}/v1/services")
            print(f"== GET /v1/services on the retrieval API: {len(json.loads(reply))} services listed", flush=True)
            ok = True
    finally:
        print("== stopping", flush=True)
        codes = await supervisor.stop()
    print(f"== exit statuses: {codes}", flush=True)
    return 0 if ok else 1
