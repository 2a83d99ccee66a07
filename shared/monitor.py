"""`causalnav monitor`: what is on the bus, as JSON lines a person or `jq` can read, or as a
live table (`--format table`): a row per key with its type, rate, bandwidth, last size, the
age of its last sample and that sample in short."""

from __future__ import annotations

import json
import sys
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from shared.bus import Bus, RawSample
from shared.codec import CodecError, decode, summarize


def describe(raw: RawSample, max_size: int) -> dict[str, Any]:
    """One received sample as a JSON-ready record; arrays become shape/dtype/min/max."""
    record: dict[str, Any] = {"key": raw.key, "size": raw.size}
    if raw.payload is None:
        record["error"] = f"payload over the {max_size} B limit"
        return record
    try:
        message = decode(raw.payload, None, max_size)
    except CodecError as exc:
        record["error"] = f"{type(exc).__name__}: {exc}"
        return record
    record["type"] = type(message).type_name()
    record["message"] = summarize(message)
    return record


@dataclass
class RateMeter:
    """Per-key message and byte rates over a sliding report period."""

    counts: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    sizes: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    types: dict[str, str] = field(default_factory=dict)

    def add(self, key: str, size: int, type_name: str | None) -> None:
        self.counts[key] += 1
        self.sizes[key] += size
        if type_name:
            self.types[key] = type_name

    def report(self, period_s: float) -> list[dict[str, Any]]:
        out = [
            {
                "key": key,
                "type": self.types.get(key),
                "hz": round(n / period_s, 2),
                "bytes_per_s": round(self.sizes[key] / period_s, 1),
            }
            for key, n in sorted(self.counts.items())
        ]
        self.counts.clear()
        self.sizes.clear()
        return out


async def _next_sample(sub: Any, wait: float | None) -> RawSample | None:
    """The next sample, or None once `wait` seconds passed (None: no limit); raises
    StopAsyncIteration when the subscription is closed."""
    try:
        return await sub.next_raw(None if wait is None else max(wait, 0.0))
    except TimeoutError:
        return None


@dataclass
class KeyTable:
    """The live table's state: per key, its samples in the current period and its latest."""

    width: int = 70  # characters of the latest value shown
    meter: RateMeter = field(default_factory=RateMeter)
    last_size: dict[str, int] = field(default_factory=dict)
    last_seen: dict[str, float] = field(default_factory=dict)
    latest: dict[str, str] = field(default_factory=dict)
    total: dict[str, int] = field(default_factory=lambda: defaultdict(int))

    def add(self, record: dict[str, Any], now: float) -> None:
        key = record["key"]
        self.meter.add(key, record["size"], record.get("type"))
        self.last_size[key] = record["size"]
        self.last_seen[key] = now
        self.total[key] += 1
        value = record.get("message", {"error": record.get("error")})
        text = json.dumps(value, default=str, separators=(",", ":"))
        self.latest[key] = text if len(text) <= self.width else text[: self.width - 1] + "…"

    def rows(self, period_s: float, now: float) -> list[dict[str, Any]]:
        """One row per key seen so far (a key gone quiet keeps its row, at 0 Hz)."""
        rates = {r["key"]: r for r in self.meter.report(period_s)}
        return [{"key": key, "type": self.meter.types.get(key), "hz": rates.get(key, {}).get("hz", 0.0),
                 "kB_per_s": round(rates.get(key, {}).get("bytes_per_s", 0.0) / 1000, 1),
                 "last_size": self.last_size[key], "age_s": round(now - self.last_seen[key], 1),
                 "count": self.total[key], "latest": self.latest[key]}
                for key in sorted(self.last_seen)]


def render_table(rows: list[dict[str, Any]]) -> Any:
    """The rows as a rich table."""
    from rich.table import Table

    table = Table("key", "type", "Hz", "kB/s", "last B", "age s", "count", "latest", expand=False)
    for r in rows:
        table.add_row(r["key"], r["type"] or "?", f"{r['hz']:.1f}", f"{r['kB_per_s']:.1f}", str(r["last_size"]),
                      f"{r['age_s']:.1f}", str(r["count"]), r["latest"], style="dim" if r["hz"] == 0 else None)
    return table


async def monitor_table(bus: Bus, keyexpr: str, duration_s: float | None = None, period_s: float = 1.0,
                        show: Callable[[list[dict[str, Any]]], None] | None = None) -> int:
    """Refresh a per-key table every `period_s` (with `show`, hand it the rows instead of
    drawing) until `duration_s` passed. Returns the number of samples seen."""
    live = None
    if show is None:
        from rich.live import Live

        live = Live(render_table([]), refresh_per_second=4, transient=False)
        live.start()
        show = lambda rows: live.update(render_table(rows))  # noqa: E731
    sub = bus.subscribe(keyexpr, queue_size=4096)
    view = KeyTable()
    seen = 0
    started = time.monotonic()
    next_report = started + period_s
    try:
        while duration_s is None or time.monotonic() - started < duration_s:
            wait = next_report - time.monotonic()
            if duration_s is not None:
                wait = min(wait, started + duration_s - time.monotonic())
            try:
                raw = await _next_sample(sub, wait)
            except StopAsyncIteration:
                break
            if raw is not None:
                seen += 1
                view.add(describe(raw, bus.max_payload), time.monotonic())
            if time.monotonic() >= next_report:
                show(view.rows(period_s, time.monotonic()))
                next_report += period_s
        show(view.rows(period_s, time.monotonic()))
    finally:
        sub.close()
        if live is not None:
            live.stop()
    return seen


async def monitor(
    bus: Bus,
    keyexpr: str,
    count: int | None = None,
    rate: bool = False,
    duration_s: float | None = None,
    period_s: float = 1.0,
    write: Callable[[str], None] | None = None,
) -> int:
    """Print samples (or, with `rate`, per-key rates every `period_s`) until `count` samples
    were seen or `duration_s` passed. Returns the number of samples seen."""
    write = write or (lambda line: (sys.stdout.write(line + "\n"), sys.stdout.flush()))
    sub = bus.subscribe(keyexpr, queue_size=1024)
    meter = RateMeter()
    seen = 0
    deadline = time.monotonic() + duration_s if duration_s else None
    next_report = time.monotonic() + period_s
    while count is None or seen < count:
        now = time.monotonic()
        wait = next_report - now if rate else None
        if deadline is not None:
            wait = min(wait, deadline - now) if wait is not None else deadline - now
        try:
            raw = await _next_sample(sub, wait)
        except StopAsyncIteration:
            break
        if raw is not None:
            seen += 1
            record = describe(raw, bus.max_payload)
            if rate:
                meter.add(raw.key, raw.size, record.get("type"))
            else:
                write(json.dumps(record, default=str))
        if rate and time.monotonic() >= next_report:
            for line in meter.report(period_s):
                write(json.dumps(line))
            next_report += period_s
        if deadline is not None and time.monotonic() >= deadline:
            break
    if rate:
        for line in meter.report(period_s):
            write(json.dumps(line))
    sub.close()
    return seen
