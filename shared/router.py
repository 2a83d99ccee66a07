"""The local hub: zenoh-python opened in router mode (no zenohd is packaged in the registries).

Every service connects to it and also listens on an OS-picked loopback port, so after the hub
introduces them (gossip) peers talk to each other directly and the hub is not a bottleneck.
"""

from __future__ import annotations

import logging
import signal
import socket
import threading
import time
from urllib.parse import urlparse

from shared.config import DEFAULT_HUB, ZenohSettings

log = logging.getLogger("causalnav.router")


def router_settings(listen: list[str] | None = None) -> ZenohSettings:
    return ZenohSettings(mode="router", listen=listen or [DEFAULT_HUB], connect=[])


def endpoint_address(endpoint: str) -> tuple[str, int]:
    """'tcp/127.0.0.1:7447' → ('127.0.0.1', 7447)."""
    proto, _, rest = endpoint.partition("/")
    if proto not in ("tcp", "udp", "tls", "quic") or not rest:
        raise ValueError(f"not a Zenoh endpoint: {endpoint!r}")
    parsed = urlparse(f"//{rest.split('#')[0]}")
    if parsed.hostname is None or parsed.port is None:
        raise ValueError(f"endpoint {endpoint!r} has no host:port")
    return parsed.hostname, parsed.port


def wait_for_port(endpoint: str, timeout: float = 10.0) -> bool:
    host, port = endpoint_address(endpoint)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return True
        except OSError:
            time.sleep(0.05)
    return False


def run_router(listen: list[str] | None = None, settings: ZenohSettings | None = None) -> None:
    """Serve until SIGINT/SIGTERM, then close the session cleanly. `settings`: the whole
    configuration instead (the secure mode's: TLS and access control, `shared/secure.py`)."""
    import zenoh

    settings = settings or router_settings(listen)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    session = zenoh.open(settings.to_zenoh())
    log.info("router %s listening on %s", session.zid(), ", ".join(settings.listen))
    print(f"causalnav router listening on {', '.join(settings.listen)}", flush=True)
    try:
        stop.wait()
    finally:
        session.close()
