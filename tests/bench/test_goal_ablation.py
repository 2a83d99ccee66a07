"""The α / β / γ ablation of the benchmark's goals: over a stored graph of the campus, each
setting's goals judged against the tasks' targets, with the walking distance to them."""

from __future__ import annotations

import pytest

from bench.goal_ablation import ALPHAS, BETAS, GAMMAS, ablation, settings
from services.graph.config import GraphCoreConfig
from services.graph.core import EmbodiedGraph, buildings_from_world
from services.graph.store import GraphStore
from services.sim.tasks import parse_tasks
from shared.embedding import default_embedder
from shared.messages import Box3D, EgoState, ObjectObservation, ObjectObservations, Pose, Vec3
from shared.world import load_world
from tests.campus import CAMPUS, campus_file  # noqa: F401  (fixture)


def observation(label: str, x: float, y: float, track: int) -> ObjectObservation:
    box = Box3D(center=Vec3(x=x, y=y, z=0.5), size=Vec3(x=0.8, y=0.6, z=1.0))
    return ObjectObservation(track_id=track, label=label, labels=[label], score=0.9, box=box,
                             position=Vec3(x=x, y=y, z=0.5), points=20)


def task(id_: str, instruction: str, start: tuple[float, float], target: tuple[float, float], **target_extra) -> dict:
    (slat, slon, _), (tlat, tlon, _) = CAMPUS.to_wgs84(*start, 0.0), CAMPUS.to_wgs84(*target, 0.0)
    return {"id": id_, "instruction": instruction, "range": "small", "start": {"lat": float(slat), "lon": float(slon)},
            "target": {"lat": float(tlat), "lon": float(tlon), **target_extra}}


@pytest.fixture
def explored(campus_file, tmp_path):  # noqa: F811
    """The campus graph as an exploration would leave it: its buildings, a bench and a post box seen."""
    world = load_world(campus_file, synthetic_density=0)  # the map's own frame, as the services use it

    def here(x: float, y: float) -> tuple[float, float]:  # campus coordinates in that frame
        e, n, _ = world.frame.to_enu(*CAMPUS.to_wgs84(x, y, 0.0))
        return float(e), float(n)

    graph = EmbodiedGraph(GraphCoreConfig(temporal_window=False), default_embedder(), world.frame, buildings_from_world(world))
    for n in range(10):
        graph.on_ego(EgoState(stamp=n * 0.1, pose=Pose(x=here(-5.0, -20.0)[0], y=here(-5.0, -20.0)[1])))
        graph.on_objects(ObjectObservations(stamp=n * 0.1, observations=[
            observation("bench", *here(-5.0, -23.0), 1), observation("post box", *here(42.0, 0.0), 2)]))
    store = tmp_path / "graph.sqlite"
    with GraphStore(store) as db:
        db.commit(graph.cycle(1.0))
    return store, world


async def test_each_setting_judges_the_goals_and_their_walking_distance(explored, campus_file):  # noqa: F811
    store, world = explored
    library = next(b for b in world.buildings if b.name == "Library")
    tasks = parse_tasks([
        task("bench", "take me to the bench", (-60.0, -20.0), (-5.0, -23.0), kind="object", category="bench"),
        task("library", "go to the Library", (-60.0, -20.0), (15.0, -1.0), kind="building", id=library.id),
        # never seen: the goal goes to something else, more than 10 m off
        task("hydrant", "find the fire hydrant", (-60.0, -20.0), (43.0, -40.0), kind="object", category="fire_hydrant"),
    ])
    rows = await ablation(store, tasks, campus_file)
    assert list(rows) == [name for name, _, _ in settings()] + ["flat"]
    # one parameter at a time around the defaults (whose own values are the "defaults" row)
    assert len(rows) == 1 + (len(ALPHAS) - 1) + (len(BETAS) - 1) + (len(GAMMAS) - 1) + 1
    assert {"alpha=0.0", "alpha=1.0", "beta=0.0", "beta=0.9", "gamma=1.0", "gamma=30.0"} <= set(rows)
    defaults = rows["defaults"]
    assert defaults["tasks"] == 3
    assert defaults["accuracy"] == pytest.approx(200 / 3, abs=0.1)  # the bench and the library, not the hydrant
    assert defaults["goal_off_m_p50"] <= 10.0
    # the bench is 55 m east along the walk, the library's outline 60-odd: goals where the targets are
    assert 40.0 < defaults["TL"] < 150.0
    assert 0.5 < defaults["TL_ratio"] < 2.0
