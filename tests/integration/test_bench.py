"""`causalnav bench` end to end (slow: minutes in lockstep): the exploration builds and caches
the graph, episodes run through every service with goals in words, the tables come out."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from services.sim.tasks import dump_tasks, load_tasks


def small_tasks(tmp_path, per_range: int, count: int):
    """`count` small tasks made for the default map, buildings first: a building is always in
    the graph (from the map), so an episode tests the stack, not whether perception happened
    to see one object on the way."""
    made = tmp_path / "made.json"
    subprocess.run([sys.executable, "-m", "services.sim.make_tasks", "--out", str(made), "--per-range", str(per_range),
                    "--area-m", "300"], check=True, timeout=300)
    small = sorted((t for t in load_tasks(made) if t.range == "small"), key=lambda t: t.target.kind != "building")
    return dump_tasks(small[:count], tmp_path / "tasks.json")


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_the_benchmark_explores_once_runs_episodes_and_writes_the_tables(tmp_path):
    tasks = small_tasks(tmp_path, per_range=1, count=1)
    out, cache = tmp_path / "out", tmp_path / "cache"
    run = subprocess.run([sys.executable, "-m", "shared.cli", "bench", "--tasks", str(tasks), "--variants",
                          "causalnav,flat", "--trials", "1", "--explore-area", "tasks+10", "--out", str(out),
                          "--cache", str(cache)],
                         capture_output=True, text=True, timeout=1700)
    text = run.stdout + run.stderr
    assert run.returncode == 0, text[-4000:]
    summary = json.loads(run.stdout.strip().splitlines()[-1])
    assert summary == json.loads((out / "summary.json").read_text())
    # explored once: the second variant's graph is the first one's, from the cache
    assert text.count("== exploration: the autopilot drives") == 1 and "cached graph" in text
    assert len(list(cache.glob("graph-*.sqlite"))) == 1
    for variant in ("causalnav", "flat"):
        row = summary["table1"][variant]["small"]
        assert row["episodes"] == 1 and {"SR", "SPL", "CC", "TL", "episodes", "SR_3m", "SPL_3m", "grounding_10m",
                                         "grounding_3m", "targets_seen", "failures"} <= set(row)
    assert summary["table1"]["causalnav"]["small"]["SR"] == 100.0, text[-4000:]
    assert summary["realtime_factor"] > 0.2
    assert summary["table4"]["loop_sensor_to_command"]["samples"] > 0
    for name in ("table1.md", "table1.csv", "table1.png", "table4.md", "latency.png", "ablation.md", "ablation.png"):
        assert (out / name).exists(), name
    assert summary["ablation"]["defaults"]["tasks"] == 1
    # a picture of each episode
    assert len(list((out / "runs" / "causalnav-0" / "episodes").glob("*.png"))) == 1


@pytest.mark.slow
@pytest.mark.timeout(2400)
def test_a_run_cut_short_goes_on_from_its_first_unscored_task_with_resume(tmp_path):
    tasks = small_tasks(tmp_path, per_range=2, count=2)
    out, cache = tmp_path / "out", tmp_path / "cache"
    command = [sys.executable, "-m", "shared.cli", "bench", "--tasks", str(tasks), "--variants", "causalnav",
               "--trials", "1", "--no-ablation", "--explore-area", "tasks+10", "--out", str(out), "--cache", str(cache)]
    run = subprocess.run(command, capture_output=True, text=True, timeout=1100)
    assert run.returncode == 0, (run.stdout + run.stderr)[-4000:]
    record = out / "runs" / "causalnav-0" / "episodes.json"
    whole = json.loads(record.read_text())
    assert [r["index"] for r in whole["results"]] == [0, 1]

    # as if the run had been stopped after its first episode
    record.write_text(json.dumps({**whole, "results": whole["results"][:1], "finished": False}))
    run = subprocess.run(command + ["--resume"], capture_output=True, text=True, timeout=1100)
    text = run.stdout + run.stderr
    assert run.returncode == 0, text[-4000:]
    assert "1 of 2 episodes scored" in text and "cached graph" in text
    resumed = json.loads(record.read_text())
    assert resumed["finished"] and [r["task_id"] for r in resumed["results"]] == [t["task_id"] for t in whole["results"]]
    # the second episode ran again, as episode 1 (its seeds), and was scored; the first was not rerun
    assert resumed["results"][0] == whole["results"][0]
    assert resumed["results"][1]["index"] == 1
    assert (out / "runs" / "causalnav-0" / "services-from-1.log").exists()
    summary = json.loads(run.stdout.strip().splitlines()[-1])
    assert summary["table1"]["causalnav"]["small"]["episodes"] == 2
