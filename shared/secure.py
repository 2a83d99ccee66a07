"""The bus's secure mode: Zenoh's mutual TLS on every link and its access control on the
router, subjects by the common name of their certificate (`shared/certs.py`).

On one machine the default stays loopback only, every process trusted (the host is the
boundary). A robot on a network runs secure (`causalnav up --secure CERTS`): every process is
a client of the router over `tls/...` with its own certificate (no peer-to-peer links, which
would bypass the router's rules), and the router lets each identity do only what it must:

* everyone may subscribe to, query and receive `causalnav/**`, and liveliness-query it;
* a service puts only in its own namespace, `causalnav/<robot>/<service>/**` (so only control
  puts `control/cmd`, only the planner its trajectories, only retrieval the goals), declares only
  its own liveliness token, and answers queries there (the graph's snapshot);
* the simulator (or a robot driver under its identity) puts the sensors, the map and
  `causalnav/sim/**`;
* anyone with a certificate may engage an e-stop (`control/estop`): stopping is never refused;
  only the operator puts `causalnav/<robot>/operator/**`, where the e-stop is released, and
  `causalnav/sim/episode/**` (a harness);
* the tool identity (monitor, status) reads only.

Everything else is denied (`default_permission: deny`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from shared.certs import OPERATOR, ROUTER, TOOL, identity
from shared.config import ZenohSettings
from shared.keys import SERVICES

EVERYONE = "everyone"
_READ_MESSAGES = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query", "query"]
# what the router may pass on to an authenticated process: data, answers, and the declarations
# that tell a publisher it has subscribers and a watcher that a service is alive
_RECEIVE_MESSAGES = ["put", "delete", "reply", "query", "declare_subscriber", "declare_queryable", "liveliness_token",
                     "declare_liveliness_subscriber", "liveliness_query"]


def tls_settings(certs: Path, name: str, root_only: bool = False) -> dict[str, Any]:
    """The Zenoh config paths of a process's TLS: the deployment's CA, and its own key pair
    (for the router's listener and for connecting: mutual TLS)."""
    certs = Path(certs).resolve()
    out: dict[str, Any] = {"transport/link/tls/root_ca_certificate": str(certs / "ca.pem"),
                           "transport/link/tls/enable_mtls": True}
    if not root_only:
        key, cert = str(certs / f"{name}.key"), str(certs / f"{name}.pem")
        out.update({"transport/link/tls/listen_private_key": key, "transport/link/tls/listen_certificate": cert,
                    "transport/link/tls/connect_private_key": key, "transport/link/tls/connect_certificate": cert})
    return out


def access_control() -> dict[str, Any]:
    """The router's `access_control` section."""
    def rule(rule_id: str, messages: list[str], key_exprs: list[str], flows: list[str] | None = None) -> dict[str, Any]:
        return {"id": rule_id, "permission": "allow", "flows": flows or ["ingress"], "messages": messages,
                "key_exprs": key_exprs}

    rules = [
        rule("read", _READ_MESSAGES, ["causalnav/**"]),
        rule("receive", _RECEIVE_MESSAGES, ["causalnav/**"], flows=["egress"]),
        rule("engage-estop", ["put"], ["causalnav/*/control/estop"]),
        rule("operator", ["put", "delete"], ["causalnav/*/operator/**", "causalnav/sim/episode/**"]),
        rule("sim", ["put", "delete"], ["causalnav/*/sensors/**", "causalnav/*/map/**", "causalnav/sim/**"]),
    ]
    for service in SERVICES:
        rules.append(rule(f"own-{service}", ["put", "delete", "declare_queryable", "reply"],
                          [f"causalnav/*/{service}/**"]))
        rules.append(rule(f"alive-{service}", ["liveliness_token"], [f"causalnav/*/alive/{service}"]))
    people = [identity(s) for s in SERVICES] + [OPERATOR, TOOL]
    subjects = [{"id": EVERYONE, "cert_common_names": people},
                {"id": "operator", "cert_common_names": [OPERATOR]},
                *({"id": service, "cert_common_names": [identity(service)]} for service in SERVICES)]
    policies = [{"id": "read", "rules": ["read", "receive"], "subjects": [EVERYONE]},
                {"id": "engage-estop", "rules": ["engage-estop"], "subjects": [EVERYONE]},
                {"id": "operator", "rules": ["operator"], "subjects": ["operator"]},
                {"id": "sim-world", "rules": ["sim"], "subjects": ["sim"]},
                *({"id": f"own-{service}", "rules": [f"own-{service}", f"alive-{service}"], "subjects": [service]}
                  for service in SERVICES)]
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def router_zenoh(certs: Path, listen: list[str]) -> ZenohSettings:
    """The router of the secure mode: TLS listeners only, mutual TLS, the access control."""
    for endpoint in listen:
        if not endpoint.startswith("tls/"):
            raise ValueError(f"the secure router listens on tls/ endpoints only, not {endpoint!r}")
    return ZenohSettings(mode="router", listen=list(listen), connect=[], gossip=False,
                         extra={**tls_settings(certs, ROUTER), "access_control": access_control()})


def zenohd_config(certs: str, listen: list[str]) -> dict[str, Any]:
    """The same router as a configuration file for the official `zenohd` (compose's router
    container), the certificates under `certs` as the container sees them."""
    tls = {path.rsplit("/", 1)[1]: value for path, value in tls_settings(Path(certs), ROUTER).items()}
    return {"mode": "router", "listen": {"endpoints": list(listen)}, "connect": {"endpoints": []},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
            "transport": {"link": {"tls": tls}}, "access_control": access_control()}


def client_zenoh(certs: Path, name: str, router: list[str]) -> ZenohSettings:
    """A process of the secure mode: a client of the router over TLS under identity `name`."""
    return ZenohSettings(mode="client", listen=[], connect=list(router), gossip=False, extra=tls_settings(certs, name))


def client_env(certs: Path, name: str, router: list[str]) -> dict[str, str]:
    """The same as the CAUSALNAV_ZENOH__* environment a service reads (`shared/config.py`)."""
    import json

    settings = client_zenoh(certs, name, router)
    return {"CAUSALNAV_ZENOH__MODE": settings.mode, "CAUSALNAV_ZENOH__LISTEN": json.dumps(settings.listen),
            "CAUSALNAV_ZENOH__CONNECT": json.dumps(settings.connect), "CAUSALNAV_ZENOH__GOSSIP": "false",
            "CAUSALNAV_ZENOH__EXTRA": json.dumps(settings.extra)}
