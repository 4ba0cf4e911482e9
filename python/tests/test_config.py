"""Configs: genepi's own format, checked by the simulator's serde types; errors name the field."""

import json

import pytest

import genepi
from genepi import config
from genepi.env import RoadEnv, VectorRoad, parallel_env


def field_of(cfg, **kw):
    with pytest.raises(genepi.ConfigError) as e:
        VectorRoad(segments=1, config=cfg, **kw)
    assert str(e.value).startswith(f"invalid config: {e.value.field}: "), str(e.value)
    return e.value.field


def test_defaults_are_the_simulators():
    c = config.resolve()
    assert c["road"]["length_m"] == 2000.0
    assert c["road"]["speed_limit"] == pytest.approx(36.11)
    assert c["traffic"]["vehicles"] == 10
    assert c["traffic"]["initial_speed"] == {"kind": "uniform", "low": 28.0, "high": 36.0}
    assert c["reward"] == {"collision_penalty": 10.0, "collision_penalty_per_mps": 0.2}
    assert c["idm"]["time_headway_s"] == 1.5
    assert config.resolve(vehicles=7)["traffic"]["vehicles"] == 7


def test_unknown_names_are_refused_with_their_path():
    assert field_of({"road": {"lenght_m": 500.0}}) == "road.lenght_m"
    assert field_of({"traffic": {"events": {"hard_braking": {"probabilty": 0.1}}}}) == "traffic.events.hard_braking.probabilty"
    assert field_of({"roads": {}}) == "roads"
    assert field_of({"motivation": {"risk_threshold": {"kind": "normall", "mean": 1.5, "std": 0.1}}}) == "motivation.risk_threshold"
    assert field_of({"motivation": {"risk_threshold": {"kind": "uniform", "low": 1.0, "hihg": 2.0}}}) == "motivation.risk_threshold"


def test_values_of_the_wrong_kind_name_their_field():
    assert field_of({"road": {"length_m": "long"}}) == "road.length_m"
    assert field_of({"road": {"substeps": 2.5}}) == "road.substeps"
    assert field_of({"road": {"substeps": -1}}) == "road.substeps"
    assert field_of({"road": 3}) == "road"
    assert field_of({"traffic": {"events": {"dense_entry": []}}}) == "traffic.events.dense_entry"


def test_invalid_values_name_their_field():
    assert field_of({"road": {"speed_limit": -1.0}}) == "road.speed_limit"
    assert field_of({"road": {"substeps": 0}}) == "road.substeps"
    assert field_of({"episode": {"max_decisions": 0}}) == "episode.max_decisions"
    # The paper's text: N(1.5, 2) draws negative accepted risks.
    assert field_of({"motivation": {"risk_threshold": {"kind": "normal", "mean": 1.5, "std": 2.0}}}) == "motivation.risk_threshold"
    assert field_of({"motivation": {"desired_speed_factor": {"kind": "per_agent", "values": [1.0, 1.0]}}}, vehicles=3).startswith(
        "motivation.desired_speed_factor"
    )
    assert field_of({"traffic": {"initial_speed": {"kind": "uniform", "low": 28.0, "high": 80.0}}}) == "traffic.initial_speed"
    assert field_of({"idm": {"max_acceleration": 0.0}}) == "idm.max_acceleration"
    assert field_of(None, scenario="highway") == "scenario"
    assert field_of(None, vehicles=20_000_000) == "traffic.vehicles"  # refused before anything is allocated
    with pytest.raises(genepi.ConfigError) as e:
        VectorRoad(segments=1, vehicles=0)
    assert e.value.field == "vehicles"
    with pytest.raises(genepi.ConfigError) as e:
        VectorRoad(segments=1, config={"road": {"length_m": float("nan")}})
    assert e.value.field == "config"  # JSON has no NaN: refused before the simulator sees it


def test_every_env_refuses_bad_configs_at_construction():
    bad = {"reward": {"collision_penalty": -1.0}}
    for make in (lambda: parallel_env(config=bad), lambda: RoadEnv(config=bad), lambda: VectorRoad(config=bad)):
        with pytest.raises(genepi.ConfigError) as e:
            make()
        assert e.value.field == "reward.collision_penalty"
    with pytest.raises(genepi.ConfigError) as e:
        RoadEnv(vehicles=4, ego=4)
    assert e.value.field == "ego"


def test_toml_file_text_and_a_runs_config(tmp_path):
    text = """
[run]
agents = 4
seed = 3
[road]
length_m = 1500.0
[traffic]
initial_speed = { kind = "uniform", low = 20.0, high = 25.0 }
[traffic.events.hard_braking]
probability = 0.0
[learner]
batch_size = 32
"""
    path = tmp_path / "config.toml"
    path.write_text(text)
    from_file = config.resolve(path)
    assert from_file == config.resolve(str(path)) == config.resolve(text)
    assert from_file["road"]["length_m"] == 1500.0
    assert from_file["traffic"]["initial_speed"] == {"kind": "uniform", "low": 20.0, "high": 25.0}
    assert from_file["traffic"]["events"]["hard_braking"]["probability"] == 0.0
    env = parallel_env(config=path, vehicles=4)
    assert env.config == config.resolve(path, vehicles=4)
    with pytest.raises(genepi.ConfigError) as e:
        config.resolve(tmp_path / "missing.toml")
    assert e.value.field == "config"
    with pytest.raises(genepi.ConfigError) as e:
        config.resolve("[road\nlength_m = 1")
    assert e.value.field == "config"
    (tmp_path / "typo.toml").write_text("[road]\nspeed_limt = 30.0\n")
    with pytest.raises(genepi.ConfigError) as e:
        config.resolve(tmp_path / "typo.toml")
    assert e.value.field == "road.speed_limt"


def test_scenarios_change_the_road():
    het = config.resolve(scenario="heterogeneity", vehicles=9)
    assert het["traffic"]["vehicles"] == 5 and het["road"]["length_m"] == 6000.0
    assert het["motivation"]["risk_threshold"] == {"kind": "per_agent", "values": [1.5, 2.0, 1.8, 1.6, 1.4]}
    paper = config.resolve(scenario="paper")
    assert all(paper["traffic"]["events"][k]["probability"] == 0.0 for k in paper["traffic"]["events"])
    # The resolved config round-trips: fed back, it gives itself.
    assert config.resolve(json.loads(json.dumps(paper))) == paper
