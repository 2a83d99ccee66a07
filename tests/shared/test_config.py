import json

import pytest

from services.retrieval.config import RetrievalSettings
from shared.config import ConfigError, ServiceSettings, load_settings


def test_defaults_keep_zenoh_on_this_host(monkeypatch):
    monkeypatch.delenv("CAUSALNAV_CONFIG", raising=False)
    settings = load_settings(ServiceSettings)
    z = settings.zenoh
    assert z.multicast_scouting is False
    assert all(e.startswith("tcp/127.0.0.1:") for e in z.connect + z.listen)
    conf = z.to_zenoh()
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]


def test_layers_defaults_then_yaml_then_environment_then_overrides(tmp_path, monkeypatch):
    config = tmp_path / "causalnav.yaml"
    config.write_text(
        "robot: from-yaml\n"
        "health_period_s: 2.5\n"
        "zenoh:\n  connect: ['tcp/127.0.0.1:9000']\n  mode: client\n"
        "retrieval:\n  http_port: 9001\n  http_host: 127.0.0.2\n"
        "graph:\n  ignored: true\n"  # another service's section is not ours
    )
    settings = load_settings(RetrievalSettings, config)
    assert settings.robot == "from-yaml" and settings.health_period_s == 2.5
    assert settings.zenoh.connect == ["tcp/127.0.0.1:9000"] and settings.zenoh.mode == "client"
    assert settings.retrieval.http_port == 9001

    monkeypatch.setenv("CAUSALNAV_ROBOT", "from-env")
    monkeypatch.setenv("CAUSALNAV_RETRIEVAL__HTTP_PORT", "9002")
    monkeypatch.setenv("CAUSALNAV_ZENOH__LISTEN", json.dumps(["tcp/127.0.0.1:9003"]))
    settings = load_settings(RetrievalSettings, config)
    assert settings.robot == "from-env"
    assert settings.retrieval.http_port == 9002
    assert settings.retrieval.http_host == "127.0.0.2"  # the rest of the YAML section survives
    assert settings.zenoh.listen == ["tcp/127.0.0.1:9003"] and settings.zenoh.mode == "client"

    monkeypatch.setenv("CAUSALNAV_CONFIG", str(config))
    assert load_settings(RetrievalSettings).health_period_s == 2.5  # the file from the environment
    assert load_settings(RetrievalSettings, config, robot="explicit").robot == "explicit"


def test_bad_config_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.delenv("CAUSALNAV_CONFIG", raising=False)
    with pytest.raises(ConfigError, match="does not exist"):
        load_settings(ServiceSettings, tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("- a list\n")
    with pytest.raises(ConfigError, match="mapping"):
        load_settings(ServiceSettings, bad)
    bad.write_text("health_period_s: -1\n")
    with pytest.raises(ValueError, match="health_period_s"):
        load_settings(ServiceSettings, bad)
    monkeypatch.setenv("CAUSALNAV_RETRIEVAL__HTTP_PORT", "not a port")
    with pytest.raises(ValueError, match="http_port"):
        load_settings(RetrievalSettings)


def test_one_map_setting_reaches_every_section_and_a_section_may_only_name_the_same_file(tmp_path, monkeypatch):
    from services.graph.config import GraphSettings
    from services.planner.config import PlannerSettings
    from services.sim.config import SimSettings
    from shared.config import describe_error

    monkeypatch.delenv("CAUSALNAV_CONFIG", raising=False)
    town = tmp_path / "town.geojson"
    town.write_text('{"type": "FeatureCollection", "features": []}')
    copy = tmp_path / "elsewhere" / "same.geojson"  # the same bytes at another path: the same map
    copy.parent.mkdir()
    copy.write_bytes(town.read_bytes())
    other = tmp_path / "other.geojson"
    other.write_text('{"type": "FeatureCollection", "features": [], "name": "another town"}')

    monkeypatch.setenv("CAUSALNAV_MAP", str(town))
    for cls, section in ((SimSettings, "sim"), (GraphSettings, "graph"), (PlannerSettings, "planner"),
                         (RetrievalSettings, "retrieval")):
        settings = load_settings(cls)
        assert settings.map == town and getattr(settings, section).map == town
    monkeypatch.setenv("CAUSALNAV_PLANNER__MAP", str(copy))
    assert load_settings(PlannerSettings).planner.map == copy

    monkeypatch.setenv("CAUSALNAV_PLANNER__MAP", str(other))
    with pytest.raises(ValueError) as refused:
        load_settings(PlannerSettings)
    line = describe_error(refused.value)
    assert "\n" not in line and str(other) in line and str(town) in line and "same map" in line

    monkeypatch.delenv("CAUSALNAV_PLANNER__MAP")
    monkeypatch.setenv("CAUSALNAV_MAP", str(tmp_path / "missing.pbf"))
    with pytest.raises(ValueError, match="does not exist"):
        load_settings(PlannerSettings)
    monkeypatch.setenv("CAUSALNAV_MAP", "")  # compose passes an unset variable through as ''
    settings = load_settings(GraphSettings)
    assert settings.map is None and settings.graph.map is None  # the bundled Helsinki
