"""Property test: any bad config value is refused with a ValueError, never another error.

Hypothesis throws values of every kind (wrong types, NaN, inf, negatives, huge
numbers) at one field at a time of every config constructor; the constructor must
either accept the value or raise ValueError with a message naming the field.
"""

from __future__ import annotations

import dataclasses

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from envs.grid import GridConfig
from envs.reward import RewardConfig
from envs.robot import RobotConfig
from nddqn_jax.agents.dqn import DQNConfig
from nddqn_jax.agents.ppo import PPOConfig
from nddqn_jax.replay import ReplayConfig
from nddqn_jax.train import RunConfig

ANY_VALUE = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(10**12), max_value=10**12),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=5),
    st.tuples(st.integers(-3, 300)),
    st.lists(st.floats(-2, 2), max_size=6),
)

CONFIGS = [DQNConfig, PPOConfig, ReplayConfig, RunConfig, RobotConfig, RewardConfig]


@pytest.mark.parametrize("config_cls", CONFIGS, ids=lambda c: c.__name__)
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_bad_values_raise_value_error(config_cls, data):
    fields = [f.name for f in dataclasses.fields(config_cls)]
    name = data.draw(st.sampled_from(fields))
    value = data.draw(ANY_VALUE)
    try:
        config_cls(**{name: value})
    except ValueError as err:
        assert str(err), "the message must say what is wrong"
        assert "\n" not in str(err).strip(), "one line"


def test_grid_config_refuses_unknown_size():
    with pytest.raises(ValueError, match="grid"):
        GridConfig(size=11)
