"""`causalnav up`: the hub and every service, each its own OS process, under one supervisor.

* Logs: each child's stdout and stderr, line by line, prefixed with its name.
* Crashes: a child that exits while the stack is up is restarted after a back-off that doubles
  from `initial_s` to `max_s`, and resets once the child has stayed up for `reset_after_s`.
* Configuration errors: a child that exits with status 2 cannot run as configured (a map that
  is not the robot's, a bad file); restarting it would only repeat that, so the whole stack is
  stopped and the child's last line, its reason, is printed (`causalnav up` then exits 2).
* Stop: on SIGINT/SIGTERM the services get SIGTERM first (they close their Zenoh sessions),
  then the hub; whoever is still there after the grace period gets SIGKILL.
* Children run in their own session so a terminal's Ctrl-C reaches only the supervisor (which
  then stops them in order), and they are asked by the kernel to exit if the supervisor dies
  without cleaning up (PR_SET_PDEATHSIG), so no orphan keeps a port.
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import json
import os
import signal
import sys
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from shared.config import CONFIG_ENV, DEFAULT_HUB, EXIT_CONFIG
from shared.keys import SERVICES

# A service ended by SIGTERM/SIGINT (or uvicorn re-raising it: 143) stopped cleanly.
CLEAN_EXIT = {0, -signal.SIGTERM, -signal.SIGINT, 128 + signal.SIGTERM, 128 + signal.SIGINT}
DEFAULT_SERVICES = tuple(s for s in SERVICES if s != "sim")
_COLOURS = ["36", "32", "33", "35", "34", "31", "96", "92"]


@dataclass
class Backoff:
    initial_s: float = 0.5
    factor: float = 2.0
    max_s: float = 30.0
    reset_after_s: float = 30.0

    def delay(self, failures_in_a_row: int) -> float:
        return min(self.max_s, self.initial_s * self.factor ** max(0, failures_in_a_row - 1))


@dataclass
class ProcessSpec:
    name: str
    argv: list[str]
    env: dict[str, str] = field(default_factory=dict)
    ready_endpoint: str | None = None  # the hub: wait until this TCP endpoint accepts


@dataclass
class ChildState:
    spec: ProcessSpec
    process: asyncio.subprocess.Process | None = None
    restarts: int = 0
    failures_in_a_row: int = 0
    started_at: float = 0.0
    exit_codes: list[int] = field(default_factory=list)
    last_lines: deque[str] = field(default_factory=lambda: deque(maxlen=20))  # its output's tail


def _die_with_parent() -> None:
    """In the child, before exec: SIGTERM us when the supervisor goes away."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def service_specs(
    services: list[str] | tuple[str, ...],
    hub: str = DEFAULT_HUB,
    config_file: str | None = None,
    with_router: bool = True,
    extra_env: dict[str, str] | None = None,
    certs: Path | None = None,
) -> list[ProcessSpec]:
    """The hub and `services` as processes. With `certs` (the secure mode): the hub on TLS with
    its access control, each service a client of it under its own certificate."""
    env = {"PYTHONUNBUFFERED": "1", "CAUSALNAV_ZENOH__CONNECT": json.dumps([hub])}
    if "sim" in services:
        # with the simulator in the stack, time is the simulator's: stamps, staleness and rates
        # are all in simulated seconds (a robot runs on the wall clock)
        env["CAUSALNAV_CLOCK__SOURCE"] = "sim"
    if config_file:
        env[CONFIG_ENV] = str(config_file)
    env.update(extra_env or {})
    specs = []
    if with_router:
        secure = ["--secure", str(certs)] if certs is not None else []
        specs.append(ProcessSpec("router", [sys.executable, "-m", "shared.cli", "router", "--listen", hub, *secure],
                                 dict(env), ready_endpoint=hub))
    for name in services:
        if name not in SERVICES:
            raise ValueError(f"unknown service {name!r}; services are {', '.join(SERVICES)}")
        own = dict(env)
        if certs is not None:
            from shared.certs import identity
            from shared.secure import client_env

            own.update(client_env(certs, identity(name), [hub]))
        specs.append(ProcessSpec(name, [sys.executable, "-m", f"services.{name}"], own))
    return specs


async def _exited(process: asyncio.subprocess.Process) -> int:
    """The child's exit status once it has exited, and nothing it started left running.

    Not `process.wait()` alone: on Python 3.11 that also waits for the output pipe to close, and
    a worker process the child started (kiss-icp's) would hold it open, run on, and the child
    would never be restarted. So: poll the status, then kill the child's process group (its
    own session, see `_start`), then let the transport finish."""
    while process.returncode is None:
        await asyncio.sleep(0.1)
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(process.pid, signal.SIGKILL)
    with contextlib.suppress(TimeoutError):
        await asyncio.wait_for(process.wait(), 2.0)
    return process.returncode


class Supervisor:
    def __init__(
        self,
        specs: list[ProcessSpec],
        backoff: Backoff | None = None,
        grace_s: float = 8.0,
        out: Callable[[str], None] | None = None,
        colour: bool | None = None,
    ) -> None:
        self.children = {spec.name: ChildState(spec) for spec in specs}
        self.backoff = backoff or Backoff()
        self.grace_s = grace_s
        self._out = out or (lambda line: print(line, flush=True))
        self._colour = sys.stdout.isatty() if colour is None else colour
        self._width = max((len(s.name) for s in specs), default=6)
        self._stopping = asyncio.Event()
        self._tasks: list[asyncio.Task[None]] = []
        # set when a child exits with status 2: why the stack cannot run, in one line
        self.fatal: str | None = None
        self._fatal = asyncio.Event()

    def say(self, name: str, line: str) -> None:
        label = f"{name:<{self._width}} |"
        if self._colour:
            code = _COLOURS[list(self.children).index(name) % len(_COLOURS)] if name in self.children else "1"
            label = f"\x1b[{code}m{label}\x1b[0m"
        self._out(f"{label} {line}")

    async def _pump(self, name: str, stream: asyncio.StreamReader) -> None:
        while line := await stream.readline():
            text = line.decode("utf-8", "replace").rstrip()
            if text.strip():
                self.children[name].last_lines.append(text)
            self.say(name, text)

    def _config_error(self, child: ChildState) -> str:
        """The reason a child gave for exiting with status 2: its line that says "bad
        configuration" (the service shell's), else its last line."""
        lines = list(child.last_lines)
        said = next((line for line in reversed(lines) if "bad configuration" in line), lines[-1] if lines else "")
        reason = said.split("bad configuration:", 1)[1].strip() if "bad configuration:" in said else said.strip()
        return f"{child.spec.name} cannot run as configured: {reason or 'no reason given'}"

    async def wait_fatal(self) -> str:
        """Until a child has exited with status 2; its reason."""
        await self._fatal.wait()
        assert self.fatal is not None
        return self.fatal

    async def _start(self, child: ChildState) -> None:
        spec = child.spec
        child.process = await asyncio.create_subprocess_exec(
            *spec.argv,
            env={**os.environ, **spec.env},
            stdin=asyncio.subprocess.DEVNULL,
            stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.STDOUT,
            start_new_session=True,
            preexec_fn=_die_with_parent,
        )
        child.started_at = time.monotonic()
        self.say("up", f"started {spec.name} (pid {child.process.pid})")

    async def _wait_ready(self, endpoint: str, timeout: float = 15.0) -> None:
        from shared.router import wait_for_port

        if not await asyncio.to_thread(wait_for_port, endpoint, timeout):
            raise RuntimeError(f"the hub did not open {endpoint} within {timeout:.0f} s (is another one running?)")

    async def _supervise(self, child: ChildState) -> None:
        while not self._stopping.is_set():
            assert child.process is not None and child.process.stdout is not None
            pump = asyncio.create_task(self._pump(child.spec.name, child.process.stdout))
            code = await _exited(child.process)
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(pump, 2.0)
            child.exit_codes.append(code)
            if self._stopping.is_set():
                return
            if code == EXIT_CONFIG:
                self.fatal = self.fatal or self._config_error(child)
                self.say("up", self.fatal)
                self._fatal.set()
                return
            ran_for = time.monotonic() - child.started_at
            child.failures_in_a_row = 1 if ran_for >= self.backoff.reset_after_s else child.failures_in_a_row + 1
            delay = self.backoff.delay(child.failures_in_a_row)
            self.say("up", f"{child.spec.name} exited with status {code} after {ran_for:.1f} s; restarting in {delay:.1f} s")
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._stopping.wait(), delay)
            if self._stopping.is_set():
                return
            child.restarts += 1
            await self._start(child)

    async def start(self) -> None:
        """Start every child in order (the hub first, and wait for it to accept)."""
        for child in self.children.values():
            await self._start(child)
            self._tasks.append(asyncio.create_task(self._supervise(child)))
            if child.spec.ready_endpoint:
                await self._wait_ready(child.spec.ready_endpoint)

    async def stop(self) -> dict[str, int | None]:
        """Services first, the hub last; returns each child's final exit status."""
        self._stopping.set()
        ordered = list(self.children.values())
        services = [c for c in ordered if not c.spec.ready_endpoint]
        hubs = [c for c in ordered if c.spec.ready_endpoint]
        for group in (services, hubs):
            await self._terminate(group)
        await asyncio.gather(*self._tasks, return_exceptions=True)
        # asyncio closes a finished child's pipe transports in a callback of the next loop
        # iterations; let them run so nothing is left for the garbage collector to close
        await asyncio.sleep(0.05)
        return {c.spec.name: (c.process.returncode if c.process else None) for c in ordered}

    async def _terminate(self, group: list[ChildState]) -> None:
        running = [c for c in group if c.process and c.process.returncode is None]
        for child in running:
            with contextlib.suppress(ProcessLookupError):
                child.process.send_signal(signal.SIGTERM)  # type: ignore[union-attr]
        waits = [asyncio.create_task(_exited(c.process)) for c in running]  # type: ignore[arg-type]
        if not waits:
            return
        _, pending = await asyncio.wait(waits, timeout=self.grace_s)
        if pending:
            for child in running:
                if child.process and child.process.returncode is None:
                    self.say("up", f"{child.spec.name} ignored SIGTERM for {self.grace_s:.0f} s; killing it")
                    with contextlib.suppress(ProcessLookupError):
                        child.process.kill()
            await asyncio.gather(*pending, return_exceptions=True)

    async def run_until_signalled(self) -> int:
        loop = asyncio.get_running_loop()
        stop = asyncio.Event()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        try:
            await self.start()
            self.say("up", f"running {', '.join(self.children)}; Ctrl-C to stop")
            fatal = asyncio.ensure_future(self.wait_fatal())
            stopped = asyncio.ensure_future(stop.wait())
            await asyncio.wait({fatal, stopped}, return_when=asyncio.FIRST_COMPLETED)
            fatal.cancel()
            stopped.cancel()
        finally:
            self.say("up", "stopping")
            codes = await self.stop()
        if self.fatal is not None:
            self.say("up", f"stopped: {self.fatal}")
            return EXIT_CONFIG
        unclean = {n: c for n, c in codes.items() if c is not None and c not in CLEAN_EXIT}
        if unclean:
            self.say("up", f"stopped; unclean exits: {unclean}")
            return 1
        self.say("up", "stopped cleanly")
        return 0
