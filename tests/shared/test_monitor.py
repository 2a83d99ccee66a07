"""The monitor's live table, as rows: rate, bandwidth, size, age, count, the latest value."""

from __future__ import annotations

from shared.monitor import KeyTable, render_table


def record(key: str, text: str, size: int = 40) -> dict:
    return {"key": key, "size": size, "type": "Text", "message": {"text": text}}


def test_rows_per_key_with_the_period_rate_and_the_latest_value():
    view = KeyTable(width=20)
    for n in range(10):
        view.add(record("causalnav/r1/a", f"a{n}"), now=100.0 + 0.1 * n)
    view.add(record("causalnav/r1/b", "x" * 100, size=500), now=100.5)
    a, b = view.rows(period_s=1.0, now=101.0)
    assert a == {"key": "causalnav/r1/a", "type": "Text", "hz": 10.0, "kB_per_s": 0.4, "last_size": 40,
                 "age_s": 0.1, "count": 10, "latest": '{"text":"a9"}'}
    assert b["hz"] == 1.0 and len(b["latest"]) == 20 and b["latest"].endswith("…")
    # the next period: a key gone quiet keeps its row, at 0 Hz, ageing
    view.add(record("causalnav/r1/a", "a10"), now=101.5)
    a, b = view.rows(period_s=1.0, now=102.0)
    assert a["hz"] == 1.0 and a["count"] == 11 and b["hz"] == 0.0 and b["age_s"] == 1.5


def test_an_undecodable_sample_shows_its_error():
    view = KeyTable()
    view.add({"key": "causalnav/r1/x", "size": 7, "error": "MalformedPayload: not a message"}, now=1.0)
    (row,) = view.rows(1.0, 1.0)
    assert row["type"] is None and "MalformedPayload" in row["latest"]
    assert render_table([row]).row_count == 1
