"""Simulated time, as a pure function of the tick count (no wall clock here)."""

from __future__ import annotations

from dataclasses import dataclass

from shared.messages import ClockTick


@dataclass
class TickSource:
    """Tick n is at `start + n * dt`. Computed from n, not summed, so long runs do not drift."""

    dt: float = 0.05
    start: float = 0.0
    lockstep: bool = False
    tick: int = -1

    def __post_init__(self) -> None:
        if self.dt <= 0:
            raise ValueError(f"dt must be positive, not {self.dt}")

    def next(self) -> ClockTick:
        self.tick += 1
        return ClockTick(stamp=self.start + self.tick * self.dt, tick=self.tick, dt=self.dt, lockstep=self.lockstep)
