import pytest

from services.sim.clock import TickSource


def test_ticks_are_computed_from_the_count_so_long_runs_do_not_drift():
    source = TickSource(dt=0.1)
    ticks = [source.next() for _ in range(100_001)]
    assert [t.tick for t in ticks[:3]] == [0, 1, 2]
    assert ticks[-1].stamp == pytest.approx(10_000.0, abs=1e-9)
    assert all(t.dt == 0.1 for t in ticks[:10])


def test_dt_must_be_positive():
    with pytest.raises(ValueError):
        TickSource(dt=0)
