"""The embedded default's cluster summaries: counted labels, English plurals, the building."""

from __future__ import annotations

import asyncio

from shared.llm import ClusterBrief, EmbeddedModel, counted, extractive_summary, plural


def test_plurals_and_counts() -> None:
    assert [plural(w) for w in ("bench", "bus stop", "person", "bus", "battery", "key", "box")] == [
        "benches", "bus stops", "people", "buses", "batteries", "keys", "boxes"]
    assert counted("ATM", 1) == "an ATM" and counted("bench", 1) == "a bench"
    assert counted("street lamp", 3) == "three street lamps" and counted("bench", 14) == "14 benches"


def test_summary_names_the_most_frequent_labels_and_the_building() -> None:
    brief = ClusterBrief(1, (("bench", 3), ("trash can", 2), ("street lamp", 1)), "Kaisa-talo", 12.0)
    assert extractive_summary(brief) == "three benches, two trash cans and a street lamp by Kaisa-talo"
    far = ClusterBrief(2, (("bench", 1),), "Kaisa-talo", 80.0)
    assert extractive_summary(far) == "a bench near Kaisa-talo"
    assert extractive_summary(ClusterBrief(2, (("bench", 1),), "Kaisa-talo", 500.0)) == "a bench"
    many = ClusterBrief(2, tuple((f"thing{i}", 1) for i in range(7)))
    assert extractive_summary(many, max_labels=4).endswith("a thing3 and 3 other objects")


def test_the_embedded_model_is_honest_about_what_it_is() -> None:
    model = EmbeddedModel()
    assert model.is_llm is False and model.name == "embedded-extractive"
    brief = ClusterBrief(1, (("bench", 2),))
    assert asyncio.run(model.summarize_cluster(brief)) == "two benches"
