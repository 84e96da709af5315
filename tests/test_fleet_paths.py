"""Tests for the fleet's recorded paths (experiments/fleet_paths.py), their figure
(experiments/fleet_figures.py) and the fleet's gymnasium adapter (envs/gym_fleet.py).

The recorder runs on the scripted two-robot fleet of tests/test_fleet_eval.py, whose
every pose is known by hand: robot 0 drives 0.2 m a step along x and ends at step
`END_0`, robot 1 stands at (3, 3) until it is hit at step `END_1`. The gym adapter is
checked against the jitted JAX fleet it wraps, driven with the same keys and actions.
"""

from __future__ import annotations

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.outcomes import Outcome
from experiments import fleet_eval, fleet_figures, fleet_paths
from tests.test_fleet_eval import END_0, END_1, ScriptedPair


def _scripted_episodes(record: int, episodes: int = 3, max_steps: int = 20):
    env = ScriptedPair(contact=True)
    evaluate = fleet_eval.make_fleet_evaluate(
        env,
        lambda params, obs: jnp.zeros(obs.shape[:-1], jnp.int32),
        episodes,
        max_steps,
        record=record,
    )
    ep = jax.jit(evaluate)(None, jax.random.key(0))
    return {k: np.asarray(v) for k, v in ep._asdict().items() if v is not None}


def _expected_poses(rows: int) -> np.ndarray:
    """`[rows, 2, 3]` by hand: robot 0 at x = 0.2 t until END_0, robot 1 at (3, 3)
    until END_1, NaN after each one's end."""
    poses = np.full((rows, 2, 3), np.nan)
    for t in range(rows):
        if t <= END_0:
            poses[t, 0] = (0.2 * t, 0.0, 0.0)
        if t <= END_1:
            poses[t, 1] = (3.0, 3.0, 0.0)
    return poses


def test_recorded_poses_follow_the_script():
    ep = _scripted_episodes(record=2)
    assert ep["poses"].shape == (21, 2, 2, 3)  # max_steps + 1 rows, 2 episodes, 2 robots
    for e in range(2):
        np.testing.assert_allclose(ep["poses"][:, e], _expected_poses(21), atol=1e-6)
    assert "poses" not in _scripted_episodes(record=0)
    with pytest.raises(ValueError, match="record"):
        fleet_eval.make_fleet_evaluate(ScriptedPair(True), lambda p, o: o, 3, 20, record=4)


def test_write_read_round_trip_trims_the_unused_rows(tmp_path):
    seeds = [_scripted_episodes(record=2), _scripted_episodes(record=2)]
    overrides = {"num_robots": 2, "task": "tour"}
    path = fleet_paths.write(tmp_path, seeds, [5, 6], "NDDQN", "e1-fleet", overrides)
    assert path == tmp_path / fleet_paths.FILE
    paths = fleet_paths.read(tmp_path)
    # Both robots' episodes are over after step END_1: rows 0..END_1 remain.
    assert paths["poses"].shape == (2, END_1 + 1, 2, 2, 3)
    np.testing.assert_allclose(paths["poses"][1, :, 0], _expected_poses(END_1 + 1), atol=1e-6)
    np.testing.assert_array_equal(paths["outcome"][0, 0], [Outcome.SUCCESS, Outcome.COLLISION])
    np.testing.assert_array_equal(paths["end_step"][0, 1], [END_0, END_1])
    np.testing.assert_array_equal(paths["robot_collision"][1, 0], [False, True])
    assert paths["outcome"].shape == (2, 2, 2)  # only the recorded episodes are kept
    np.testing.assert_array_equal(paths["seeds"], [5, 6])
    assert paths["policy"] == "NDDQN" and paths["env"] == "e1-fleet"
    assert paths["env_overrides"] == overrides
    track = fleet_paths.robot_track(paths["poses"][0, :, 0], 0)
    np.testing.assert_allclose(track[:, 0], 0.2 * np.arange(END_0 + 1), atol=1e-6)
    with pytest.raises(ValueError, match="recorded poses"):
        fleet_paths.write(tmp_path, [{"outcome": np.zeros((3, 2))}], [0], "x", "e1-fleet", {})


def test_trim_keeps_the_start_row_and_read_refuses_other_files(tmp_path):
    poses = np.full((1, 5, 1, 2, 3), np.nan, np.float32)
    assert fleet_paths.trim(poses).shape == (1, 1, 1, 2, 3)
    poses[0, 3, 0, 1] = 1.0
    assert fleet_paths.trim(poses).shape == (1, 4, 1, 2, 3)
    with pytest.raises(FileNotFoundError, match="experiments.fleet"):
        fleet_paths.read(tmp_path)
    np.savez(tmp_path / fleet_paths.FILE, poses=np.zeros(3))
    with pytest.raises(ValueError, match="not a fleet paths file"):
        fleet_paths.read(tmp_path)


def test_time_marks_and_end_markers_by_hand():
    poses = _expected_poses(END_1 + 1)
    (steps0, xy0), (steps1, xy1) = fleet_figures.time_marks(poses, every=2)
    np.testing.assert_array_equal(steps0, [2, 4])  # robot 0 ends at step 5
    np.testing.assert_allclose(xy0, [[0.4, 0.0], [0.8, 0.0]])
    np.testing.assert_array_equal(steps1, [2, 4, 6])
    np.testing.assert_allclose(xy1, [[3.0, 3.0]] * 3)
    with pytest.raises(ValueError, match="every"):
        fleet_figures.time_marks(poses, every=0)
    assert fleet_figures.end_marker(Outcome.COLLISION, True) == fleet_figures.ROBOT_COLLISION_MARKER
    assert (
        fleet_figures.end_marker(Outcome.COLLISION, False) == fleet_figures.STATIC_COLLISION_MARKER
    )
    assert fleet_figures.end_marker(Outcome.SUCCESS, False) == "o"
    assert fleet_figures.frame_indices(7, 3) == [0, 3, 6]
    assert fleet_figures.frame_indices(8, 3) == [0, 3, 6, 7]


@pytest.fixture(scope="module")
def fleet2():
    import envs

    return envs.make("e1-fleet", num_robots=2)


def test_paths_figure_and_animation_are_written(tmp_path, fleet2):
    seeds = [_scripted_episodes(record=2)]
    fleet_paths.write(tmp_path, seeds, [0], "NDDQN", "e1-fleet", {"num_robots": 2})
    paths = fleet_paths.read(tmp_path)
    figure = fleet_figures.write_paths_figure(tmp_path / fleet_paths.FIGURE, fleet2, paths)
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    gif = tmp_path / "ep.gif"
    frames = fleet_figures.animate_fleet(
        gif, fleet2, paths["poses"][0, :, 0], paths["outcome"][0, 0],
        paths["robot_collision"][0, 0], title="scripted", stride=3,
    )  # fmt: skip
    assert frames == len(fleet_figures.frame_indices(END_1 + 1, 3))
    assert gif.read_bytes()[:6] in (b"GIF87a", b"GIF89a")


def test_gym_fleet_equals_the_jax_fleet(fleet2):
    from envs import gym_fleet
    from envs.gym import seed_key

    genv = gym_fleet.FleetGymEnv(fleet2, max_episode_steps=4)
    assert genv.observation_space.shape == (2, fleet2.observation_size)
    assert genv.action_space.nvec.tolist() == [fleet2.action_size] * 2
    obs, info = genv.reset(seed=3)
    state = jax.jit(fleet2.reset)(seed_key(3))
    np.testing.assert_array_equal(obs, np.asarray(state.obs))
    np.testing.assert_allclose(info["pose"], np.asarray(state.info["robot"].pose), atol=1e-6)
    assert genv.observation_space.contains(obs)
    step = jax.jit(fleet2.step)
    for t in range(4):
        action = np.array([t % fleet2.action_size, 0])
        obs, reward, terminated, truncated, info = genv.step(action)
        state = step(state, jnp.asarray(action, jnp.int32))
        np.testing.assert_allclose(obs, np.asarray(state.obs), atol=1e-6)
        np.testing.assert_allclose(info["rewards"], np.asarray(state.reward), atol=1e-6)
        assert reward == pytest.approx(float(np.sum(np.asarray(state.reward))), abs=1e-5)
        assert terminated is False and truncated == (t == 3)
        assert info["robot_terminated"].shape == (2,) and info["final_obs"].shape == obs.shape
    with pytest.raises(gymnasium.error.ResetNeeded):
        genv.step(np.zeros(2, int))
    genv.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        genv.step(np.array([fleet2.action_size, 0]))
    with pytest.raises(ValueError, match="action"):
        genv.step(np.zeros(3, int))


def test_gym_adapters_refuse_the_wrong_env():
    import envs
    from envs import gym as single
    from envs import gym_fleet

    with pytest.raises(ValueError, match="gym_fleet"):
        single.make("e1-fleet")
    with pytest.raises(ValueError, match="auto_reset"):
        gym_fleet.make("e1-fleet", auto_reset=False)
    with pytest.raises(ValueError, match="not a fleet"):
        gym_fleet.FleetGymEnv(envs.make("grid10"))
    with pytest.raises(ValueError, match="max_episode_steps"):
        gym_fleet.make("e1-fleet", num_robots=2, max_episode_steps=0)
