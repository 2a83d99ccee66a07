"""The docker compose deployment, checked without docker: its structure, and that every
CAUSALNAV_* variable it sets is a real settings field that takes effect."""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import json
import re
from pathlib import Path
from typing import Any

import pytest
import yaml
from pydantic import BaseModel, SecretStr

from shared.config import ServiceSettings, load_settings
from shared.keys import SERVICES, KeySpace
from shared.launcher import DEFAULT_SERVICES

REPO = Path(__file__).resolve().parents[2]
COMPOSE_DIR = REPO / "compose"
COMPOSE_FILE = COMPOSE_DIR / "docker-compose.yml"
ROUTER = "router"
ROUTER_IMAGE = "eclipse/zenoh"
ENV_PREFIX = "CAUSALNAV_"


@pytest.fixture(scope="module")
def compose() -> dict[str, Any]:
    data = yaml.safe_load(COMPOSE_FILE.read_text())
    assert isinstance(data, dict) and isinstance(data.get("services"), dict)
    return data


@pytest.fixture(scope="module")
def services(compose: dict[str, Any]) -> dict[str, dict[str, Any]]:
    return compose["services"]


def environment(service: dict[str, Any]) -> dict[str, str]:
    """A service's environment as a mapping (compose allows a list of KEY=VALUE too), with
    `${VAR:-default}` read as compose reads it when VAR is unset."""
    env = service.get("environment") or {}
    if isinstance(env, list):
        env = dict(item.split("=", 1) for item in env)
    return {str(k): re.sub(r"\$\{\w+:-([^}]*)\}", r"\1", str(v)) for k, v in env.items()}


def command(service: dict[str, Any]) -> list[str]:
    cmd = service.get("command")
    return cmd.split() if isinstance(cmd, str) else [str(c) for c in cmd or []]


def router_listen_endpoints(router: dict[str, Any]) -> list[str]:
    args = command(router)
    endpoints = []
    for i, arg in enumerate(args):
        if arg in ("-l", "--listen") and i + 1 < len(args):
            endpoints.append(args[i + 1])
        elif arg.startswith("--listen="):
            endpoints.append(arg.split("=", 1)[1])
    return endpoints


def split_endpoint(endpoint: str) -> tuple[str, str, int]:
    """'tcp/host:7447' -> ('tcp', 'host', 7447); IPv6 hosts in brackets."""
    match = re.fullmatch(r"(\w+)/(\[[^\]]*\]|[^:/\[\]]+):(\d+)", endpoint)
    assert match, f"not a zenoh endpoint: {endpoint!r}"
    return match.group(1), match.group(2), int(match.group(3))


def settings_class(name: str) -> type[ServiceSettings]:
    """The settings class a service loads: the one in services/<name>/config.py, if any."""
    if importlib.util.find_spec(f"services.{name}.config") is None:
        return ServiceSettings
    module = importlib.import_module(f"services.{name}.config")
    found = [
        obj
        for _, obj in inspect.getmembers(module, inspect.isclass)
        if issubclass(obj, ServiceSettings) and obj.__module__ == module.__name__
    ]
    assert len(found) == 1, (
        f"services/{name}/config.py should define one settings class, has {found}"
    )
    return found[0]


def field_path(cls: type[BaseModel], env_name: str) -> list[str] | None:
    """The settings attribute path an env variable sets (CAUSALNAV_A__B -> ['a', 'b']), or
    None when no such field exists (the settings ignore unknown variables silently)."""
    if not env_name.startswith(ENV_PREFIX):
        return None
    parts = env_name[len(ENV_PREFIX) :].lower().split("__")
    model: Any = cls
    for i, part in enumerate(parts):
        if (
            not (inspect.isclass(model) and issubclass(model, BaseModel))
            or part not in model.model_fields
        ):
            return None
        annotation = model.model_fields[part].annotation
        model = annotation if i + 1 < len(parts) else None
    return parts


def expected_value(raw: str) -> Any:
    try:
        return json.loads(raw)
    except json.JSONDecodeError:
        return raw


def resolve(obj: Any, path: list[str]) -> Any:
    for part in path:
        obj = getattr(obj, part)
    return obj


def clear_causalnav_env(monkeypatch: pytest.MonkeyPatch) -> None:
    import os

    for key in list(os.environ):
        if key.upper().startswith(ENV_PREFIX):
            monkeypatch.delenv(key)


# -- structure -------------------------------------------------------------------------------


def test_every_service_has_a_container(services: dict[str, Any]) -> None:
    missing = [name for name in SERVICES if name not in services]
    assert not missing, f"services without a container: {missing}"
    assert set(services) == {ROUTER, *SERVICES}, (
        f"unexpected containers: {set(services) - {ROUTER, *SERVICES}}"
    )


def test_shared_parts_come_from_one_anchor(compose: dict[str, Any]) -> None:
    text = COMPOSE_FILE.read_text()
    assert "x-causalnav-service" in compose
    assert "&causalnav-service" in text
    assert text.count("<<: *causalnav-service") == len(SERVICES)


def test_router_is_the_official_zenohd_image(services: dict[str, Any]) -> None:
    router = services[ROUTER]
    image = router.get("image", "")
    repo, _, tag = image.partition(":")
    assert repo == ROUTER_IMAGE, f"router image is {image!r}"
    assert "build" not in router
    # the router speaks the same protocol release as the Python package (eclipse-zenoh>=1.10,<2)
    major, minor, *_ = (int(x) for x in tag.split("."))
    assert (major, minor) >= (1, 10) and major < 2, f"router tag {tag!r}"


def test_router_listens_on_7447_without_multicast(services: dict[str, Any]) -> None:
    router = services[ROUTER]
    endpoints = router_listen_endpoints(router)
    assert endpoints, f"router command {command(router)} has no --listen"
    assert any(split_endpoint(e)[::2] == ("tcp", 7447) for e in endpoints), endpoints
    assert "--no-multicast-scouting" in command(router)
    assert "ports" not in router, "the router stays inside the compose network"


def test_services_connect_to_the_router(services: dict[str, Any]) -> None:
    listening = {split_endpoint(e)[::2] for e in router_listen_endpoints(services[ROUTER])}
    for name in SERVICES:
        env = environment(services[name])
        assert "CAUSALNAV_ZENOH__CONNECT" in env, f"{name} has no CAUSALNAV_ZENOH__CONNECT"
        connect = json.loads(env["CAUSALNAV_ZENOH__CONNECT"])
        assert isinstance(connect, list) and connect, f"{name}: connect must be a JSON list"
        for endpoint in connect:
            proto, host, port = split_endpoint(endpoint)
            assert host == ROUTER, f"{name} connects to {endpoint}, not to the router service"
            assert (proto, port) in listening, (
                f"{name} connects to {endpoint}; router listens on {listening}"
            )
        listen = json.loads(env["CAUSALNAV_ZENOH__LISTEN"])
        assert listen and all(split_endpoint(e)[1] in ("0.0.0.0", "[::]") for e in listen), (
            f"{name} must listen inside the compose network to mesh, listens on {listen}"
        )
        assert ROUTER in (services[name].get("depends_on") or []), (
            f"{name} does not depend on the router"
        )
        assert services[name].get("restart") == "unless-stopped", name


def test_each_service_runs_its_own_module(services: dict[str, Any]) -> None:
    for name in SERVICES:
        assert command(services[name]) == ["python", "-m", f"services.{name}"], name
        assert (REPO / "services" / name / "__main__.py").is_file(), (
            f"services/{name}/__main__.py is missing"
        )


def test_sim_is_a_profile_and_the_rest_start_by_default(services: dict[str, Any]) -> None:
    # the same split as `causalnav up` (sim only with --sim)
    assert services["sim"].get("profiles") == ["sim"]
    for name in DEFAULT_SERVICES:
        assert not services[name].get("profiles"), f"{name} should start without a profile"
    assert not services[ROUTER].get("profiles")


def test_all_services_build_from_the_one_dockerfile(services: dict[str, Any]) -> None:
    builds = set()
    for name in SERVICES:
        build = services[name].get("build")
        assert isinstance(build, dict), f"{name} is not built from the Dockerfile"
        context = (COMPOSE_DIR / build["context"]).resolve()
        builds.add((context, (context / build.get("dockerfile", "Dockerfile")).resolve()))
    assert len(builds) == 1, f"services build from different places: {builds}"
    ((context, dockerfile),) = builds
    assert context == REPO, f"build context is {context}, not the repository root"
    assert dockerfile == COMPOSE_DIR / "Dockerfile" and dockerfile.is_file()


def test_retrieval_publishes_its_http_port_on_loopback(services: dict[str, Any]) -> None:
    retrieval = services["retrieval"]
    env = environment(retrieval)
    port = int(env["CAUSALNAV_RETRIEVAL__HTTP_PORT"])
    assert env["CAUSALNAV_RETRIEVAL__HTTP_HOST"] == "0.0.0.0"
    mappings = [str(p).rsplit(":", 2) for p in retrieval.get("ports", [])]
    assert mappings, "retrieval publishes no port"
    containers = {int(m[-1]) for m in mappings}
    assert port in containers, f"HTTP port {port} is not the container side of {retrieval['ports']}"
    for mapping in mappings:
        assert len(mapping) == 3 and mapping[0] == "127.0.0.1", (
            f"{mapping} is not published on host loopback"
        )
    others = [n for n in SERVICES if n != "retrieval" and services[n].get("ports")]
    assert not others, f"only retrieval publishes ports, also: {others}"


def test_retrieval_healthcheck_hits_healthz_with_python(services: dict[str, Any]) -> None:
    port = environment(services["retrieval"])["CAUSALNAV_RETRIEVAL__HTTP_PORT"]
    test = services["retrieval"]["healthcheck"]["test"]
    assert test[:2] == ["CMD", "python"], test
    assert f"http://127.0.0.1:{port}/healthz" in " ".join(test)
    assert "curl" not in " ".join(test) and "wget" not in " ".join(test)


# -- the environment is real settings --------------------------------------------------------


def test_field_path_rejects_unknown_variables() -> None:
    from services.retrieval.config import RetrievalSettings

    assert field_path(RetrievalSettings, "CAUSALNAV_RETRIEVAL__HTTP_PORT") == [
        "retrieval",
        "http_port",
    ]
    assert field_path(RetrievalSettings, "CAUSALNAV_RETRIEVAL__HTTP_PROT") is None
    assert field_path(RetrievalSettings, "CAUSALNAV_ZENOH_CONNECT") is None
    assert field_path(RetrievalSettings, "CAUSALNAV_ROBOT__ID") is None
    assert field_path(ServiceSettings, "CAUSALNAV_RETRIEVAL__HTTP_PORT") is None


@pytest.mark.parametrize("name", SERVICES)
def test_every_causalnav_variable_is_a_settings_field(
    name: str, services: dict[str, Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    cls = settings_class(name)
    env = {k: v for k, v in environment(services[name]).items() if k.upper().startswith(ENV_PREFIX)}
    assert env, f"{name} sets no CAUSALNAV_ variable"
    unknown = [k for k in env if field_path(cls, k) is None]
    assert not unknown, f"{name}: {unknown} match no field of {cls.__name__}"

    clear_causalnav_env(monkeypatch)
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    settings = load_settings(cls)
    for key, value in env.items():
        path = field_path(cls, key)
        assert path is not None
        actual = resolve(settings, path)
        actual = str(actual) if isinstance(actual, Path) else actual  # a path setting reads back as a Path
        actual = actual.get_secret_value() if isinstance(actual, SecretStr) else actual
        if value == "" and actual is None:
            continue  # a variable compose passes through unset: the setting keeps its default
        assert actual == expected_value(value), (
            f"{name}: {key}={value!r} did not take effect"
        )

    assert settings.zenoh.connect == ["tcp/router:7447"]
    assert settings.zenoh.listen == ["tcp/0.0.0.0:0"]
    assert settings.zenoh.multicast_scouting is False
    assert settings.robot == env["CAUSALNAV_ROBOT"]
    KeySpace(settings.robot)  # a robot id the key space accepts (one plain key segment)


def test_retrieval_settings_from_compose(
    services: dict[str, Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    from services.retrieval.config import RetrievalSettings

    assert settings_class("retrieval") is RetrievalSettings
    clear_causalnav_env(monkeypatch)
    for key, value in environment(services["retrieval"]).items():
        monkeypatch.setenv(key, value)
    settings = load_settings(RetrievalSettings)
    assert settings.retrieval.http_port == 8080
    assert settings.retrieval.http_host == "0.0.0.0"
    assert settings.zenoh.connect == ["tcp/router:7447"]


# -- the image -------------------------------------------------------------------------------


def dockerfile_instructions() -> list[tuple[str, str]]:
    text = (COMPOSE_DIR / "Dockerfile").read_text().replace("\\\n", " ")
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            word, _, rest = line.partition(" ")
            out.append((word.upper(), rest.strip()))
    return out


def test_dockerfile() -> None:
    steps = dockerfile_instructions()
    assert steps[0] == ("FROM", "python:3.11-slim")
    runs = " ".join(rest for word, rest in steps if word == "RUN")
    assert "libusb-1.0-0" in runs
    installs = re.findall(r"pip install ([^&;]+)", runs)
    assert installs, "the project is not pip-installed"
    for args in installs:
        assert "-e" not in args.split() and "--editable" not in args and "[dev]" not in args, args

    copied = [src for word, rest in steps if word == "COPY" for src in rest.split()[:-1]]
    for needed in ("pyproject.toml", "README.md", "shared/", "services/", "bench/"):
        assert needed in copied, f"the Dockerfile does not copy {needed}"
    for src in copied:
        assert (REPO / src).exists(), f"COPY {src}: no such path in the build context"

    users = [rest for word, rest in steps if word == "USER"]
    assert users and users[-1] not in ("root", "0"), "the image must not run as root"
    assert steps[-1] == ("CMD", '["causalnav", "--help"]')


def test_dockerignore_keeps_the_sources() -> None:
    patterns = {
        line.strip().rstrip("/")
        for line in (REPO / ".dockerignore").read_text().splitlines()
        if line.strip() and not line.startswith("#")
    }
    assert ".venv" in patterns and ".git" in patterns
    for needed in ("pyproject.toml", "README.md", "shared", "services", "bench", "*", "**"):
        assert needed not in patterns, f".dockerignore drops {needed}"


def test_the_graph_store_lives_on_a_named_volume(compose: dict[str, Any], services: dict[str, Any]) -> None:
    graph = services["graph"]
    store = graph["environment"]["CAUSALNAV_GRAPH__STORE"]
    (mount,) = graph["volumes"]
    volume, target = mount.split(":")
    assert store.startswith(target + "/") and volume in compose["volumes"]
    assert graph["environment"]["CAUSALNAV_ROBOT"] == "r1"  # the shared environment is merged in, not replaced


def test_the_retrieval_api_needs_a_token_from_the_host(services: dict[str, Any]) -> None:
    token = services["retrieval"]["environment"]["CAUSALNAV_RETRIEVAL__API_TOKEN"]
    # compose interpolation with ":?": `docker compose up` stops with this message when it is unset
    assert token.startswith("${CAUSALNAV_API_TOKEN:?") and token.endswith("}")


def test_services_run_on_the_wall_clock_unless_told_the_simulator_is_in(services):
    for name, service in services.items():
        if name == "router":
            continue
        raw = (service.get("environment") or {}).get("CAUSALNAV_CLOCK__SOURCE")
        assert raw == "${CAUSALNAV_CLOCK__SOURCE:-wall}", name  # sim with CAUSALNAV_CLOCK__SOURCE=sim


def test_the_secure_override_makes_every_service_a_tls_client_under_its_own_certificate(tmp_path) -> None:
    """compose/docker-compose.secure.yml is what `causalnav up --secure` runs, in containers:
    each service's Zenoh settings are `shared.secure.client_env` for its identity, the router
    zenohd on the configuration `causalnav certs --mount /certs` writes."""
    import json as _json
    import subprocess
    import sys

    from shared.certs import identity
    from shared.keys import SERVICES
    from shared.secure import access_control, client_env

    secure = yaml.safe_load((COMPOSE_DIR / "docker-compose.secure.yml").read_text())["services"]
    assert secure["router"]["command"] == ["-c", "/certs/zenohd.json5"]
    for service in SERVICES:
        assert secure[service]["environment"] == client_env(Path("/certs"), identity(service), ["tls/router:7447"]), service
        assert secure[service]["volumes"] == ["${CAUSALNAV_CERTS:-./certs}:/certs:ro"]
    written = subprocess.run([sys.executable, "-m", "shared.cli", "certs", str(tmp_path), "--host", "router",
                              "--mount", "/certs"], capture_output=True, text=True, timeout=60)
    assert written.returncode == 0, written.stderr
    config = _json.loads((tmp_path / "zenohd.json5").read_text())
    assert config["listen"]["endpoints"] == ["tls/[::]:7447"] and config["scouting"]["multicast"]["enabled"] is False
    assert config["transport"]["link"]["tls"]["enable_mtls"] is True
    assert config["transport"]["link"]["tls"]["listen_certificate"] == "/certs/causalnav-router.pem"
    assert config["access_control"] == access_control() and config["access_control"]["default_permission"] == "deny"
    assert oct((tmp_path / "ca.key").stat().st_mode & 0o777) == "0o600"
