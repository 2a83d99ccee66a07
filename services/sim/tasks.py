"""Navigation tasks: the task file format, start snapping, and the task generator.

Pure core: no clock, no I/O except reading and writing the task file itself.

A task file is JSON or YAML (chosen by suffix: .json, .yaml, .yml): a list of tasks, or a
mapping with the list under "tasks":

```yaml
- id: small-001
  instruction: go to the bench near the main library
  target: {lat: 60.1699, lon: 24.9384, name: bench, category: bench}
  start: {lat: 60.1702, lon: 24.9371, yaw: 1.57}
  range: small                  # small | medium | large
  shortest_path_m: 41.2         # optional: l*, written by the generator
```

Fields the loader does not know are ignored, so files written by other tools load. A bad
entry raises `TaskFileError` naming the file, the task (id and index) and the field.

Geodesy and the walking network belong to the world: `snap_start` takes the caller's
`to_enu(lat, lon) -> (x, y)` and `snap_fn(x, y) -> ((x', y'), distance_m)`, and
`generate_tasks` the caller's `shortest_path_fn(start_xy, target_xy) -> metres | None` (and
`path_to_outline_fn(start_xy, footprint) -> metres | None` for a building reached at any side).
"""

from __future__ import annotations

import json
import math
import os
import random
import tempfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
import shapely
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator
from scipy.spatial import cKDTree

RangeName = Literal["small", "medium", "large"]
NOMINAL_RANGES_M: dict[str, float] = {"small": 40.0, "medium": 85.0, "large": 140.0}

XY = tuple[float, float]
ToEnu = Callable[[float, float], Sequence[float]]
ToLatLon = Callable[[float, float], Sequence[float]]
SnapFn = Callable[[float, float], tuple[Sequence[float], float]]
ShortestPathFn = Callable[[XY, XY], float | None]
PathToOutlineFn = Callable[[XY, Any], float | None]  # (start, a shapely footprint) -> metres


class TaskFileError(ValueError):
    """A task file that cannot be read, or an entry in it that is not a valid task."""


# --------------------------------------------------------------------------------------------
# The format


class _Lenient(BaseModel):
    model_config = ConfigDict(extra="ignore", frozen=True, coerce_numbers_to_str=True)


class Target(_Lenient):
    lat: float = Field(ge=-90, le=90)
    lon: float = Field(ge=-180, le=180)
    name: str | None = None
    category: str | None = None
    id: str | None = Field(None, description="the world's id of the target, when known")
    kind: Literal["object", "building"] | None = None


class Start(_Lenient):
    lat: float = Field(ge=-90, le=90)
    lon: float = Field(ge=-180, le=180)
    yaw: float = Field(0.0, allow_inf_nan=False, description="radians, counter-clockwise from east")


class Task(_Lenient):
    id: str = Field(min_length=1)
    instruction: str = Field(min_length=1)
    target: Target
    start: Start
    range: RangeName
    shortest_path_m: float | None = Field(None, ge=0, allow_inf_nan=False)
    family: str | None = Field(None, description="how the instruction asks for its target (services.sim.phrasing)")
    evidence: str | None = Field(None, description="why the instruction fits its target alone, as the maker checked")

    @field_validator("instruction")
    @classmethod
    def _not_blank(cls, value: str) -> str:
        if not value.strip():
            raise ValueError("instruction is blank")
        return value


def _describe(exc: ValidationError) -> str:
    parts = []
    for err in exc.errors():
        where = ".".join(str(p) for p in err["loc"]) or "(entry)"
        parts.append(f"{where}: {err['msg']}")
    return "; ".join(parts)


def parse_tasks(data: Any, source: str = "<tasks>") -> list[Task]:
    """Tasks from already-decoded JSON/YAML data (a list, or {"tasks": [...]})."""
    if isinstance(data, Mapping):
        if "tasks" not in data:
            raise TaskFileError(f"{source}: a mapping needs a 'tasks' list")
        data = data["tasks"]
    if not isinstance(data, list):
        raise TaskFileError(f"{source}: expected a list of tasks, got {type(data).__name__}")
    if not data:
        raise TaskFileError(f"{source}: no tasks")
    tasks: list[Task] = []
    seen: dict[str, int] = {}
    for index, entry in enumerate(data):
        if not isinstance(entry, Mapping):
            raise TaskFileError(
                f"{source}: task at index {index} is a {type(entry).__name__}, not a mapping"
            )
        raw_id = entry.get("id")
        name = (
            f"task {str(raw_id)!r} (index {index})"
            if raw_id is not None
            else f"task at index {index}"
        )
        try:
            task = Task.model_validate(entry)
        except ValidationError as exc:
            raise TaskFileError(f"{source}: {name}: {_describe(exc)}") from None
        if task.id in seen:
            raise TaskFileError(f"{source}: {name}: duplicate id (first at index {seen[task.id]})")
        seen[task.id] = index
        tasks.append(task)
    return tasks


def _format(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix == ".json":
        return "json"
    if suffix in (".yaml", ".yml"):
        return "yaml"
    raise TaskFileError(f"{path}: unknown task file type {suffix!r} (use .json, .yaml or .yml)")


def load_tasks(path: str | os.PathLike[str]) -> list[Task]:
    """The tasks in a JSON or YAML task file."""
    p = Path(path)
    kind = _format(p)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise TaskFileError(f"{p}: cannot read: {exc.strerror or exc}") from None
    try:
        data = json.loads(text) if kind == "json" else yaml.safe_load(text)
    except (json.JSONDecodeError, yaml.YAMLError) as exc:
        raise TaskFileError(f"{p}: not valid {kind.upper()}: {exc}") from None
    return parse_tasks(data, source=str(p))


def dump_tasks(tasks: Sequence[Task], path: str | os.PathLike[str]) -> Path:
    """Writes `tasks` as a JSON or YAML list (by suffix), atomically; returns the path."""
    p = Path(path)
    kind = _format(p)
    data = [t.model_dump(mode="json", exclude_none=True) for t in tasks]
    if kind == "json":
        text = json.dumps(data, indent=2, ensure_ascii=False) + "\n"
    else:
        text = yaml.safe_dump(data, sort_keys=False, allow_unicode=True)
    fd, tmp = tempfile.mkstemp(dir=p.parent, prefix=f".{p.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return p


# --------------------------------------------------------------------------------------------
# Placing a task in the map frame


class PlacedTask(BaseModel):
    """A task in the local ENU frame, its start on the walking network."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    task: Task
    start_xy: XY
    start_yaw: float
    target_xy: XY
    start_snap_m: float = Field(
        ge=0, description="how far the given start was moved onto the network"
    )
    requested_start_xy: XY


def snap_start(
    task: Task, snap_fn: SnapFn, to_enu: ToEnu, *, max_snap_m: float | None = None
) -> PlacedTask:
    """The task with its start and target in map xy, the start moved onto the walking network.

    `snap_fn(x, y)` returns the nearest network point and its distance; a start farther than
    `max_snap_m` from the network (when given) raises `TaskFileError` instead of teleporting
    the robot somewhere the task's author did not mean.
    """
    sx, sy = (float(v) for v in to_enu(task.start.lat, task.start.lon))
    tx, ty = (float(v) for v in to_enu(task.target.lat, task.target.lon))
    (nx_, ny_), distance = snap_fn(sx, sy)
    distance = float(distance)
    if not math.isfinite(distance) or distance < 0:
        raise TaskFileError(f"task {task.id!r}: start could not be snapped to the walking network")
    if max_snap_m is not None and distance > max_snap_m:
        raise TaskFileError(
            f"task {task.id!r}: start is {distance:.1f} m from the walking network (limit {max_snap_m:.1f} m)"
        )
    return PlacedTask(
        task=task,
        start_xy=(float(nx_), float(ny_)),
        start_yaw=task.start.yaw,
        target_xy=(tx, ty),
        start_snap_m=distance,
        requested_start_xy=(sx, sy),
    )


# --------------------------------------------------------------------------------------------
# The generator


class Phrasing(BaseModel):
    """One way of asking for a target: its family, the wordings (any one will do) and why it
    fits the target alone (`services.sim.phrasing` makes them from the map)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    family: str
    texts: tuple[str, ...] = Field(min_length=1)
    evidence: str


class TargetCandidate(BaseModel):
    """Something a task can ask for: an object (label, category) or a named building.

    `xy` is where the robot should end up (for a building, a reachable point by it, not a
    centroid deep inside a large footprint). `near` names a landmark for spatial phrasing
    ("the bench near the main library"); with `near_xy` the phrasing may use a direction too.
    `outline`, for a building: the outer ring of each part of its footprint. The building is
    reached at any side of it, so a start's distance is taken to the outline, not to `xy`.
    """

    model_config = ConfigDict(extra="ignore", frozen=True, coerce_numbers_to_str=True)

    id: str
    label: str = Field(min_length=1, description="object label, or the building's name")
    kind: Literal["object", "building"]
    category: str | None = None
    xy: XY
    lat: float | None = None
    lon: float | None = None
    near: str | None = None
    near_xy: XY | None = None
    aliases: tuple[str, ...] = ()
    outline: tuple[tuple[XY, ...], ...] = ()
    phrasings: tuple[Phrasing, ...] = Field((), description="ways to ask for it; none: the templates below")

    def footprint(self):
        """The outline as one shapely geometry, or None without one."""
        if not self.outline:
            return None
        return shapely.union_all([shapely.Polygon(ring) for ring in self.outline])


class StartCandidate(BaseModel):
    model_config = ConfigDict(extra="ignore", frozen=True)

    xy: XY
    lat: float | None = None
    lon: float | None = None


class TaskCandidates(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    targets: tuple[TargetCandidate, ...]
    starts: tuple[StartCandidate, ...]


# Paraphrases of common object labels (a candidate's own `aliases` come first).
LABEL_PARAPHRASES: dict[str, tuple[str, ...]] = {
    "trash can": ("trash can", "garbage bin", "waste basket", "rubbish bin"),
    "waste basket": ("waste basket", "trash can", "garbage bin", "litter bin"),
    "post box": ("post box", "mailbox", "letter box"),
    "mailbox": ("mailbox", "post box", "letter box"),
    "bench": ("bench", "park bench", "seat"),
    "fire hydrant": ("fire hydrant", "hydrant"),
    "bus stop": ("bus stop", "bus shelter"),
    "bicycle parking": ("bicycle parking", "bike rack", "bicycle rack"),
    "street lamp": ("street lamp", "lamp post", "street light"),
    "vending machine": ("vending machine", "snack machine"),
    "drinking water": ("drinking fountain", "water fountain"),
    "drinking fountain": ("drinking fountain", "water fountain"),
    "parked car": ("parked car", "car"),
    "scooter": ("scooter", "e-scooter"),
}

OBJECT_NEAR_TEMPLATES: tuple[str, ...] = (
    "go to the {label} near {near}",
    "find the {label} by {near}",
    "take me to the {label} next to {near}",
    "navigate to the {label} close to {near}",
    "head for the {label} beside {near}",
)
OBJECT_DIRECTION_TEMPLATES: tuple[str, ...] = (
    "go to the {label} {direction} of {near}",
    "find the {label} on the {direction} side of {near}",
)
OBJECT_PLAIN_TEMPLATES: tuple[str, ...] = (
    "go to the {label}",
    "find the {label}",
    "take me to the {label}",
)
BUILDING_TEMPLATES: tuple[str, ...] = (
    "take me to {name}",
    "go to {name}",
    "navigate to {name}",
    "I want to go to {name}",
    "head to {name}",
)

_DIRECTIONS = (
    "east",
    "north-east",
    "north",
    "north-west",
    "west",
    "south-west",
    "south",
    "south-east",
)


def direction_word(dx: float, dy: float) -> str:
    """The compass word for the vector (dx east, dy north), one of eight sectors."""
    sector = round(math.atan2(dy, dx) / (math.pi / 4)) % 8
    return _DIRECTIONS[sector]


def instruction_for(target: TargetCandidate, rng: random.Random) -> str:
    """One instruction for `target`, phrasing and paraphrase drawn from `rng`."""
    if target.kind == "building":
        return rng.choice(BUILDING_TEMPLATES).format(name=target.label)
    paraphrases = tuple(
        dict.fromkeys(
            (target.label, *target.aliases, *LABEL_PARAPHRASES.get(target.label.lower(), ()))
        )
    )
    label = rng.choice(paraphrases)
    if not target.near:
        return rng.choice(OBJECT_PLAIN_TEMPLATES).format(label=label)
    templates = OBJECT_NEAR_TEMPLATES
    direction = None
    if target.near_xy is not None:
        dx, dy = target.xy[0] - target.near_xy[0], target.xy[1] - target.near_xy[1]
        if math.hypot(dx, dy) >= 1.0:
            direction = direction_word(dx, dy)
            templates = OBJECT_NEAR_TEMPLATES + OBJECT_DIRECTION_TEMPLATES
    return rng.choice(templates).format(label=label, near=target.near, direction=direction)


def describe(target: TargetCandidate, rng: random.Random, family: str | None = None) -> tuple[str, str | None, str | None]:
    """(instruction, family, evidence): with phrasings, one of `family` (default: a family
    drawn uniformly among the target's), then one of its wordings; without, `instruction_for`."""
    if not target.phrasings:
        return instruction_for(target, rng), None, None
    if family is None or not any(p.family == family for p in target.phrasings):
        family = rng.choice(sorted({p.family for p in target.phrasings}))
    chosen = rng.choice([p for p in target.phrasings if p.family == family])
    return rng.choice(chosen.texts), chosen.family, chosen.evidence


def _latlon(
    xy: XY, lat: float | None, lon: float | None, to_latlon: ToLatLon | None, what: str
) -> tuple[float, float]:
    if lat is not None and lon is not None:
        return float(lat), float(lon)
    if to_latlon is None:
        raise ValueError(f"{what} has no lat/lon and no to_latlon was given")
    la, lo = to_latlon(float(xy[0]), float(xy[1]))
    return float(la), float(lo)


def generate_tasks(
    candidates: TaskCandidates,
    shortest_path_fn: ShortestPathFn,
    rng_seed: int,
    per_range: int = 10,
    ranges: Mapping[str, float] | None = None,
    tolerance: float = 0.25,
    *,
    object_fraction: float = 0.5,
    max_per_target: int = 1,
    max_path_queries: int | None = None,
    to_latlon: ToLatLon | None = None,
    strict: bool = False,
    min_start_m: float = 15.0,
    path_to_outline_fn: PathToOutlineFn | None = None,
) -> list[Task]:
    """Tasks whose shortest walking path falls within ±tolerance of each range's nominal length.

    For each range (in the order given), up to `per_range` tasks: a target drawn by kind
    (object with probability `object_fraction`, else building; among targets with
    phrasings, a family of description first and then a target it fits), then a start among those
    within straight-line reach of the range's upper bound (a walking path is never shorter
    than the straight line), kept when `shortest_path_fn(start_xy, target_xy)` lands in the
    window. A target is used at most `max_per_target` times per range; a (start, target) pair
    at most once overall. Deterministic for a seed (given a deterministic shortest_path_fn).

    A range that cannot be filled within `max_path_queries` path queries (default 200 per
    wanted task) comes back short, or raises ValueError with `strict`. A start closer than
    `min_start_m` in a straight line to its target is never used: the robot would stand inside
    the success radius (10 m) at once, whatever the walking path.

    A target with an `outline` (a building) is reached at any side: the straight-line tests
    measure to the outline, and the walking length is `path_to_outline_fn(start_xy, footprint)`
    when given (else `shortest_path_fn` to its `xy`). A start 1 m from a museum's back wall is
    no 140 m task because the way to its front door is 140 m.
    """
    ranges = dict(NOMINAL_RANGES_M if ranges is None else ranges)
    if per_range < 0:
        raise ValueError("per_range must be >= 0")
    if not 0 <= tolerance < 1:
        raise ValueError(f"tolerance must be in [0, 1), not {tolerance}")
    if max_per_target < 1:
        raise ValueError(f"max_per_target must be >= 1, not {max_per_target}")
    if not 0 <= object_fraction <= 1:
        raise ValueError(f"object_fraction must be in [0, 1], not {object_fraction}")
    for name, nominal in ranges.items():
        if name not in NOMINAL_RANGES_M:
            raise ValueError(f"unknown range {name!r} (small, medium or large)")
        if not nominal > 0:
            raise ValueError(f"range {name!r}: nominal length must be positive")
    targets = [t for t in candidates.targets if t.label.strip()]
    starts = list(candidates.starts)
    if not targets or not starts or per_range == 0:
        if strict and per_range > 0:
            raise ValueError("no targets or no starts to make tasks from")
        return []

    if to_latlon is None:
        for what, c in [
            *((f"target {t.id!r}", t) for t in targets),
            *((f"start {i}", s) for i, s in enumerate(starts)),
        ]:
            if c.lat is None or c.lon is None:
                raise ValueError(f"{what} has no lat/lon and no to_latlon was given")

    rng = random.Random(rng_seed)
    start_xy = np.array([s.xy for s in starts], dtype=float)
    tree = cKDTree(start_xy)
    by_kind = {
        "object": [i for i, t in enumerate(targets) if t.kind == "object"],
        "building": [i for i, t in enumerate(targets) if t.kind == "building"],
    }
    footprints = {i: t.footprint() for i, t in enumerate(targets) if t.outline}
    budget = max_path_queries if max_path_queries is not None else 200 * per_range
    path_cache: dict[tuple[int, int], float | None] = {}
    used_pairs: set[tuple[int, int]] = set()
    tasks: list[Task] = []

    for range_name, nominal in ranges.items():
        low, high = nominal * (1 - tolerance), nominal * (1 + tolerance)
        uses: dict[int, int] = {}
        tried: set[tuple[int, int]] = set()
        reach: dict[int, list[int]] = {}
        made = 0
        queries = 0
        pools = {k: list(v) for k, v in by_kind.items()}
        while made < per_range and queries < budget:
            if not pools["object"] and not pools["building"]:
                break
            kind = "object" if rng.random() < object_fraction else "building"
            if not pools[kind]:
                kind = "building" if kind == "object" else "object"
            # the family first, then a target it fits: many stops would otherwise make most
            # tasks ones that name a stop, however many other ways of asking there are
            family = None
            families = sorted({p.family for i in pools[kind] for p in targets[i].phrasings})
            if families:
                family = rng.choice(families)
                ti = rng.choice([i for i in pools[kind] if any(p.family == family for p in targets[i].phrasings)])
            else:
                ti = rng.choice(pools[kind])
            target = targets[ti]
            footprint = footprints.get(ti)
            if ti not in reach:
                if footprint is None:
                    near = tree.query_ball_point(target.xy, r=high)
                    gap = np.hypot(*(start_xy[near] - target.xy).T) if near else np.zeros(0)
                else:  # within `high` of the outline: within that plus its size of `xy`
                    ring = np.concatenate([np.asarray(r, float) for r in target.outline])
                    size = float(np.max(np.hypot(*(ring - target.xy).T)))
                    near = tree.query_ball_point(target.xy, r=high + size)
                    gap = shapely.distance(shapely.points(start_xy[near]), footprint) if near else np.zeros(0)
                reach[ti] = sorted(int(s) for s, g in zip(near, gap, strict=True) if min_start_m <= g <= high)
            options = [s for s in reach[ti] if (s, ti) not in tried and (s, ti) not in used_pairs]
            if not options:
                pools[kind].remove(ti)  # no start left for this target in this range
                continue
            si = rng.choice(options)
            tried.add((si, ti))
            key = (si, ti)
            if key not in path_cache:
                queries += 1
                here = (float(start_xy[si, 0]), float(start_xy[si, 1]))
                if footprint is not None and path_to_outline_fn is not None:
                    length = path_to_outline_fn(here, footprint)
                else:
                    length = shortest_path_fn(here, target.xy)
                path_cache[key] = (
                    float(length) if length is not None and math.isfinite(length) else None
                )
            length = path_cache[key]
            if length is None or not (low <= length <= high):
                continue
            used_pairs.add(key)
            uses[ti] = uses.get(ti, 0) + 1
            if uses[ti] >= max_per_target:
                pools[kind].remove(ti)
            made += 1
            start = starts[si]
            s_lat, s_lon = _latlon(start.xy, start.lat, start.lon, to_latlon, f"start {si}")
            t_lat, t_lon = _latlon(
                target.xy, target.lat, target.lon, to_latlon, f"target {target.id!r}"
            )
            instruction, family, evidence = describe(target, rng, family)
            tasks.append(
                Task(
                    id=f"{range_name}-{made:03d}",
                    instruction=instruction,
                    family=family,
                    evidence=evidence,
                    target=Target(
                        lat=t_lat,
                        lon=t_lon,
                        name=target.label,
                        category=target.category
                        if target.category
                        else ("building" if target.kind == "building" else None),
                        id=target.id,
                        kind=target.kind,
                    ),
                    start=Start(lat=s_lat, lon=s_lon, yaw=rng.uniform(-math.pi, math.pi)),
                    range=range_name,  # type: ignore[arg-type]
                    shortest_path_m=round(length, 3),
                )
            )
        if strict and made < per_range:
            raise ValueError(
                f"range {range_name!r}: only {made} of {per_range} tasks in [{low:.1f}, {high:.1f}] m"
            )
    return tasks
