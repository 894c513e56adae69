"""Config validation: bad values raise ConfigError naming the field and the value; JSON round trip."""

from __future__ import annotations

import dataclasses
import json

import pytest

from tandem.config import (
    REGIONS,
    ConfigError,
    EnvConfig,
    OSCConfig,
    PhysicsConfig,
    Rect,
    SceneConfig,
    load_config,
    save_config,
)


def _raises_naming(fn, field: str, value: str) -> str:
    with pytest.raises(ConfigError) as info:
        fn()
    msg = str(info.value)
    assert field in msg, msg
    assert value in msg, msg
    return msg


@pytest.mark.parametrize("dt", [-0.001, 0.0, 0.001, 0.0051, 0.01])
def test_physics_timestep_out_of_range(dt):
    _raises_naming(lambda: PhysicsConfig(timestep=dt), "physics.timestep", repr(dt))


@pytest.mark.parametrize("dt", [0.002, 0.0025, 0.005])
def test_physics_timestep_in_range_accepted(dt):
    assert PhysicsConfig(timestep=dt).timestep == dt


def test_unknown_cone():
    _raises_naming(lambda: PhysicsConfig(cone="round"), "physics.cone", "'round'")


def test_unknown_solver():
    _raises_naming(lambda: PhysicsConfig(solver="magic"), "physics.solver", "'magic'")


def test_box_footprint_larger_than_bin():
    msg = _raises_naming(lambda: SceneConfig(box_footprint=(0.2, 0.5)), "scene.box_footprint", "(0.2, 0.5)")
    assert "bin" in msg


def test_box_footprint_reversed_range():
    _raises_naming(lambda: SceneConfig(box_footprint=(0.3, 0.2)), "scene.box_footprint", "(0.3, 0.2)")


@pytest.mark.parametrize("n", [0, 3])
def test_n_boxes(n):
    _raises_naming(lambda: SceneConfig(n_boxes=n), "scene.n_boxes", repr(n))


def test_asymmetric_bin_and_shared_region_rejected():
    _raises_naming(lambda: SceneConfig(bin_center=(-0.3, 0.05)), "scene.bin_center", "(-0.3, 0.05)")
    _raises_naming(lambda: SceneConfig(shared=Rect(x=(0.1, 0.4), y=(-0.1, 0.2))), "scene.shared", "0.2")


@pytest.mark.parametrize("hz", [30.0, 150.0, 300.0, 0.0])
def test_control_hz_must_divide_physics_rate(hz):
    # physics rate 200 Hz at the default 5 ms step
    _raises_naming(lambda: EnvConfig(control_hz=hz), "env.control_hz", repr(hz))


def test_control_hz_divisor_accepted():
    cfg = EnvConfig(control_hz=50.0, policy_hz=10.0)
    assert cfg.substeps_per_control == 4
    assert cfg.controls_per_policy == 5
    assert cfg.substeps_per_policy == 20


def test_policy_hz_must_divide_control_hz():
    _raises_naming(lambda: EnvConfig(policy_hz=30.0), "env.policy_hz", "30.0")


def test_osc_gains_positive():
    _raises_naming(lambda: OSCConfig(kp_pos=-1.0), "osc.kp_pos", "-1.0")
    _raises_naming(lambda: OSCConfig(max_ori_error=0.0), "osc.max_ori_error", "0.0")


def test_unknown_region():
    with pytest.raises(ConfigError) as info:
        SceneConfig().region("nowhere")
    assert "'nowhere'" in str(info.value)
    for name in REGIONS:  # the message lists the accepted names
        assert name in str(info.value)


def test_regions_resolve_and_right_only_mirrors_left_only():
    s = SceneConfig()
    assert s.region("left_only") == s.left_only
    assert s.region("shared") == s.shared
    r = s.region("right_only")
    assert r.x == s.left_only.x
    assert r.y == (-s.left_only.y[1], -s.left_only.y[0])


def test_save_load_round_trip(tmp_path):
    cfg = EnvConfig(
        num_envs=7,
        control_hz=50.0,
        policy_hz=10.0,
        scene=SceneConfig(n_boxes=2, box_height=(0.1, 0.2), left_only=Rect(x=(0.3, 0.5), y=(0.2, 0.4))),
        physics=PhysicsConfig(timestep=0.004, cone="elliptic", impratio=5.0),
        osc=OSCConfig(kp_pos=400.0, kp_null=0.0),
    )
    path = tmp_path / "sub" / "config.json"
    save_config(cfg, path)
    assert path.exists()
    assert not [p for p in path.parent.iterdir() if p.name != "config.json"], "temp file left behind"
    loaded = load_config(EnvConfig, path)
    assert loaded == cfg
    assert isinstance(loaded.scene.left_only, Rect)
    assert isinstance(loaded.scene.box_height, tuple)
    # and the default one
    save_config(EnvConfig(), path)
    assert load_config(EnvConfig, path) == EnvConfig()


def test_load_corrupt_json_names_path(tmp_path):
    path = tmp_path / "broken.json"
    path.write_text('{"num_envs": 4, ')
    with pytest.raises(ConfigError) as info:
        load_config(EnvConfig, path)
    assert str(path) in str(info.value)


def test_load_missing_file_names_path(tmp_path):
    path = tmp_path / "absent.json"
    with pytest.raises(ConfigError) as info:
        load_config(EnvConfig, path)
    assert str(path) in str(info.value)


def test_load_validates_values(tmp_path):
    path = tmp_path / "bad.json"
    data = dataclasses.asdict(EnvConfig())
    data["physics"]["timestep"] = 0.02
    path.write_text(json.dumps(data))
    with pytest.raises(ConfigError, match="physics.timestep"):
        load_config(EnvConfig, path)


def test_load_unknown_field(tmp_path):
    path = tmp_path / "extra.json"
    data = dataclasses.asdict(EnvConfig())
    data["scene"]["colour"] = "red"
    path.write_text(json.dumps(data))
    with pytest.raises(ConfigError, match="colour"):
        load_config(EnvConfig, path)


@pytest.mark.parametrize("text", ['{"num_envs": "4"}', '{"scene": 5}'], ids=["str-for-int", "int-for-config"])
def test_load_wrong_types_raise_config_error(tmp_path, text):
    path = tmp_path / "typed.json"
    path.write_text(text)
    with pytest.raises(ConfigError):
        load_config(EnvConfig, path)
