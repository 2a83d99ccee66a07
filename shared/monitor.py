"""`causalnav monitor`: what is on the bus, as JSON lines a person or `jq` can read."""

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
            raw = await sub.next_raw(wait)
        except TimeoutError:
            raw = None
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
