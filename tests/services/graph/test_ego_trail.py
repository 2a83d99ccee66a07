"""Ego nodes every few metres, joined in order; jumps break the trail; revisits join it."""

from __future__ import annotations

import math

import pytest

from services.graph.ego_trail import EgoTrail, EgoTrailConfig
from shared.messages import EgoState, Pose, Vec3


def ego(x: float, y: float, t: float) -> EgoState:
    return EgoState(stamp=t, pose=Pose(x=x, y=y), velocity=Vec3(x=1.0))


def test_a_node_every_spacing_metres_with_an_edge_to_the_previous_one():
    trail = EgoTrail(EgoTrailConfig(spacing_m=2.0))
    for k in range(101):  # 10 m east in 0.1 m steps
        trail.update(ego(0.1 * k, 0.0, 0.1 * k))
    xs = [n.x for n in trail.nodes.values()]
    assert xs == pytest.approx([0.0, 2.0, 4.0, 6.0, 8.0, 10.0], abs=0.11)
    assert [(e.source, e.target) for e in trail.edges] == [(f"ego/{i}", f"ego/{i + 1}") for i in range(1, 6)]
    assert all(e.length_m == pytest.approx(2.0, abs=0.11) for e in trail.edges)


def test_a_jump_starts_a_new_trail_without_an_edge():
    trail = EgoTrail(EgoTrailConfig(spacing_m=2.0, max_step_m=10.0))
    trail.update(ego(0.0, 0.0, 0.0))
    node, edges = trail.update(ego(50.0, 0.0, 1.0))
    assert node is not None and edges == []


def test_coming_back_past_an_old_node_joins_the_trails():
    trail = EgoTrail(EgoTrailConfig(spacing_m=2.0, join_m=1.5))
    # out east along y = 0, then north, west along y = 1 (1 m beside the way out)
    path = [(x, 0.0) for x in range(0, 11, 2)] + [(10.0, 1.0)] + [(x, 1.0) for x in range(8, -1, -2)]
    for t, (x, y) in enumerate(path):
        trail.update(ego(float(x), y, float(t)))
    joins = [e for e in trail.edges if int(e.target.split("/")[1]) - int(e.source.split("/")[1]) > 1]
    assert joins and all(e.length_m <= 1.5 for e in joins)
    assert math.isclose(min(e.length_m for e in joins), 1.0)
