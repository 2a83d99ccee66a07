"""The API fuzzed by schemathesis, live (uvicorn on a loopback port), from its own OpenAPI
document: every operation, with and without the token, valid requests and invalid ones. No
answer may be a server error or break the schema the document promises.

Meanwhile two recording chat servers listen on loopback: one is the `local` profile the
operator configured (its key in LOCAL_KEY), the other is configured nowhere. Whatever the
requests say, nothing reaches the unconfigured one, and the configured one gets only its own
key: never OPENAI_API_KEY, never the API's token, though both are in the environment."""

from __future__ import annotations

import socket
import threading
import time
from collections import Counter

import pytest

schemathesis = pytest.importorskip("schemathesis")
from hypothesis import HealthCheck, Phase, given, settings  # noqa: E402
from hypothesis.errors import Unsatisfiable  # noqa: E402

from services.retrieval.api import ApiLimits, create_app  # noqa: E402
from services.retrieval.core import GraphView  # noqa: E402
from services.retrieval.live import map_layers  # noqa: E402
from shared.llm_chat import LLMClients, LLMProfiles, LLMSettings  # noqa: E402
from shared.world import load_world  # noqa: E402
from tests.services.retrieval.test_api import TOKEN, FakeBackend  # noqa: E402
from tests.shared.openai_stub import running_stub  # noqa: E402
from tests.town import TOWN, town_graph, write_town  # noqa: E402

LOCAL_KEY = "key-for-the-local-profile-only"
OPENAI_KEY = "sk-this-must-never-leave-the-host"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def serve(app) -> tuple[object, str]:
    import uvicorn

    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="error", lifespan="off"))
    threading.Thread(target=server.run, daemon=True).start()
    deadline = time.monotonic() + 20
    while not server.started:
        assert time.monotonic() < deadline, "the API did not start"
        time.sleep(0.05)
    return server, f"http://127.0.0.1:{port}"


def fuzz(base: str, examples: int) -> tuple[int, Counter, list[str]]:
    """Every operation of the document at `base`, `examples` cases per operation, generation
    mode and token or none; (cases run, statuses seen, failures)."""
    schema = schemathesis.openapi.from_url(f"{base}/openapi.json")
    statuses: Counter = Counter()
    failures: list[str] = []
    runs = [0]
    def cases_of(operation, mode, headers):
        @given(case=operation.as_strategy(generation_mode=mode))
        @settings(max_examples=examples, deadline=None, database=None, derandomize=True,
                  suppress_health_check=list(HealthCheck), phases=[Phase.explicit, Phase.generate])
        def run(case):
            runs[0] += 1
            try:
                response = case.call_and_validate(headers=headers, timeout=30)
            except Exception as exc:  # every failure, not only the first: the test says all
                failures.append(f"{operation.label} ({mode.value}, token {bool(headers)}): "
                                f"{type(exc).__name__}: {str(exc)[:300]}")
                return
            statuses[response.status_code] += 1

        try:
            run()
        except Unsatisfiable:
            pass  # an operation with nothing to get wrong (no parameters, no body): no negative cases

    for result in schema.get_all_operations():
        operation = result.ok()
        for mode in (schemathesis.GenerationMode.POSITIVE, schemathesis.GenerationMode.NEGATIVE):
            for headers in ({"Authorization": f"Bearer {TOKEN}"}, {}):
                cases_of(operation, mode, headers)
    return runs[0], statuses, failures


@pytest.fixture
def live_api(tmp_path, monkeypatch):
    monkeypatch.setenv("LOCAL_KEY", LOCAL_KEY)
    monkeypatch.setenv("OPENAI_API_KEY", OPENAI_KEY)
    monkeypatch.setenv("CAUSALNAV_RETRIEVAL__API_TOKEN", TOKEN)
    nodes, edges = town_graph(tmp_path)
    with running_stub("ok", lifetime_s=900) as configured, running_stub("ok", lifetime_s=900) as nowhere:
        backend = FakeBackend(GraphView(nodes, edges))
        # a service in its steady state: the map loaded, the graph service up (its 503s are
        # documented, and tested elsewhere; a fuzzer counts any 5xx as a failure)
        backend.layers = map_layers(load_world(write_town(tmp_path), origin=TOWN, synthetic_density=0))
        backend.llm = LLMProfiles(profiles={"local": LLMSettings(backend="vllm", model="stub", base_url=configured.base_url,
                                                                  api_key_env="LOCAL_KEY", timeout_s=5.0)})
        backend.models = LLMClients(backend.llm, backend.embedded)
        server, base = serve(create_app(backend, ApiLimits(live_max_s=0.5, live_idle_s=2.0)))
        try:
            yield base, backend, configured, nowhere
        finally:
            server.should_exit = True


def held_to_the_profiles(configured, nowhere) -> None:
    assert nowhere.requests == [], nowhere.requests[:3]
    for request in configured.requests:
        assert request["path"] == "/v1/chat/completions" and request.get("method", "POST") == "POST", request["path"]
        assert request["headers"].get("authorization") == f"Bearer {LOCAL_KEY}"
        text = repr(request)
        assert OPENAI_KEY not in text and TOKEN not in text


def test_the_fuzzed_api_never_fails_nor_breaks_its_schema_nor_reaches_beyond_its_profiles(live_api):
    base, backend, configured, nowhere = live_api
    cases, statuses, failures = fuzz(base, examples=40)
    print(f"schemathesis: {cases} cases, statuses {dict(sorted(statuses.items()))}, "
          f"{len(configured.requests)} requests to the configured chat server, {len(nowhere.requests)} elsewhere")
    assert cases >= 1000, cases
    assert not failures, f"{len(failures)} of {cases} cases failed:\n" + "\n".join(failures[:20])
    assert not any(status >= 500 for status in statuses), statuses
    assert statuses[401] > 0 and statuses[422] > 0 and statuses[200] > 0, statuses  # it went everywhere
    held_to_the_profiles(configured, nowhere)


@pytest.mark.slow
@pytest.mark.timeout(3600)
def test_ten_thousand_fuzzed_cases(live_api):
    base, backend, configured, nowhere = live_api
    cases, statuses, failures = fuzz(base, examples=400)
    print(f"schemathesis: {cases} cases, statuses {dict(sorted(statuses.items()))}")
    assert cases >= 10_000, cases
    assert not failures, f"{len(failures)} of {cases} cases failed:\n" + "\n".join(failures[:20])
    held_to_the_profiles(configured, nowhere)
