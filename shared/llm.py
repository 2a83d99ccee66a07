"""The language-model interface every service uses, and its embedded default.

The graph asks it to describe a cluster of objects (`summarize_cluster`); retrieval asks it to
score the candidates of one level of the graph for a query (`score`: one call per level,
answers restricted to the candidate ids). Behind the interface sit either the embedded default, which runs on a
fresh machine with no server and no key, or a chat model (GPT-4o, or a local Ollama / vLLM /
llama.cpp server). Callers never depend on which: they hand over structured facts (a
`ClusterBrief`, never a free-form prompt with labels pasted into it) and get text back.

The embedded default is not a language model and says so (`is_llm = False`): its cluster
summary is extractive — the members' labels counted, most frequent first, and the nearest
building — written by `extractive_summary`, which is also what the graph shows until (and
unless) a chat model's summary arrives.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from shared.embedding import Embedder, default_embedder
from shared.spatial_phrases import SpatialQuery, parse_spatial

NUMBER_WORDS = ("no", "a", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten")
IRREGULAR_PLURALS = {"person": "people", "man": "men", "woman": "women", "child": "children", "bus": "buses"}


@dataclass(frozen=True)
class ClusterBrief:
    """What a summary may say about a cluster: the labels of the objects under it with their
    counts (most frequent first), and the building nearest to its centre."""

    level: int
    label_counts: tuple[tuple[str, int], ...]
    building: str | None = None
    building_distance_m: float | None = None


@dataclass(frozen=True)
class Candidate:
    """One node offered for a query: its id (the only thing an answer may name) and what it is,
    in words ("post box, mailbox; by Kaisa-talo")."""

    id: str
    text: str


@dataclass
class Scores:
    """A backend's relevance of each candidate to the query, in [0, 1] (every candidate has
    one; 0 where the answer left it out). `degraded`: the backend failed (timeout, HTTP
    error, an answer that did not parse or named no candidate) and the embedded scorer
    answered instead; `reason` says why."""

    scores: dict[str, float]
    backend: str
    degraded: bool = False
    reason: str = ""
    prompt_tokens: int = 0
    calls: int = 1
    extra: dict[str, float] = field(default_factory=dict)


@dataclass
class ParsedInstruction:
    query: SpatialQuery
    reason: str = ""  # why the rules answered instead of the model ("" when nothing went wrong)
    calls: int = 1
    prompt_tokens: int = 0


class LanguageModel(ABC):
    """One backend. `name` identifies it in answers and health ("embedded-extractive",
    "gpt-4o", "ollama:llama3.1", ...)."""

    name: str
    is_llm: bool

    @abstractmethod
    async def summarize_cluster(self, brief: ClusterBrief) -> str:
        """A short noun phrase describing the cluster ("three benches and a trash can by
        Kaisa-talo")."""

    @abstractmethod
    async def score(self, query: str, candidates: Sequence[Candidate]) -> Scores:
        """How well each candidate answers the query, in one call."""

    async def parse_spatial(self, text: str) -> ParsedInstruction:
        """The instruction's target, relations to anchors and transit route. Here: the rules."""
        return ParsedInstruction(parse_spatial(text), calls=0)


class EmbeddedModel(LanguageModel):
    """The default: no server, no key, no network. Not generative: cluster summaries are
    extractive and scores are sentence-embedding similarities (cosine mapped to [0, 1])."""

    name = "embedded-extractive"
    is_llm = False

    def __init__(self, embedder: Embedder | None = None) -> None:
        self._embedder = embedder

    @property
    def embedder(self) -> Embedder:
        if self._embedder is None:
            self._embedder = default_embedder()
        return self._embedder

    async def summarize_cluster(self, brief: ClusterBrief) -> str:
        return extractive_summary(brief)

    async def score(self, query: str, candidates: Sequence[Candidate]) -> Scores:
        return self.score_now(query, candidates)

    def score_now(self, query: str, candidates: Sequence[Candidate]) -> Scores:
        """The same, synchronously (it never waits on anything but the CPU)."""
        if not candidates:
            return Scores({}, self.name, calls=0)
        vectors = self.embedder.embed([query, *(c.text for c in candidates)])
        cos = vectors[1:] @ vectors[0]
        relevance = np.clip((cos + 1.0) / 2.0, 0.0, 1.0)
        return Scores({c.id: float(r) for c, r in zip(candidates, relevance, strict=True)}, self.name)


def plural(noun: str) -> str:
    """English plural of a label's last word ("bus stop" → "bus stops", "bench" → "benches")."""
    head, _, last = noun.rpartition(" ")
    low = last.lower()
    if low in IRREGULAR_PLURALS:
        word = IRREGULAR_PLURALS[low]
    elif low.endswith(("s", "x", "z", "ch", "sh")):
        word = last + "es"
    elif low.endswith("y") and len(low) > 1 and low[-2] not in "aeiou":
        word = last[:-1] + "ies"
    else:
        word = last + "s"
    return f"{head} {word}" if head else word


def counted(label: str, count: int) -> str:
    """"a bench", "an ATM", "three benches", "14 street lamps"."""
    if count == 1:
        return f"{'an' if label[:1].lower() in 'aeiou' else 'a'} {label}"
    number = NUMBER_WORDS[count] if count < len(NUMBER_WORDS) else str(count)
    return f"{number} {plural(label)}"


def join_words(parts: Sequence[str]) -> str:
    return parts[0] if len(parts) == 1 else ", ".join(parts[:-1]) + " and " + parts[-1]


def extractive_summary(brief: ClusterBrief, max_labels: int = 4, by_m: float = 30.0, near_m: float = 120.0) -> str:
    """The members counted by label (the `max_labels` most frequent, the rest as "other
    objects"), then "by" or "near" the nearest building when it is within reach."""
    counts = [(label, n) for label, n in brief.label_counts if n > 0]
    if not counts:
        text = "an empty place"
    else:
        parts = [counted(label, n) for label, n in counts[:max_labels]]
        rest = sum(n for _, n in counts[max_labels:])
        if rest:
            parts.append("another object" if rest == 1 else f"{rest} other objects")
        text = join_words(parts)
    if brief.building and brief.building_distance_m is not None:
        if brief.building_distance_m <= by_m:
            text += f" by {brief.building}"
        elif brief.building_distance_m <= near_m:
            text += f" near {brief.building}"
    return text
