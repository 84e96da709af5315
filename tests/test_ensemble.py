"""Tests for experiments.ensemble: the mean-Q policy against numpy, the members' checks,
and the ensemble of one network twice against that network's own evaluation."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import ensemble
from nddqn_jax import networks
from tests.shared_runs import quick_grid_run


def test_mean_q_policy_takes_the_argmax_of_the_members_mean_q():
    rng = np.random.default_rng(0)
    sizes = (4, 8, 3)
    members = [
        tuple(networks.Dense(jnp.asarray(rng.normal(size=(i, o)), jnp.float32),
                             jnp.asarray(rng.normal(size=o), jnp.float32))
              for i, o in zip(sizes[:-1], sizes[1:], strict=True))
        for _ in range(3)
    ]  # fmt: skip
    stacked = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *members)
    obs = rng.normal(size=(200, 4)).astype(np.float32)

    def numpy_q(params):
        h = np.maximum(obs @ np.asarray(params[0].w) + np.asarray(params[0].b), 0.0)
        return h @ np.asarray(params[1].w) + np.asarray(params[1].b)

    qs = np.stack([numpy_q(p) for p in members])
    want = np.argmax(qs.mean(axis=0), axis=-1)
    got = np.asarray(jax.jit(ensemble.mean_q_policy(networks.apply))(stacked, obs))
    np.testing.assert_array_equal(got, want)
    # The mean is not any one member's choice everywhere: the test can tell them apart.
    assert all(np.any(np.argmax(q, axis=-1) != want) for q in qs)


def _config(**changes):
    config = {"algo": "nddqn", "env": "e2", "env_overrides": {"sensor_angles": [0.0]},
              "agent": {"hidden_sizes": [256, 256, 128], "dueling": False}}  # fmt: skip
    return {**config, **changes}


def test_members_must_share_env_robot_and_network():
    ensemble.check_members([_config(), _config()], ["a", "b"])
    cases = [
        (_config(env="e1"), "b differs from a in env"),
        (_config(env_overrides={"sensor_angles": [0.0, 1.0]}), "env_overrides"),
        (_config(agent={"hidden_sizes": [64], "dueling": False}), "agent.hidden_sizes"),
        (_config(algo="ppo"), "trains PPO"),
    ]
    for other, message in cases:
        with pytest.raises(ValueError, match=message):
            ensemble.check_members([_config(), other], ["a", "b"])


def test_one_network_twice_acts_as_that_network(tmp_path_factory, tmp_path, capsys):
    """The mean of two copies of a seed's Q is its Q: the ensemble drives the run's own
    tours (its evaluation key, its episode count) to the run's own outcomes."""
    run = quick_grid_run(tmp_path_factory)
    assert ensemble.main([str(run), str(run), "--out", str(tmp_path)]) == 0
    table = json.loads((tmp_path / "ensemble.json").read_text())
    own = json.loads((run / "eval.json").read_text())["pooled"]
    main = table["main"]
    assert main["episodes"] == 2 * own["episodes"] == main["members"]["episodes"]
    for key in ("successes", "legs_reached", "legs_attempted"):
        assert main[key] == 2 * own[key] == main["members"][key]
    assert len(table["members"]) == 2 and "random_goals" not in table  # grids: no random goals
    assert "| main | ensemble |" in capsys.readouterr().out
