"""The benchmark's progress bars: one per phase on a terminal, nothing anywhere else."""

from __future__ import annotations

import io

from rich.console import Console

from bench.progress import PhaseBars


def test_each_phase_gets_a_bar_that_follows_it():
    console = Console(file=io.StringIO(), force_terminal=True, width=120)
    with PhaseBars(console) as bars:
        assert bars.enabled
        bars.start("exploration", None)
        bars.update(completed=700.0, total=1415.0, note="m driven")
        shown = bars.rendered()
        assert "exploration" in shown and "700/1415" in shown and "m driven" in shown
        bars.start("causalnav, trial 1", 65)
        bars.update(completed=12, note="reached 11 of 12")
        shown = bars.rendered()
        # the exploration's bar stays as it ended; the trial's follows its episodes
        assert "700/1415" in shown and "12/65" in shown and "reached 11 of 12" in shown


def test_off_a_terminal_nothing_is_drawn():
    out = io.StringIO()
    with PhaseBars(Console(file=out, force_terminal=False)) as bars:
        assert not bars.enabled
        bars.start("exploration", 100.0)
        bars.update(completed=50.0)
    assert out.getvalue() == ""
