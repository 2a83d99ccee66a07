"""Sensor models of the simulator, as pure cores.

* `Lidar` / `LidarConfig` (`lidar.py`): a spinning LiDAR over `services.sim.scene.Scene`;
  `Lidar.scan` → points, intensity and truth ids in the sensor frame.
* `Camera` / `CameraConfig` (`camera.py`): a pinhole camera rendering an instance-id image;
  `Detector` / `DetectorConfig`: what an open-vocabulary detector makes of it
  (`shared.messages.Detections2D`, with the ground truth behind every detection).
* `inertial.py`: GNSS, IMU and wheel odometry.

The names above are imported lazily, so `services.sim.sensors.inertial` does not pull in
open3d.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "Camera": "camera",
    "CameraConfig": "camera",
    "CameraFrame": "camera",
    "DetectionTruth": "camera",
    "Detector": "camera",
    "DetectorConfig": "camera",
    "DetectorOutput": "camera",
    "VisibleInstance": "camera",
    "intrinsics": "camera",
    "Lidar": "lidar",
    "LidarConfig": "lidar",
    "LidarScan": "lidar",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value
