"""envs/registry.py and envs/__init__.py: names, defaults, overrides, errors."""

from __future__ import annotations

import dataclasses

import pytest
from brax.envs.base import Env

import envs
from envs import registry
from envs import robot as rb
from envs.grid import GridConfig, GridEnv
from envs.reward import RewardConfig

GRIDS = ("grid10", "grid20", "grid30", "grid10-random", "grid20-random", "grid30-random")


def test_grid_envs_are_registered():
    assert set(GRIDS) <= set(envs.list_envs())
    assert list(envs.list_envs()) == sorted(envs.list_envs())
    assert "random" in envs.describe("grid10-random")


def test_default_configs():
    config = envs.default_config("grid20")
    assert isinstance(config, GridConfig) and config.size == 20 and not config.random_maps
    assert config.robot.distance_scale == 20.0
    assert envs.default_config("grid30-random").random_maps
    # Each call is a fresh value, not a shared mutable default.
    assert envs.default_config("grid10") == envs.default_config("grid10")


def test_make_returns_a_brax_env():
    env = envs.make("grid10")
    assert isinstance(env, GridEnv) and isinstance(env, Env)


def test_unknown_name_lists_valid_names():
    with pytest.raises(ValueError) as err:
        envs.make("grid11")
    assert "grid11" in str(err.value)
    for name in GRIDS:
        assert name in str(err.value)
    with pytest.raises(ValueError, match="grid10"):
        envs.default_config("nope")


def test_unknown_override_lists_valid_keys():
    with pytest.raises(ValueError) as err:
        envs.make("grid10", max_rnage=5.0)
    message = str(err.value)
    assert "max_rnage" in message and "max_range" in message and "auto_reset" in message


def test_overrides_top_level_nested_and_presets():
    env = envs.make("grid10", max_range=3.0, goal=50.0, auto_reset=False)
    assert env.config.robot.max_range == 3.0
    assert env.config.reward.goal == 50.0 and env.config.auto_reset is False
    # Untouched fields keep the env's defaults (distance scale of grid10).
    assert env.config.robot.distance_scale == 10.0
    assert envs.make("grid10", reward="paper").config.reward == RewardConfig.paper()
    robot = rb.RobotConfig(max_range=2.0, distance_scale=10.0)
    assert envs.make("grid10", robot=robot).config.robot == robot
    # A whole nested config plus a field of it: the field wins on top of the given one.
    config = registry.apply_overrides(
        envs.default_config("grid10"), {"robot": robot, "radius": 0.25}
    )
    assert config.robot.max_range == 2.0 and config.robot.radius == 0.25


def test_reward_presets_and_the_shaping_gamma_override():
    config = envs.default_config("grid10")
    assert config.reward == RewardConfig() and config.reward.distance == "geodesic"
    # The previous default stays available by name, for old results.
    progress = registry.apply_overrides(config, {"reward": "progress"}).reward
    assert progress == RewardConfig.progress()
    assert (progress.safe_to_safe, progress.unsafe_to_safe, progress.progress_gain) == (5, 10, 5)
    # The learner's γ goes in as a field of reward, on top of a preset in the same call.
    for overrides in ({"shaping_gamma": 0.99}, {"reward": "shaped", "shaping_gamma": 0.99}):
        reward = registry.apply_overrides(config, overrides).reward
        assert reward == dataclasses.replace(RewardConfig(), shaping_gamma=0.99)
    assert registry.apply_overrides(config, {"distance": "euclidean"}).reward.distance == (
        "euclidean"
    )
    # The MJX scenes default to the Euclidean distance, which their "shaped" preset
    # keeps, and refuse the geodesic one.
    scene = envs.default_config("e1")
    assert scene.reward == dataclasses.replace(RewardConfig(), distance="euclidean")
    assert registry.apply_overrides(scene, {"reward": "shaped"}).reward == scene.reward
    with pytest.raises(ValueError, match="euclidean"):
        registry.apply_overrides(scene, {"distance": "geodesic"})
    assert registry.apply_overrides(scene, {"reward": "paper"}).reward == RewardConfig.paper()
    for bad, field in ((0.0, "shaping_gamma"), (1.5, "shaping_gamma"), ("0.9", "shaping_gamma")):
        with pytest.raises(ValueError, match=field):
            registry.apply_overrides(config, {"shaping_gamma": bad})
    with pytest.raises(ValueError, match="distance"):
        registry.apply_overrides(config, {"distance": "manhattan"})


def test_bad_values_and_presets_raise_value_error():
    with pytest.raises(ValueError, match="max_range"):
        envs.make("grid10", max_range=-1.0)
    with pytest.raises(ValueError, match="preset"):
        envs.make("grid10", reward="nope")
    with pytest.raises(ValueError, match="committed"):
        envs.make("grid10", size=11)


@dataclasses.dataclass(frozen=True)
class _Inner:
    shared: int = 1


@dataclasses.dataclass(frozen=True)
class _Outer:
    a: _Inner = dataclasses.field(default_factory=_Inner)
    b: _Inner = dataclasses.field(default_factory=_Inner)


def test_ambiguous_nested_key_raises():
    with pytest.raises(ValueError, match="ambiguous"):
        registry.apply_overrides(_Outer(), {"shared": 2})


def _toy_factory(config):
    return ("built", config)


def test_register_lazy_and_duplicates():
    name = "_test-toy"
    try:
        # Lazy strings are resolved only by make(): a missing module is no error yet.
        envs.register(name, "not_a_module_anywhere:factory", _Outer)
        with pytest.raises(ModuleNotFoundError):
            envs.make(name)
        with pytest.raises(ValueError, match="already registered"):
            envs.register(name, _toy_factory, _Outer)
        envs.register(name, "envs.grid:make_env", "envs.grid:GridConfig", overwrite=True)
        assert isinstance(envs.make(name, max_range=2.5), GridEnv)
        envs.register(name, _toy_factory, _Inner, overwrite=True)
        assert envs.make(name, shared=3) == ("built", _Inner(shared=3))
        envs.register(name, "no_colon", _Outer, overwrite=True)
        with pytest.raises(ValueError, match="module:attr"):
            envs.make(name)
    finally:
        registry._REGISTRY.pop(name, None)
    assert name not in envs.list_envs()


def test_the_shaped_preset_is_each_envs_own_default():
    # The MJX scenes' default reward is the shaped one with the Euclidean distance
    # (no geodesic field there); `reward="shaped"` must give that, not an error.
    from envs.registry import apply_overrides

    for name in envs.list_envs():
        config = envs.default_config(name)
        assert apply_overrides(config, {"reward": "shaped"}).reward == config.reward, name
    assert apply_overrides(envs.default_config("e1"), {"reward": "shaped"}).reward.distance == (
        "euclidean"
    )


def test_size_override_moves_the_distance_scale_unless_the_robot_is_given():
    # The observation's distance feature is scaled by the map size (grid.default_config).
    assert envs.make("grid10", size=20).config.robot.distance_scale == 20.0
    assert envs.default_config("grid20").robot == envs.make("grid10", size=20).config.robot
    base = envs.default_config("grid10-random")
    follow = registry.apply_overrides(base, {"size": 30, "max_range": 5.0}).robot
    assert follow == rb.RobotConfig(distance_scale=30.0, max_range=5.0)
    # A robot or a scale of the caller's is kept.
    own = rb.RobotConfig(distance_scale=3.0)
    assert registry.apply_overrides(base, {"size": 20, "robot": own}).robot == own
    assert registry.apply_overrides(base, {"robot": own, "size": 20}).robot == own
    kept = registry.apply_overrides(base, {"size": 20, "robot": rb.RobotConfig()}).robot
    assert kept.distance_scale == 10.0
    scale = registry.apply_overrides(base, {"size": 20, "distance_scale": 7.0}).robot
    assert scale.distance_scale == 7.0
    mine = dataclasses.replace(base, robot=own)
    assert envs.make("grid10-random", config=mine, size=20, num_maps=1).config.robot == own
    # A map file ignores size, and so does its scale.
    file_config = envs.default_config("grid-file")
    moved = registry.apply_overrides(file_config, {"map_path": "m.txt", "size": 20})
    assert moved.robot.distance_scale == 10.0
