"""The arrival queue: order kept, stale newest-only messages replaced and counted."""

from __future__ import annotations

from shared.aio import ArrivalQueue


async def test_every_message_of_an_ordinary_source_comes_out_in_order():
    queue = ArrivalQueue()
    for k in range(5):
        queue.put("imu", k)
    assert [await queue.get() for _ in range(5)] == [("imu", k) for k in range(5)]
    assert queue.replaced == {}


async def test_a_newest_only_source_keeps_its_newest_unconsumed_message_in_its_place():
    queue = ArrivalQueue()
    queue.put("imu", 1)
    queue.put("lidar", "sweep 1", newest_only=True)
    queue.put("imu", 2)
    queue.put("lidar", "sweep 2", newest_only=True)  # sweep 1 was never taken: replaced
    queue.put("imu", 3)
    got = [await queue.get() for _ in range(4)]
    assert got == [("imu", 1), ("lidar", "sweep 2"), ("imu", 2), ("imu", 3)]
    assert queue.replaced == {"lidar": 1} and queue.qsize() == 0
    # once taken, the next one queues anew
    queue.put("lidar", "sweep 3", newest_only=True)
    assert await queue.get() == ("lidar", "sweep 3")
