import pytest

from shared.keys import (
    InvalidKey,
    KeySpace,
    alive_key,
    alive_pattern,
    parse_alive,
    sim_key,
    topic_key,
)


def test_keys_follow_the_layout():
    keys = KeySpace("r1")
    assert keys.lidar == "causalnav/r1/sensors/lidar/points"
    assert keys.object_observations == "causalnav/r1/perception/objects"
    assert keys.graph_snapshot == "causalnav/r1/graph/snapshot"
    assert keys.control_cmd == "causalnav/r1/control/cmd"
    assert keys.health("graph") == "causalnav/r1/graph/health"
    assert keys.alive("graph") == alive_key("r1", "graph") == "causalnav/r1/alive/graph"
    assert keys.sim_clock == sim_key("clock") == "causalnav/sim/clock"
    assert keys.sim_truth("agents") == "causalnav/sim/truth/agents"
    assert topic_key("r2", "planner", "a/b") == "causalnav/r2/planner/a/b"


def test_every_named_key_is_distinct():
    keys = KeySpace("r1")
    names = [n for n, v in vars(KeySpace).items() if isinstance(v, property)]
    values = [getattr(keys, n) for n in names]
    assert len(set(values)) == len(values)


def test_liveliness_keys_parse_back():
    assert parse_alive("causalnav/r7/alive/control") == ("r7", "control")
    assert alive_pattern() == "causalnav/*/alive/*"
    assert alive_pattern("r7") == "causalnav/r7/alive/*"
    with pytest.raises(InvalidKey):
        parse_alive("causalnav/r7/control/health")


@pytest.mark.parametrize("bad", ["", "r/1", "*", "r$", "a b", "#x", "**"])
def test_segments_that_would_change_the_key_expression_are_rejected(bad):
    with pytest.raises(InvalidKey):
        KeySpace(bad)
    with pytest.raises(InvalidKey):
        topic_key("r1", bad, "x")
    if "/" not in bad:
        with pytest.raises(InvalidKey):
            topic_key("r1", "graph", f"x/{bad}")
