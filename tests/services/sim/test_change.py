import dataclasses
import math

import pytest

from services.sim.change import next_day
from shared.world import load_world
from shared.world.labels import CATEGORIES


@pytest.fixture(scope="module")
def world():
    return load_world(None, seed=0)


def test_a_day_later_some_movable_objects_are_gone_moved_or_new(world):
    today, change = next_day(world, seed=7, day=1, remove_fraction=0.1, move_fraction=0.1)
    before = {o.id: o for o in world.objects}
    after = {o.id: o for o in today.objects}
    assert change.removed and change.moved and change.added
    assert all(i not in after for i in change.removed)
    assert all(CATEGORIES[before[i].category].movable for i in change.removed + change.moved)
    for i in change.moved:
        (x0, y0, _), (x1, y1, _) = before[i].position, after[i].position
        assert 2.0 - 1e-9 <= math.hypot(x1 - x0, y1 - y0) <= 8.0 + 1e-9
        assert today.building_at(x1, y1) is None
    assert all(i in after and i not in before for i in change.added)
    fixed = [o for o in world.objects if not CATEGORIES[o.category].movable]
    assert fixed and all(after[o.id] == o for o in fixed)  # hydrants and post boxes stay
    assert today.buildings is world.buildings


def test_days_are_reproducible_and_differ_from_each_other(world):
    a, change_a = next_day(world, seed=7, day=1)
    b, change_b = next_day(world, seed=7, day=1)
    c, change_c = next_day(world, seed=7, day=2)
    assert change_a == change_b
    assert [dataclasses.astuple(o) for o in a.objects] == [dataclasses.astuple(o) for o in b.objects]
    assert change_a.removed != change_c.removed


def test_fractions_are_checked(world):
    with pytest.raises(ValueError):
        next_day(world, seed=1, remove_fraction=1.5)
