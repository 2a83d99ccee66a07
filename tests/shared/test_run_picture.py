"""A run's picture: a PNG of the map around the run, the trail, target, goal, contacts."""

from __future__ import annotations

import numpy as np

from shared.run_picture import RunPicture, draw_run
from shared.world import load_world
from tests.campus import CAMPUS, campus_file  # noqa: F401  (fixture)


def test_a_run_is_drawn_with_what_it_marks(campus_file, tmp_path):  # noqa: F811
    import matplotlib.image

    world = load_world(campus_file, synthetic_density=0, origin=(CAMPUS.lat0, CAMPUS.lon0))
    trail = [(-60.0 + 0.5 * k, -20.0) for k in range(80)]
    base = RunPicture(title="small-001: reached", trail=trail, target=(-20.0, -20.0), goal=(-21.0, -19.0),
                      objects=[(-5.0, -23.0), (500.0, 500.0)], notes=["goal 'bench' 1 m from the target"])
    plain = draw_run(tmp_path / "runs" / "plain.png", base, world)
    touched = draw_run(tmp_path / "touched.png", RunPicture(**{**base.__dict__, "contacts": [(-40.0, -20.0)]}), world)
    assert plain.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and plain.stat().st_size > 10_000
    a, b = matplotlib.image.imread(plain), matplotlib.image.imread(touched)
    assert a.shape == b.shape and not np.array_equal(a, b)  # the contact is marked
    empty = draw_run(tmp_path / "empty.png", RunPicture(title="nothing yet"), world)  # no trail, no target
    assert empty.stat().st_size > 1000
