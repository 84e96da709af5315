"""Tests of envs/gym.py: the gymnasium Env and VectorEnv adapters of the JAX envs.

References are independent of the adapter: gymnasium's own ``check_env`` and
``SyncVectorEnv`` (its autoreset semantics), the JAX env stepped directly, and
hand-computed bounds. One env instance per scene is shared (E1 compiles for seconds).
"""

from __future__ import annotations

import math
import warnings

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import envs
from envs import gym as eg

NOISE = 0.05  # range noise, so that the key (and hence the seed) shows in the obs


@pytest.fixture(scope="module")
def grid():
    return eg.make("grid10", render_mode="rgb_array")


@pytest.fixture(scope="module")
def noisy_grid():
    return eg.make("grid10", range_noise_std=NOISE)


@pytest.fixture(scope="module")
def e1():
    return eg.make("e1", render_mode="rgb_array")


def _check_env_clean(env):
    """check_env, failing on any warning except the one about having no gymnasium spec."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    others = [str(w.message) for w in caught if "spec" not in str(w.message)]
    assert not others, others


def test_check_env_grid10(grid):
    _check_env_clean(grid)


def test_check_env_e1(e1):
    _check_env_clean(e1)


def test_spaces(grid, e1):
    for env in (grid, e1):
        assert env.action_space == gymnasium.spaces.Discrete(5)
        space = env.observation_space
        assert space.dtype == np.float32 and space.shape == (10,)
        np.testing.assert_array_equal(space.low, [0, 0, 0, 0, 0, 0, -1, -1, 0, -1])
        np.testing.assert_array_equal(space.high[[0, 1, 2, 3, 4, 6, 7, 8, 9]], np.ones(9))
    # Distance bound: the 10 m x 10 m map's diagonal over distance_scale = 10.
    assert grid.observation_space.high[5] == pytest.approx(math.sqrt(2), rel=2e-4)
    assert grid.observation_space.high[5] >= math.sqrt(2)


def test_seed_key_matches_jax_and_keeps_high_bits():
    for seed in (0, 7, 2**32 - 1):
        np.testing.assert_array_equal(
            jax.random.key_data(eg.seed_key(seed)), jax.random.key_data(jax.random.key(seed))
        )
    assert not np.array_equal(
        jax.random.key_data(eg.seed_key(2**32)), jax.random.key_data(eg.seed_key(0))
    )
    for bad in (-1, 2**64, 1.5, True):
        with pytest.raises(ValueError, match="seed"):
            eg.seed_key(bad)


def test_seeding_reproducible(noisy_grid):
    env = noisy_grid
    actions = [1, 0, 2, 0, 3]

    def run(seed):
        obs, _ = env.reset(seed=seed)
        trajectory = [obs]
        for action in actions:
            obs, reward, terminated, truncated, _ = env.step(action)
            trajectory.append(obs)
            if terminated or truncated:
                break
        return np.stack(trajectory)

    first = run(11)
    np.testing.assert_array_equal(run(11), first)
    assert not np.array_equal(run(12)[0], first[0])  # the seed reaches the noise key
    # Unseeded resets follow the seeded generator.
    env.reset(seed=5)
    a, _ = env.reset()
    env.reset(seed=5)
    b, _ = env.reset()
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("noise", [0.0, NOISE])
def test_observations_equal_jax_env(noise, grid, noisy_grid):
    env = noisy_grid if noise else grid
    reference = envs.make("grid10", auto_reset=False, range_noise_std=noise)
    actions = [0, 1, 1, 0, 2, 0, 4, 0, 0, 0]
    obs, _ = env.reset(seed=42)
    state = reference.reset(jax.random.key(42))
    np.testing.assert_array_equal(obs, np.asarray(state.obs))
    for action in actions:
        obs, reward, terminated, truncated, info = env.step(action)
        state = reference.step(state, jnp.asarray(action, jnp.int32))
        np.testing.assert_allclose(obs, np.asarray(state.obs), atol=1e-6)
        assert reward == pytest.approx(float(state.reward), abs=1e-5)
        assert terminated == bool(state.done > 0 and state.info["truncation"] == 0)
        if terminated or truncated:
            break


def test_e1_first_observation_equals_jax_env(e1):
    reference = envs.make("e1", auto_reset=False)
    obs, _ = e1.reset(seed=3)
    np.testing.assert_allclose(obs, np.asarray(reference.reset(jax.random.key(3)).obs), atol=1e-6)
    for _ in range(3):
        obs, *_ = e1.step(0)
        assert obs in e1.observation_space


def test_collision_terminates_and_blocks_step(grid):
    grid.reset(seed=0)
    num_steps, terminated, truncated = 0, False, False
    while not (terminated or truncated) and num_steps < 20:
        _, reward, terminated, truncated, info = grid.step(0)  # straight at a wall
        num_steps += 1
    assert terminated and not truncated
    assert info["collision"] == 1.0 and info["timeout"] == 0.0
    # The collision term is paid; the shaping term pays back -Φ(s) = k d(s), since
    # Φ = 0 at a terminal state (docs/reward.md), so the total is the sum of the parts.
    assert info["reward_collision"] == -100.0
    parts = [v for k, v in info.items() if k.startswith("reward_")]
    assert reward == pytest.approx(sum(parts), abs=1e-4)
    assert num_steps == 5  # 0.8 m steps from (1.5, 1.5) along the diagonal
    with pytest.raises(gymnasium.error.ResetNeeded):
        grid.step(0)
    grid.reset(seed=0)
    grid.step(0)  # usable again after reset


def test_timeout_truncates():
    env = eg.make("grid10", max_episode_steps=3)
    env.reset(seed=0)
    results = [env.step(0) for _ in range(3)]
    assert [r[2:4] for r in results] == [(False, False), (False, False), (False, True)]
    obs, _, _, _, info = results[-1]
    assert info["timeout"] == 1.0 and info["collision"] == 0.0
    assert obs in env.observation_space  # the true last observation, to bootstrap from
    with pytest.raises(gymnasium.error.ResetNeeded):
        env.step(0)


def test_bad_inputs(grid):
    with pytest.raises(ValueError, match="auto_reset"):
        eg.make("grid10", auto_reset=True)
    with pytest.raises(ValueError, match="render_mode"):
        eg.make("grid10", render_mode="human")
    with pytest.raises(ValueError, match="num_envs"):
        eg.make_vec("grid10", 0)
    with pytest.raises(ValueError, match="autoreset_mode"):
        eg.make_vec("grid10", 2, autoreset_mode="Disabled")
    with pytest.raises(ValueError, match="auto_reset=False"):
        eg.GymEnv(envs.make("grid10"))
    grid.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        grid.step(5)
    fresh = eg.make("grid10")
    with pytest.raises(gymnasium.error.ResetNeeded):
        fresh.step(0)


def test_render_rgb(grid, e1):
    grid.reset(seed=0)
    frame0 = grid.render()
    grid.step(0)
    frame1 = grid.render()
    for frame in (frame0, frame1, (e1.reset(seed=0), e1.render())[1]):
        assert frame.shape == (400, 400, 3) and frame.dtype == np.uint8
        assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 10  # not blank
        assert (frame.min(axis=-1) < 50).mean() > 0.05  # walls are black
        # The robot's orange (tab:orange is (255, 127, 14)).
        orange = (frame[..., 0] > 200) & (np.abs(frame[..., 1].astype(int) - 127) < 30)
        assert orange.sum() > 20
    assert not np.array_equal(frame0, frame1)  # the robot moved
    assert eg.make("grid10").render() is None  # render_mode None


def _gym_reference(num_envs, mode, **overrides):
    """gymnasium's SyncVectorEnv over our single envs: the reference autoreset semantics."""
    return SyncVectorEnv(
        [lambda: eg.make("grid10", **overrides) for _ in range(num_envs)],
        autoreset_mode=mode,
    )


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_vector_autoreset_matches_sync_vector_env(mode):
    num_envs = 2
    vec = eg.make_vec("grid10", num_envs, autoreset_mode=mode, max_episode_steps=4)
    ref = _gym_reference(num_envs, mode, max_episode_steps=4)
    assert vec.metadata["autoreset_mode"] == mode
    assert vec.observation_space == ref.observation_space
    assert vec.action_space == ref.action_space
    obs, _ = vec.reset(seed=0)
    ref_obs, _ = ref.reset(seed=0)
    np.testing.assert_array_equal(obs, ref_obs)
    # Env 0 drives straight (it would hit the wall at step 5): time-outs at step 4;
    # env 1 turns quick left: collisions at step 3.
    actions = np.array([[0, 3]] * 16)
    ends = {"terminated": 0, "truncated": 0}
    for action in actions:
        obs, reward, terminated, truncated, info = vec.step(action)
        ref_obs, ref_reward, ref_term, ref_trunc, ref_info = ref.step(action)
        np.testing.assert_allclose(obs, ref_obs, atol=1e-6)
        np.testing.assert_allclose(reward, ref_reward, atol=1e-4)
        np.testing.assert_array_equal(terminated, ref_term)
        np.testing.assert_array_equal(truncated, ref_trunc)
        ends["terminated"] += int(terminated.sum())
        ends["truncated"] += int(truncated.sum())
        if mode == AutoresetMode.SAME_STEP and "final_obs" in ref_info:
            np.testing.assert_array_equal(info["_final_obs"], ref_info["_final_obs"])
            for i in np.flatnonzero(ref_info["_final_obs"]):
                np.testing.assert_allclose(
                    info["final_obs"][i], ref_info["final_obs"][i], atol=1e-6
                )
            np.testing.assert_array_equal(
                info["final_info"]["collision"][ref_info["_final_obs"]],
                ref_info["final_info"]["collision"][ref_info["_final_obs"]],
            )
        else:
            assert "final_obs" not in info
    assert ends["terminated"] >= 2 and ends["truncated"] >= 2  # both kinds exercised


def test_vector_matches_single_env_seeds(noisy_grid):
    vec = eg.make_vec("grid10", 3, range_noise_std=NOISE)
    obs, _ = vec.reset(seed=100)
    assert obs.shape == (3, 10) and obs.dtype == np.float32
    for i in range(3):
        single, _ = noisy_grid.reset(seed=100 + i)
        np.testing.assert_array_equal(obs[i], single)
    assert not np.array_equal(obs[0], obs[1])
    obs, reward, terminated, truncated, info = vec.step(np.array([0, 1, 2]))
    assert obs.shape == (3, 10) and reward.shape == (3,)
    assert terminated.dtype == np.bool_ and truncated.dtype == np.bool_
    assert info["pose"].shape == (3, 3) and info["_success"].all()
    # A partial reset leaves the other envs alone.
    after, _ = vec.reset(seed=7, options={"reset_mask": np.array([False, True, False])})
    np.testing.assert_array_equal(after[[0, 2]], obs[[0, 2]])
    np.testing.assert_array_equal(after[1], noisy_grid.reset(seed=8)[0])
    with pytest.raises(ValueError, match="actions"):
        vec.step(np.array([0, 5, 0]))


def test_vector_render():
    vec = eg.make_vec("grid10", 2, render_mode="rgb_array")
    vec.reset(seed=0)
    frames = vec.render()
    assert len(frames) == 2 and all(f.shape == (400, 400, 3) for f in frames)


def test_jitted_functions_compile_once():
    env = eg.make("grid10", max_episode_steps=3)
    vec = eg.make_vec("grid10", 2, max_episode_steps=3)
    for seed in range(2):
        env.reset(seed=seed)
        vec.reset(seed=seed)
        for t in range(3):
            env.step(t % 5)
        for _ in range(7):  # through NEXT_STEP resets
            vec.step(np.array([0, 1]))
    assert env._step_fn._cache_size() == 1 and env._reset_fn._cache_size() == 1
    assert vec._step_fn._cache_size() == 1 and vec._reset_fn._cache_size() == 1
