"""A picture of one run (matplotlib, a PNG): the map's buildings around it, the graph's objects,
where the robot went, the target and the goal it was sent to, and where it touched something.
The demo draws its mission with it and `causalnav bench` each episode."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

XY = tuple[float, float]


@dataclass
class RunPicture:
    """What a picture shows; every position in the map frame (metres east, north)."""

    title: str
    trail: Sequence[XY] = ()
    target: XY | None = None
    target_label: str = "target"
    goal: XY | None = None  # where the robot was sent, when not the target itself
    goal_label: str = "goal"
    contacts: Sequence[XY] = ()
    objects: Sequence[XY] = ()  # the graph's object nodes
    margin_m: float = 40.0
    notes: list[str] = field(default_factory=list)  # lines under the title


def draw_run(path: str | Path, picture: RunPicture, world: Any) -> Path:
    """Write `picture` to `path` (its folder made); the map's buildings come from `world`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    trail = np.asarray(picture.trail, float).reshape(-1, 2)
    marks = [p for p in (picture.target, picture.goal) if p is not None]
    points = np.vstack([trail, np.asarray(marks, float).reshape(-1, 2)])
    if not len(points):
        points = np.zeros((1, 2))
    lo, hi = points.min(axis=0) - picture.margin_m, points.max(axis=0) + picture.margin_m
    fig, ax = plt.subplots(figsize=(8, 8), dpi=110)
    for b in world.buildings:
        minx, miny, maxx, maxy = b.footprint.bounds
        if maxx < lo[0] or minx > hi[0] or maxy < lo[1] or miny > hi[1]:
            continue
        for poly in getattr(b.footprint, "geoms", [b.footprint]):
            x, y = poly.exterior.xy
            ax.fill(x, y, color="#d9d4cc", edgecolor="#a59d92", linewidth=0.5)
    objects = np.asarray(picture.objects, float).reshape(-1, 2)
    if len(objects):
        inside = np.all((objects >= lo) & (objects <= hi), axis=1)
        ax.scatter(objects[inside, 0], objects[inside, 1], s=8, color="#2f7ebc",
                   label=f"graph objects ({int(inside.sum())} here)", zorder=3)
    if len(trail):
        length = float(np.hypot(*np.diff(trail, axis=0).T).sum()) if len(trail) > 1 else 0.0
        ax.plot(trail[:, 0], trail[:, 1], color="#d9480f", linewidth=2, label=f"trajectory ({length:.0f} m)", zorder=4)
        ax.scatter(*trail[0], marker="o", s=60, color="#2b8a3e", label="start", zorder=5)
    if picture.target is not None:
        ax.scatter(*picture.target, marker="*", s=240, color="#c92a2a", label=picture.target_label, zorder=6)
    if picture.goal is not None:
        ax.scatter(*picture.goal, marker="X", s=90, color="#862e9c", label=picture.goal_label, zorder=6)
    contacts = np.asarray(picture.contacts, float).reshape(-1, 2)
    if len(contacts):
        ax.scatter(contacts[:, 0], contacts[:, 1], marker="x", s=80, linewidths=2, color="black",
                   label=f"contacts ({len(contacts)})", zorder=7)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title("\n".join([picture.title, *picture.notes]), fontsize=9)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize=8)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, bbox_inches="tight")
    plt.close(fig)
    return out
