"""Retrieval driven end to end by the chat backend against a real OpenAI-compatible server on
loopback: one request per level with the level's candidate ids, the answer used; and when the
server fails mid-query, the embedded scorer answers and the answer says it was degraded."""

from __future__ import annotations

import json

import pytest

from services.retrieval.core import Retriever
from shared.llm import EmbeddedModel
from shared.llm_chat import ChatModel, LLMSettings
from tests.shared.openai_stub import running_stub


@pytest.fixture(scope="module")
def embedded() -> EmbeddedModel:
    return EmbeddedModel()


def chat(stub, embedded, timeout_s: float = 5.0) -> ChatModel:
    return ChatModel(LLMSettings(backend="llamacpp", model="stub", base_url=stub.base_url, timeout_s=timeout_s), embedded)


async def test_each_level_is_one_request_restricted_to_its_candidates(view, embedded):
    with running_stub("ok") as stub:
        model = chat(stub, embedded)
        try:
            answer = await Retriever().query(view, "where is the library", model, k=3)
        finally:
            await model.aclose()
    assert answer.backend == "llamacpp:stub" and not answer.degraded and answer.hits
    # one request reads the instruction, then one a level
    assert answer.calls == len(stub.bodies()) == len(answer.levels) + 1 and len(stub.bodies_of("spatial_query")) == 1
    for body, level in zip(stub.bodies_of("scores"), answer.levels, strict=True):
        ids = body["response_format"]["json_schema"]["schema"]["properties"]["scores"]["items"]["properties"]["id"]["enum"]
        assert len(ids) == level.candidates
        user = json.loads(body["messages"][-1]["content"])
        assert user["goal"] == "where is the library" and {c["id"] for c in user["candidates"]} == set(ids)
    assert answer.prompt_tokens > 0


async def test_a_failing_server_degrades_to_the_embedded_scorer_and_says_so(view, embedded):
    for mode in ("500", "garbage", "slow"):
        with running_stub(mode, slow_s=2.0) as stub:
            model = chat(stub, embedded, timeout_s=0.3)
            try:
                answer = await Retriever().query(view, "the library", model, k=3)
            finally:
                await model.aclose()
        assert answer.degraded and answer.reasons, mode
        assert answer.hits and answer.hits[0].label == "Library", mode  # the embedded scorer's answer
        assert all(level.degraded for level in answer.levels)
