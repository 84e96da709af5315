"""Exported policies act as the JAX policy does: ONNX (onnxruntime) and npz (numpy).

For the DQN family and PPO, on grid10 and on the MJX scene E1, the greedy actions of
onnxruntime and of `nddqn_jax.export`'s numpy forward equal the JAX agent's
`greedy_action` on >= 5000 observations: random ones (in the observation's range and
far outside it) and ones from env episodes with random actions. The parameters come
from the agents' own network initialisers at the paper's widths (256-256-128);
nothing is trained.
An argmax may only differ where the two best outputs are within float32 rounding of
each other (a tie); the tests allow that and require such ties to be rare.
Also: the metadata (observation layout, action table), the file size, the numpy
reader without JAX, and the `python -m experiments.export` CLI and its errors.
"""

from __future__ import annotations

import functools
import json
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from shared_runs import quick_grid_run, shared_env

import envs
from envs import robot as rb
from experiments import export as export_cli
from nddqn_jax import checkpoint, export, networks
from nddqn_jax.agents import dqn, ppo

onnx = pytest.importorskip("onnx")
ort = pytest.importorskip("onnxruntime")

REPO = Path(__file__).resolve().parents[1]
PAPER = (256, 256, 128)
RANDOM_OBS = 3000  # per env, plus the episodes' observations


def _rollout_obs(env, num_envs: int, steps: int, seed: int) -> np.ndarray:
    """Observations of `num_envs` envs acting at random for `steps` steps: [N, O]."""

    def run(key):
        reset_key, act_key = jax.random.split(key)
        state = jax.vmap(env.reset)(jax.random.split(reset_key, num_envs))

        def body(state, k):
            action = jax.random.randint(k, (num_envs,), 0, env.action_size, jnp.int32)
            state = jax.vmap(env.step)(state, action)
            return state, state.obs

        _, obs = jax.lax.scan(body, state, jax.random.split(act_key, steps))
        return jnp.concatenate([state.obs[None], obs], axis=0)

    obs = np.asarray(jax.jit(run)(jax.random.PRNGKey(seed)))
    return obs.reshape(-1, obs.shape[-1])


def _random_obs(robot: rb.RobotConfig, count: int, seed: int) -> np.ndarray:
    """Half in the observation's range (docs/observation.md), half N(0, 2) anywhere."""
    rng = np.random.default_rng(seed)
    s, half = robot.num_sensors, count // 2
    bearing = rng.uniform(-np.pi, np.pi, half)
    omegas = np.asarray(robot.omegas) / robot.max_abs_omega
    plausible = np.concatenate(
        [
            rng.uniform(0, 1, (half, s)),
            rng.uniform(0, 1.5, (half, 1)),
            np.sin(bearing)[:, None],
            np.cos(bearing)[:, None],
            rng.integers(0, 2, (half, 1)),
            rng.choice(omegas, (half, 1)),
        ],
        axis=1,
    )
    wild = rng.normal(0, 2, (count - half, s + 5))
    return np.concatenate([plausible, wild]).astype(np.float32)


class Scene(NamedTuple):
    env: object
    obs: np.ndarray  # [N, O] f32, N >= 5000


@pytest.fixture(scope="module")
def grid_scene():
    env = envs.make("grid10")
    obs = np.concatenate(
        [_rollout_obs(env, 64, 40, 1), _random_obs(env.config.robot, RANDOM_OBS, 2)]
    )
    return Scene(env, obs)


@pytest.fixture(scope="module")
def mjx_scene():
    env = shared_env("e1")  # one MJX build for the session
    obs = np.concatenate([_rollout_obs(env, 16, 24, 3), _random_obs(env.config.robot, 4700, 4)])
    return Scene(env, obs)


def _agent(algo: str, env):
    if algo == "ppo":
        config = ppo.PPOConfig(num_envs=1, rollout_length=8, num_minibatches=2, hidden_sizes=PAPER)
        return config, ppo.make_train(config, env)
    config = dqn.DQNConfig(
        num_envs=1, capacity=64, batch_size=32, hidden_sizes=PAPER, dueling=algo == "dueling"
    )
    return config, dqn.make_train(config, env)


def _params(algo: str, config, env, seed: int):
    """Parameters from the agent's own network initialisers (what `agent.init` draws,
    without resetting envs): the Q-network, or PPO's actor and critic."""
    key = jax.random.PRNGKey(seed)
    obs_size, num_actions = env.observation_size, env.action_size
    if algo == "ppo":
        mlp = networks.MLPConfig(hidden_sizes=config.hidden_sizes, activation=config.activation)
        actor_key, critic_key = jax.random.split(key)
        # PPO's init scales the actor's head down 100x (policy_head_scale) so that the
        # first policy is near uniform; unscaled, the logits are not all near-ties.
        actor = networks.make_mlp(mlp, obs_size, num_actions).init_fn(actor_key)
        critic = networks.make_mlp(mlp, obs_size, 1).init_fn(critic_key)
        return ppo.PPOParams(actor=actor, critic=critic)
    mlp = networks.MLPConfig(hidden_sizes=config.hidden_sizes)
    return networks.make_q_network(obs_size, num_actions, mlp, dueling=config.dueling).init_fn(key)


def _reference(agent, params, obs):
    """The JAX policy at full float32 matmul precision (a GPU's default is TF32)."""
    both = jax.jit(lambda p, o: (agent.action_values(p, o), agent.greedy_action(p, o)))
    with jax.default_matmul_precision("float32"):
        q, action = both(params, obs)
    return np.asarray(q), np.asarray(action)


def _assert_same_greedy(q_ref, a_ref, q, a, what):
    np.testing.assert_allclose(q, q_ref, rtol=1e-4, atol=1e-5 * float(np.max(np.abs(q_ref))))
    top = np.sort(q_ref, axis=-1)[:, -2:]
    tie = top[:, 1] - top[:, 0] <= 1e-5 * np.maximum(1.0, np.abs(top[:, 1]))
    assert np.mean(tie) < 0.001, f"{what}: {np.sum(tie)} near-ties, the test means little"
    differ = np.flatnonzero(np.asarray(a) != a_ref)
    assert np.all(tie[differ]), f"{what}: actions differ at {differ[~tie[differ]][:10]}"


@pytest.mark.parametrize(
    "algo,scene_name",
    [(a, s) for a in ("nddqn", "ppo") for s in ("grid_scene", "mjx_scene")]
    + [("dueling", "mjx_scene")],  # dueling heads, folded into one plain output layer
)
def test_onnx_and_numpy_act_as_the_jax_policy(algo, scene_name, request, tmp_path):
    scene = request.getfixturevalue(scene_name)
    env, obs = scene.env, scene.obs
    assert obs.shape[0] >= 5000 and obs.shape[1] == env.observation_size
    config, agent = _agent(algo, env)
    params = _params(algo, config, env, seed=7)
    activation = config.activation if algo == "ppo" else "relu"
    policy = export_cli.policy_from_params(
        params,
        algo="nddqn" if algo == "dueling" else algo,
        robot=env.config.robot,
        activation=activation,
        dueling=algo == "dueling",
    )
    if algo == "dueling":
        assert params[-1].w.shape[1] == env.action_size + 1
        assert policy.num_actions == env.action_size
    q_ref, a_ref = _reference(agent, params, obs)
    assert len(np.unique(a_ref)) >= 3  # a policy that always does one thing tests little

    _assert_same_greedy(q_ref, a_ref, policy.q_values(obs), policy.act(obs), "numpy")

    path = policy.save_onnx(tmp_path / "policy.onnx")
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    out_name = "logits" if algo == "ppo" else "q_values"
    assert agent.output_name == policy.output_name == out_name
    assert [o.name for o in session.get_outputs()] == [out_name, "action"]
    (inp,) = session.get_inputs()
    assert inp.name == "obs" and inp.type == "tensor(float)" and inp.shape[1] == obs.shape[1]
    q_onnx, a_onnx = session.run(None, {"obs": obs})
    assert a_onnx.dtype == np.int64 and a_onnx.shape == (obs.shape[0],)
    _assert_same_greedy(q_ref, a_ref, q_onnx, a_onnx, "onnx")

    reloaded = export.load_policy(policy.save_npz(tmp_path / "policy.npz"))
    np.testing.assert_array_equal(reloaded.q_values(obs), policy.q_values(obs))
    assert reloaded.metadata == policy.metadata


@pytest.mark.parametrize("scene_name", ["grid_scene", "mjx_scene"])
def test_metadata_describes_the_observation_and_the_actions(scene_name, request, tmp_path):
    env = request.getfixturevalue(scene_name).env
    robot = env.config.robot
    config, _ = _agent("nddqn", env)
    params = _params("nddqn", config, env, 0)
    policy = export_cli.policy_from_params(params, algo="nddqn", robot=robot)
    model = onnx.load(str(policy.save_onnx(tmp_path / "p.onnx")))
    props = {p.key: json.loads(p.value) for p in model.metadata_props}
    spec, actions = props["observation"], props["actions"]
    assert spec["size"] == env.observation_size == len(spec["names"])
    assert spec["names"][robot.num_sensors :] == [
        "target_distance", "target_bearing_sin", "target_bearing_cos", "last_v", "last_omega",
    ]  # fmt: skip
    assert spec["sensor_angles_rad"] == pytest.approx(list(robot.sensor_angles))
    assert (
        spec["distance_scale"]
        == robot.distance_scale
        == (10.0 if scene_name == "grid_scene" else 12.0)
    )
    assert spec["max_range"] == robot.max_range
    table = np.asarray(rb.action_table(robot))
    np.testing.assert_allclose([(a["v"], a["omega"]) for a in actions], table, rtol=1e-6)
    assert [a["name"] for a in actions] == ["forward", "left", "right", "quick left", "quick right"]
    assert props["network"]["sizes"] == [env.observation_size, *PAPER, env.action_size]
    assert policy.command(3) == pytest.approx((robot.speed, 1.0))

    # Policy.observation builds the vector as envs/robot.py does, from metres and radians.
    rng = np.random.default_rng(0)
    n = 50
    pose = np.stack([*rng.uniform(0, 10, (2, n)), rng.uniform(-np.pi, np.pi, n)], axis=1)
    target = rng.uniform(0, 10, (n, 2))
    ranges = rng.uniform(0, 1.2 * robot.max_range, (n, robot.num_sensors))
    last = table[rng.integers(0, len(table), n)]
    want = jax.jit(jax.vmap(functools.partial(rb.observation, robot)))(
        *(jnp.asarray(x, jnp.float32) for x in (pose, target, ranges, last))
    )
    delta = target - pose[:, :2]
    distance = np.linalg.norm(delta, axis=1)
    bearing = np.arctan2(delta[:, 1], delta[:, 0]) - pose[:, 2]
    for k in range(n):
        got = policy.observation(ranges[k], distance[k], bearing[k], *last[k])
        np.testing.assert_allclose(got, np.asarray(want[k]), atol=2e-6)


def test_paper_network_is_small_and_numpy_needs_no_jax(grid_scene, tmp_path):
    env, obs = grid_scene
    config, _ = _agent("nddqn", env)
    params = _params("nddqn", config, env, 1)
    policy = export_cli.policy_from_params(params, algo="nddqn", robot=env.config.robot)
    assert policy.hidden_sizes == PAPER
    onnx_path = policy.save_onnx(tmp_path / "policy.onnx")
    npz_path = policy.save_npz(tmp_path / "policy.npz")
    assert onnx_path.stat().st_size <= 1_000_000
    assert npz_path.stat().st_size <= 1_000_000

    np.save(tmp_path / "obs.npy", obs[:100])
    expected = policy.act(obs[:100])
    script = f"""
import sys
import numpy as np
from nddqn_jax.export import load_policy
obs = np.load({str(tmp_path / "obs.npy")!r})
for path in ({str(npz_path)!r}, {str(onnx_path)!r}):
    policy = load_policy(path)
    actions = policy.act(obs)
    single = policy.act(obs[0])
    v, w = policy.command(single)
    print(" ".join(map(str, actions)))
assert "jax" not in sys.modules, sorted(m for m in sys.modules if m.startswith("jax"))
"""
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.split("\n")
    for line in lines[:2]:
        np.testing.assert_array_equal(np.asarray(line.split(), int), expected)


# -- the CLI ----------------------------------------------------------------------------


def test_cli_exports_a_runs_policy(tmp_path_factory, tmp_path, capsys, grid_scene):
    run = quick_grid_run(tmp_path_factory)
    config = json.loads((run / "config.json").read_text())
    assert export_cli.main([str(run), "--format", "onnx", "--out", str(tmp_path / "p.onnx")]) == 0
    assert export_cli.main([str(run), "--out", str(tmp_path / "p.npz")]) == 0  # from the suffix
    printed = capsys.readouterr().out
    assert "wrote" in printed and "q_values [N, 5]" in printed
    # A folder of runs (runs/e1) stands for its newest run.
    assert export_cli.main([str(run.parent), "--out", str(tmp_path / "newest.npz")]) == 0
    assert f"the newest run in {run.parent}: {run}" in capsys.readouterr().out

    flat, _ = checkpoint.load(checkpoint.latest(run / "checkpoints"))
    env, obs = grid_scene
    assert config["env"] == "grid10"
    agent = dqn.make_train(dqn.DQNConfig(**config["agent"]), env)
    layers = export_cli._flat_layers(flat, ".params")  # [S, ...] leaves, seed 0 first
    params = tuple(networks.Dense(jnp.asarray(w[0]), jnp.asarray(b[0])) for w, b in layers)
    q_ref, a_ref = _reference(agent, params, obs)
    for name in ("p.onnx", "p.npz"):
        policy = export.load_policy(tmp_path / name)
        _assert_same_greedy(q_ref, a_ref, policy.q_values(obs), policy.act(obs), name)
        source = policy.metadata["source"]
        assert source["seed"] == 0 and source["env"] == "grid10" and source["algo"] == "nddqn"
        assert source["checkpoint"] == checkpoint.latest(run / "checkpoints").name
        assert policy.metadata["network"]["sizes"] == [10, 64, 64, 5]


class _TrainState(NamedTuple):
    """The leaves of a training state the export reads."""

    params: Any  # the DQN family's MLPParams or PPO's PPOParams, [S, ...]
    env_steps: jax.Array


def _hand_made_run(run, algo: str, config, seeds: list, first_seed: int, env_steps) -> None:
    """A grid10 run directory of `seeds`' params stacked, as the CLI would leave one."""
    stacked = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *seeds)
    state = _TrainState(stacked, jnp.asarray(env_steps, jnp.int32))
    checkpoint.save(checkpoint.step_path(run / "checkpoints", 3), state, {"host": {"chunk": 3}})
    (run / "config.json").write_text(json.dumps({
        "experiment": "grid", "env": "grid10", "algo": algo, "agent": config.to_dict(),
        "run": {"seed": first_seed, "num_seeds": len(seeds)},
    }))  # fmt: skip


def test_cli_exports_ppo_and_picks_the_seed(tmp_path, grid_scene):
    env, obs = grid_scene
    config, agent = _agent("ppo", env)
    seeds = [_params("ppo", config, env, k) for k in (11, 12)]
    run = tmp_path / "run"
    _hand_made_run(run, "ppo", config, seeds, 3, [100, 200])
    out = tmp_path / "ppo.onnx"
    assert export_cli.main([str(run), "--seed", "4", "--out", str(out)]) == 0
    policy = export.load_policy(out)
    assert policy.output_name == "logits" and policy.metadata["source"]["seed"] == 4
    assert policy.metadata["source"]["env_steps"] == 200
    q_ref, a_ref = _reference(agent, seeds[1], obs)
    _assert_same_greedy(q_ref, a_ref, policy.q_values(obs), policy.act(obs), "ppo seed 4")


def test_cli_exports_a_dueling_run_as_the_plain_network_of_the_same_q(tmp_path, grid_scene):
    """A run trained with dueling heads (`DQNConfig.dueling`) exports the plain network
    whose Q is the dueling one: numpy and ONNX against the agent's own JAX Q-values."""
    env, obs = grid_scene
    config, agent = _agent("dueling", env)
    seeds = [_params("dueling", config, env, k) for k in (5, 6)]
    run = tmp_path / "run"
    _hand_made_run(run, "nddqn", config, seeds, 0, [10, 20])
    q_ref, a_ref = _reference(agent, seeds[1], obs)
    for name in ("d.onnx", "d.npz"):
        assert export_cli.main([str(run), "--seed", "1", "--out", str(tmp_path / name)]) == 0
        policy = export.load_policy(tmp_path / name)
        assert policy.metadata["network"]["sizes"] == [env.observation_size, *PAPER, 5]
        _assert_same_greedy(q_ref, a_ref, policy.q_values(obs), policy.act(obs), name)


def test_cli_errors_are_one_line_and_exit_2(tmp_path_factory, tmp_path, capsys):
    run = quick_grid_run(tmp_path_factory)
    bare, empty = tmp_path / "bare", tmp_path / "empty"
    bare.mkdir()
    empty.mkdir()
    shutil.copy(run / "config.json", bare / "config.json")  # a run with no checkpoint yet
    study = tmp_path / "study"
    (study / "nddqn").mkdir(parents=True)
    (study / "study.json").write_text("{}")
    shutil.copy(run / "config.json", study / "nddqn" / "config.json")
    cases = [
        ([str(tmp_path / "missing")], "no run directory"),
        ([str(empty)], "holds none"),
        ([str(bare)], "has no checkpoint"),
        ([str(run), "--format", "tflite"], "unknown format 'tflite'"),
        ([str(run), "--seed", "5"], "--seed 5 is not a seed"),
        ([str(study)], "is a study"),
    ]
    for argv, message in cases:
        assert export_cli.main([*argv, "--out", str(tmp_path / "x.onnx")]) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("error: ") and message in err and err.count("\n") == 1, err
    assert not (tmp_path / "x.onnx").exists()


def _tied_policy(tied: tuple[int, ...], robot: rb.RobotConfig) -> export.Policy:
    """A policy whose outputs are the same for every observation: 1 at the `tied`
    action indices, 0 elsewhere (a last layer of zero weights and that bias)."""
    rng = np.random.default_rng(0)
    size = robot.num_ranges + 5
    bias = np.zeros(len(robot.omegas), np.float32)
    bias[list(tied)] = 1.0
    layers = [
        (rng.normal(size=(size, 8)).astype(np.float32), np.zeros(8, np.float32)),
        (np.zeros((8, len(bias)), np.float32), bias),
    ]
    return export.Policy(layers, "relu", export_cli.policy_metadata(robot, algo="nddqn"))


@pytest.mark.parametrize("tied", [(1, 3), (0, 4), (0, 1, 2, 3, 4), (2, 4)])
def test_a_tie_goes_to_the_first_index_as_documented(tied, tmp_path):
    """The metadata's `greedy` and docs/deployment.md: "the first index on a tie", as
    `jnp.argmax` (the JAX agent's greedy action) breaks it; numpy and ONNX alike."""
    robot = rb.RobotConfig()
    policy = _tied_policy(tied, robot)
    obs = _random_obs(robot, 64, seed=1)
    values = policy.q_values(obs)
    assert np.all(values[:, list(tied)] == values.max(axis=-1, keepdims=True))  # a real tie
    first = min(tied)
    assert "first index on a tie" in policy.metadata["greedy"]
    assert int(jnp.argmax(jnp.asarray(values[0]))) == first
    np.testing.assert_array_equal(policy.act(obs), np.full(len(obs), first))
    assert policy.act(obs[0]) == first
    onnx_policy = export.load_policy(policy.save_onnx(tmp_path / "tied.onnx"))
    np.testing.assert_array_equal(onnx_policy.act(obs), np.full(len(obs), first))
    npz_policy = export.load_policy(policy.save_npz(tmp_path / "tied.npz"))
    np.testing.assert_array_equal(npz_policy.act(obs), np.full(len(obs), first))
