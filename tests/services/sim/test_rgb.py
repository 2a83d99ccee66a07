import struct
import zlib

import numpy as np

from services.sim.scene import Scene
from services.sim.sensors.camera import Camera
from services.sim.sensors.rgb import SKY, render_rgb, write_png


def test_the_picture_paints_what_the_camera_hit(tmp_path):
    scene = Scene((-50, -50, 50, 50))
    scene.add_extruded_polygon(np.array([[10, -5], [14, -5], [14, 5], [10, 5]]), 6.0, "house")
    person = scene.add_mover_cylinder(0.3, 1.75, "person")
    scene.set_mover_pose(person, 5.0, 2.0)
    camera = Camera()
    frame = camera.render(scene, (0.0, 0.0, 0.0))
    rgb = render_rgb(frame, scene)
    assert rgb.shape == (camera.config.height, camera.config.width, 3) and rgb.dtype == np.uint8
    top = rgb[0, camera.config.width // 2]
    assert np.array_equal(top, SKY.astype(np.uint8))  # straight up-ish: sky
    house = frame.ids == scene.ids_for_key("house")[0]
    people = frame.ids == person
    assert house.any() and people.any()
    # buildings are beige-ish, people red-ish
    assert rgb[house].mean(axis=0)[0] > rgb[house].mean(axis=0)[2]
    assert rgb[people].mean(axis=0)[0] > 1.5 * rgb[people].mean(axis=0)[1]

    path = write_png(tmp_path / "view.png", rgb)
    data = path.read_bytes()
    assert data.startswith(b"\x89PNG\r\n\x1a\n")
    width, height = struct.unpack(">II", data[16:24])
    assert (width, height) == (camera.config.width, camera.config.height)
    # decode the single IDAT back and compare
    start = data.index(b"IDAT") + 4
    length = struct.unpack(">I", data[start - 8 : start - 4])[0]
    raw = zlib.decompress(data[start : start + length])
    rows = np.frombuffer(raw, np.uint8).reshape(height, 1 + width * 3)
    assert (rows[:, 0] == 0).all()
    assert np.array_equal(rows[:, 1:].reshape(height, width, 3), rgb)
