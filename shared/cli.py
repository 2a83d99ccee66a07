"""The `causalnav` command line."""

from __future__ import annotations

import asyncio
import json
import logging
import sys
import time
from pathlib import Path
from typing import Annotated, Any

import typer

from shared.config import DEFAULT_HUB, ConfigError, ServiceSettings, load_settings
from shared.keys import everything

app = typer.Typer(help="CausalNav: language-goal navigation over Eclipse Zenoh.", no_args_is_help=True, add_completion=False)

HubOption = Annotated[str | None, typer.Option("--hub", help=f"hub endpoint (default from config, else {DEFAULT_HUB})")]
ConfigOption = Annotated[Path | None, typer.Option("--config", help="YAML config file (also CAUSALNAV_CONFIG)")]
MapOption = Annotated[Path | None, typer.Option(
    "--map", help="the offline map every service loads, OSM PBF or GeoJSON (also `map:` in the config, "
                  "CAUSALNAV_MAP); default: central Helsinki")]


SecureOption = Annotated[Path | None, typer.Option(
    "--secure", help="the certificates folder (`causalnav certs`): mutual TLS on every link, the router's access "
                     "control by certificate; default: loopback only, unauthenticated")]
SECURE_HUB = "tls/127.0.0.1:7447"


def certs_folder(folder: Path | None) -> Path | None:
    if folder is not None and not (folder / "ca.pem").is_file():
        raise typer.BadParameter(f"{folder} holds no ca.pem: make the certificates with `causalnav certs {folder}`",
                                 param_hint="--secure")
    return folder


def map_env(map_file: Path | None) -> dict[str, str]:
    """The environment that puts every service on `map_file` (nothing for the default)."""
    if map_file is None:
        return {}
    if not map_file.is_file():
        raise typer.BadParameter(f"no map file {map_file}", param_hint="--map")
    return {"CAUSALNAV_MAP": str(map_file.resolve())}


def tool_settings(hub: str | None, config: Path | None, secure: Path | None = None) -> ServiceSettings:
    """Settings for a command-line tool: a Zenoh client of the hub (it routes for us); with
    `secure`, over TLS under the tool identity (it reads, it cannot command)."""
    try:
        settings = load_settings(ServiceSettings, config)
    except ConfigError as exc:
        raise typer.BadParameter(str(exc)) from None
    settings.zenoh.mode = "client"
    settings.zenoh.listen = []
    if hub:
        settings.zenoh.connect = [hub]
    if secure is not None:
        from shared.certs import TOOL
        from shared.secure import client_zenoh

        certs_folder(secure)
        settings.zenoh = client_zenoh(secure, TOOL, [hub] if hub else [SECURE_HUB])
    return settings


@app.command()
def router(
    listen: Annotated[list[str] | None, typer.Option("--listen", help="endpoint(s) to listen on")] = None,
    secure: SecureOption = None,
) -> None:
    """Run the Zenoh hub (zenoh-python in router mode) until Ctrl-C."""
    from shared.router import run_router

    logging.basicConfig(level=logging.INFO)
    if certs_folder(secure) is None:
        run_router(listen or [DEFAULT_HUB])
        return
    from shared.secure import router_zenoh

    try:
        run_router(settings=router_zenoh(secure, listen or [SECURE_HUB]))
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--listen") from None


@app.command()
def certs(
    folder: Annotated[Path, typer.Argument(help="where to write them (made if missing; an existing CA is kept)")],
    host: Annotated[list[str] | None, typer.Option("--host", help="a name or address the router is reached by "
                                                                   "(default: localhost, 127.0.0.1)")] = None,
    days: Annotated[int, typer.Option(help="how long they are valid")] = 825,
    mount: Annotated[str | None, typer.Option(help="where a container sees the folder (compose: /certs): also write "
                                                   "zenohd.json5, the official router's configuration")] = None,
) -> None:
    """The secure mode's certificates: a CA of this deployment's own and a key pair for the
    router, each service, the operator and tools, each named by its common name."""
    from shared.certs import make_certs

    written = make_certs(folder, days=days, hosts=host or ("localhost", "127.0.0.1"))
    if mount is not None:
        from shared.secure import zenohd_config

        path = folder / "zenohd.json5"
        path.write_text(json.dumps(zenohd_config(mount, ["tls/[::]:7447"]), indent=1) + "\n")
        written.append(path)
    typer.echo(f"wrote {len(written)} files to {folder} (keys 0600; keep ca.key with the operator)")


@app.command()
def up(
    sim: Annotated[bool, typer.Option("--sim", help="also start the simulator")] = False,
    only: Annotated[str | None, typer.Option("--only", help="comma-separated services to start")] = None,
    hub: Annotated[str, typer.Option("--hub", help="hub endpoint")] = DEFAULT_HUB,
    no_router: Annotated[bool, typer.Option("--no-router", help="use a hub that is already running")] = False,
    config: ConfigOption = None,
    map_file: MapOption = None,
    secure: SecureOption = None,
    grace: Annotated[float, typer.Option(help="seconds a service gets to stop before SIGKILL")] = 8.0,
) -> None:
    """Start the hub and every service as its own process; restart crashed ones; Ctrl-C stops all.
    A service that cannot run as configured (exit status 2) stops the stack with its reason."""
    from shared.launcher import DEFAULT_SERVICES, Supervisor, service_specs

    names = [s.strip() for s in only.split(",") if s.strip()] if only else list(DEFAULT_SERVICES)
    if sim and "sim" not in names:
        names.insert(0, "sim")
    if certs_folder(secure) is not None and hub == DEFAULT_HUB:
        hub = SECURE_HUB
    try:
        specs = service_specs(names, hub=hub, config_file=str(config) if config else None, with_router=not no_router,
                              extra_env=map_env(map_file), certs=secure)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None
    raise typer.Exit(asyncio.run(Supervisor(specs, grace_s=grace).run_until_signalled()))


async def _status(settings: ServiceSettings, robot: str | None, wait: float) -> list[dict[str, Any]]:
    from shared.bus import Bus
    from shared.keys import alive_pattern, health_pattern, parse_alive
    from shared.messages import Health

    async with Bus(settings.zenoh, settings.bus) as bus:
        health_sub = bus.subscribe(health_pattern(robot), Health)
        alive = [parse_alive(k) for k in await bus.alive(alive_pattern(robot), timeout=1.0)]
        latest: dict[tuple[str, str], Health] = {}
        deadline = time.monotonic() + wait
        while len(latest) < len(alive) and time.monotonic() < deadline:
            try:
                got = await health_sub.recv(timeout=deadline - time.monotonic())
            except TimeoutError:
                break
            latest[(got.message.robot, got.message.service)] = got.message
    rows = []
    for robot_id, service in alive:
        h = latest.get((robot_id, service))
        row: dict[str, Any] = {"robot": robot_id, "service": service, "alive": True}
        if h is not None:
            row.update(
                pid=h.pid,
                uptime_s=h.uptime_s,
                state=h.state,
                loop_lag_ms=h.loop_lag_ms,
                cpu_s=h.cpu_s,
                # the share of one core since it started (its worker processes too)
                cpu_pct=round(100.0 * h.cpu_s / h.uptime_s, 1) if h.uptime_s > 0 else 0.0,
                dropped=sum(h.dropped.values()),
                malformed=sum(h.malformed.values()),
                in_hz=round(sum(v for k, v in h.rates_hz.items() if k.startswith("sub:")), 1),
                out_hz=round(sum(v for k, v in h.rates_hz.items() if k.startswith("pub:")), 1),
                map_sha256=str(h.extra.get("map_sha256", "")),
                rates_hz=h.rates_hz,
            )
        rows.append(row)
    return rows


@app.command()
def status(
    hub: HubOption = None,
    config: ConfigOption = None,
    robot: Annotated[str | None, typer.Option(help="only this robot")] = None,
    wait: Annotated[float, typer.Option(help="seconds to wait for health reports")] = 1.5,
    as_json: Annotated[bool, typer.Option("--json", help="JSON lines instead of a table")] = False,
    secure: SecureOption = None,
) -> None:
    """List the live services (from their liveliness tokens) with their latest health."""
    rows = asyncio.run(_status(tool_settings(hub, config, secure), robot, wait))
    if as_json:
        for row in rows:
            typer.echo(json.dumps(row))
        return
    if not rows:
        typer.echo("no live services (is `causalnav up` running and the hub reachable?)")
        raise typer.Exit(1)
    from rich.console import Console
    from rich.table import Table

    table = Table("robot", "service", "state", "pid", "uptime s", "CPU %", "in Hz", "out Hz", "loop lag ms", "dropped",
                  "malformed", "map")
    for r in rows:
        table.add_row(r["robot"], r["service"], *(str(r.get(k, "?")) for k in (
            "state", "pid", "uptime_s", "cpu_pct", "in_hz", "out_hz", "loop_lag_ms", "dropped", "malformed")),
            r.get("map_sha256", "")[:12] or "—")
    Console().print(table)


@app.command()
def monitor(
    keyexpr: Annotated[str, typer.Argument(help="key expression to watch")] = everything(),
    count: Annotated[int | None, typer.Option("--count", "-n", help="exit after N messages")] = None,
    rate: Annotated[bool, typer.Option("--rate", help="per-key rates each second instead of messages")] = False,
    duration: Annotated[float | None, typer.Option("--duration", help="exit after this many seconds")] = None,
    fmt: Annotated[str, typer.Option("--format", help="json (lines) or table (live, a row per key)")] = "json",
    hub: HubOption = None,
    config: ConfigOption = None,
    secure: SecureOption = None,
) -> None:
    """Subscribe and print decoded messages as JSON lines (arrays summarised), or watch a live
    table of every key: rate, bandwidth, size, age and latest value (`--format table`)."""
    from shared.bus import Bus
    from shared.monitor import monitor as run_monitor
    from shared.monitor import monitor_table

    if fmt not in ("json", "table"):
        raise typer.BadParameter(f"--format is json or table, not {fmt!r}")
    settings = tool_settings(hub, config, secure)

    async def go() -> int:
        async with Bus(settings.zenoh, settings.bus) as bus:
            if fmt == "table":
                return await monitor_table(bus, keyexpr, duration_s=duration)
            return await run_monitor(bus, keyexpr, count=count, rate=rate, duration_s=duration)

    try:
        seen = asyncio.run(go())
    except KeyboardInterrupt:
        return
    if count is not None and seen < count:
        raise typer.Exit(1)


@app.command()
def graph(
    fmt: Annotated[str, typer.Option("--format", help="json or geojson")] = "geojson",
    out: Annotated[Path | None, typer.Option("--out", "-o", help="file to write (default: standard output)")] = None,
    store: Annotated[Path | None, typer.Option("--store", help="read this graph store (SQLite) instead of asking the live service")] = None,
    robot: Annotated[str | None, typer.Option(help="robot id (default from config)")] = None,
    timeout: Annotated[float, typer.Option(help="seconds to wait for the graph service's snapshot")] = 5.0,
    hub: HubOption = None,
    config: ConfigOption = None,
) -> None:
    """Export the Embodied Graph as JSON or GeoJSON: the live graph (the graph service's
    snapshot), or a store file offline."""
    from shared.graph_export import to_geojson, to_json
    from shared.messages import GraphSnapshot

    if fmt not in ("json", "geojson"):
        raise typer.BadParameter("--format is json or geojson")
    if store is not None:
        from services.graph.store import GraphStore, StoreError

        if not store.exists():
            raise typer.BadParameter(f"{store}: no such file")
        try:
            with GraphStore(store) as opened:
                snapshot = opened.load()
        except StoreError as exc:
            raise typer.BadParameter(str(exc)) from None
    else:
        from shared.bus import Bus
        from shared.keys import KeySpace

        settings = tool_settings(hub, config)

        async def fetch() -> GraphSnapshot | None:
            from shared.graph_replica import fetch_snapshot

            async with Bus(settings.zenoh, settings.bus) as bus:
                for _ in range(3):  # a seq that went away while paging: ask again
                    snapshot = await fetch_snapshot(bus, KeySpace(robot or settings.robot).graph_snapshot, timeout=timeout)
                    if snapshot is not None:
                        return snapshot
            return None

        snapshot = asyncio.run(fetch())
        if snapshot is None:
            typer.echo("no graph service answered (is it running, and the hub reachable?)", err=True)
            raise typer.Exit(1)
    document = to_json(snapshot) if fmt == "json" else to_geojson(snapshot)
    text = json.dumps(document, ensure_ascii=False)
    if out is None:
        typer.echo(text)
    else:
        out.write_text(text + "\n")
        typer.echo(f"wrote {len(snapshot.nodes)} nodes, {len(snapshot.edges)} edges (seq {snapshot.seq}) to {out}", err=True)


@app.command()
def demo(
    seconds: Annotated[float, typer.Option(help="how long to watch the bus before the goal")] = 4.0,
    hub: Annotated[str, typer.Option("--hub", help="hub endpoint for the demo stack")] = "tcp/127.0.0.1:7457",
    goal: Annotated[str | None, typer.Option(help="the goal, in words (default: the Ateneum art museum)")] = None,
    drive_s: Annotated[float, typer.Option("--drive-s", help="simulated seconds the robot has to get there")] = 480.0,
    picture: Annotated[str, typer.Option(help="where to write the PNG of the run ('' for none)")] = "var/demo/run.png",
    map_file: MapOption = None,
) -> None:
    """Start the whole stack with the simulator, send a goal in words, drive there, show the outcome.
    With --map and no --goal the goal is a named building of that map a few hundred metres away."""
    from shared.demo import run_demo

    env = map_env(map_file)
    raise typer.Exit(asyncio.run(run_demo(hub, seconds, goal_text=goal, drive_s=drive_s, picture=picture or None,
                                          map_file=map_file.resolve() if map_file else None, extra_env=env)))


@app.command(context_settings={"allow_extra_args": True, "ignore_unknown_options": True}, add_help_option=False)
def bench(ctx: typer.Context) -> None:
    """The paper's tables through the whole stack (`python -m bench.navigation`; --help for its options)."""
    from bench.navigation import main as navigation

    raise typer.Exit(navigation(ctx.args))


def main() -> None:  # pragma: no cover - console entry point
    app()


if __name__ == "__main__":
    sys.exit(app())
