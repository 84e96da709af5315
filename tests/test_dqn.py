"""The DQN-family agent: switches, seeds under vmap, tracing, and learning on grid10."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from nddqn_jax import replay, train
from nddqn_jax.agents import dqn
from nddqn_jax.evaluate import make_evaluate

SMALL = dict(
    num_envs=8,
    iterations_per_chunk=20,
    updates_per_iteration=1,
    learning_starts=64,
    batch_size=32,
    capacity=2_048,
    hidden_sizes=(32, 32),
)


@pytest.fixture(scope="module")
def grid10():
    return envs.make("grid10")


def test_presets_set_the_switches():
    assert dqn.preset("nddqn").algorithm == "nddqn"
    assert (dqn.preset("no-nstep").n_step, dqn.preset("no-nstep").algorithm) == (1, "no-nstep")
    assert not dqn.preset("no-per").prioritized
    assert not dqn.preset("no-double").double
    base = dqn.preset("dqn")
    assert (base.double, base.prioritized, base.n_step) == (False, False, 1)
    # Everything but the switches stays at the paper's values (its Table 1; docs/training.md).
    for name in ("no-nstep", "no-per", "no-double", "dqn"):
        a, b = dataclasses.asdict(dqn.preset(name)), dataclasses.asdict(dqn.preset("nddqn"))
        differing = {k for k in a if a[k] != b[k]}
        assert differing <= {"double", "prioritized", "n_step"}
    paper = dqn.DQNConfig()
    assert (paper.hidden_sizes, paper.learning_rate, paper.batch_size) == (
        (256, 256, 128),
        5e-4,
        64,
    )
    assert (paper.gamma, paper.tau, paper.capacity, paper.n_step) == (0.95, 0.001, 50_000, 3)
    assert (paper.alpha, paper.beta0, paper.epsilon_start, paper.epsilon_end) == (
        0.6,
        0.4,
        1.0,
        0.05,
    )


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("n_step", 0, "n_step"),
        ("gamma", 0.0, "gamma"),
        ("gamma", 1.5, "gamma"),
        ("batch_size", 100, "batch_size"),
        ("tau", 0.0, "tau"),
        ("alpha", -0.1, "alpha"),
        ("learning_rate", -1.0, "learning_rate"),
        ("loss", "l1", "loss"),
        ("hidden_sizes", (0,), "hidden"),
        ("double", 1, "double"),
    ],
)
def test_config_rejects_bad_values(field, value, match):
    with pytest.raises(ValueError, match=match):
        dqn.DQNConfig(**{"capacity": 64, field: value})


def test_unknown_preset_and_field():
    with pytest.raises(ValueError, match="unknown DQN preset"):
        dqn.preset("rainbow")
    with pytest.raises(ValueError, match="unknown DQNConfig field"):
        dqn.preset("nddqn", n_steps=3)


def test_dql_switch_gives_the_max_target_and_double_the_double_target():
    rng = np.random.default_rng(0)
    q_target, q_online = (jnp.asarray(rng.normal(size=(16, 5)), jnp.float32) for _ in range(2))
    reward = jnp.asarray(rng.normal(size=16), jnp.float32)
    discount = jnp.full((16,), 0.9, jnp.float32)
    no_double = dqn.td_targets(dqn.preset("no-double"), q_target, q_online, reward, discount)
    expected_max = np.asarray(reward) + 0.9 * np.asarray(q_target).max(axis=1)
    np.testing.assert_allclose(np.asarray(no_double), expected_max, rtol=1e-6)
    double = dqn.td_targets(dqn.preset("nddqn"), q_target, q_online, reward, discount)
    picked = np.asarray(q_target)[np.arange(16), np.asarray(q_online).argmax(axis=1)]
    np.testing.assert_allclose(np.asarray(double), np.asarray(reward) + 0.9 * picked, rtol=1e-6)
    assert not np.allclose(np.asarray(double), expected_max)


def test_ablation_switches_reach_the_state(grid10):
    no_nstep = dqn.make_train(dqn.preset("no-nstep", **SMALL), grid10).init(jax.random.PRNGKey(0))
    assert no_nstep.nstep.action.shape[0] == 1  # one-step window
    per = dqn.make_train(dqn.preset("nddqn", **SMALL), grid10).init(jax.random.PRNGKey(0))
    assert per.nstep.action.shape[0] == 3 and per.replay.tree is not None
    uniform = dqn.make_train(dqn.preset("no-per", **SMALL), grid10).init(jax.random.PRNGKey(0))
    assert uniform.replay.tree is None


def test_per_off_samples_uniformly_with_unit_weights(grid10):
    agent = dqn.make_train(dqn.preset("no-per", **SMALL), grid10)
    state = jax.jit(agent.train_chunk)(agent.init(jax.random.PRNGKey(1)))[0]
    size = int(state.replay.size)
    assert size > 0
    draws = jax.vmap(lambda k: replay.sample(state.replay, k, 32, 0.4))(
        jax.random.split(jax.random.PRNGKey(2), 400)
    )
    _, indices, weights = draws
    np.testing.assert_array_equal(np.asarray(weights), 1.0)
    counts = np.bincount(np.asarray(indices).ravel(), minlength=size)
    assert counts[size:].sum() == 0  # never an empty slot
    expected = indices.size / size
    assert counts.min() > 0.5 * expected and counts.max() < 1.5 * expected


def test_train_chunk_traces_once_and_counts(grid10, trace_counter):
    config = dqn.preset("nddqn", **SMALL)
    agent = dqn.make_train(config, grid10)
    chunk, counter = trace_counter(agent.train_chunk)
    state = agent.init(jax.random.PRNGKey(0))
    for k in range(3):
        state, metrics, records = chunk(state)
        assert int(metrics.env_steps) == (k + 1) * config.num_envs * config.iterations_per_chunk
    assert counter.count == 1
    assert records.done.shape == (config.iterations_per_chunk, config.num_envs)
    assert int(metrics.updates) == config.iterations_per_chunk * config.updates_per_iteration
    assert not bool(metrics.nonfinite)
    # Every finished episode is accounted for by exactly one outcome.
    assert int(metrics.episodes) == int(
        metrics.successes + metrics.collisions + metrics.timeouts
    ) + int(jnp.sum(records.done & (records.outcome == 3)))


def test_vmapped_seeds_differ_and_seed_k_equals_a_single_run(grid10):
    agent = dqn.make_train(dqn.preset("nddqn", **SMALL), grid10)
    keys = train.seed_keys(5, 3)
    vmapped = jax.jit(jax.vmap(agent.init))(keys)
    chunk = jax.jit(jax.vmap(agent.train_chunk))
    for _ in range(2):
        vmapped, _, _ = chunk(vmapped)
    # The seeds explore differently: the epsilon-greedy action streams in replay
    # differ, not only the weights (which differ by the init keys alone). grid10's
    # start is fixed, so these streams are what the seed's run key decides.
    actions = np.asarray(vmapped.replay.storage.action)
    size = int(vmapped.replay.size[0])
    assert size > 100
    for a, b in ((0, 1), (1, 2), (0, 2)):
        assert np.mean(actions[a, :size] != actions[b, :size]) > 0.5, (a, b)
    single = jax.jit(agent.init)(jax.random.PRNGKey(6))  # seed 5 + 1
    single_chunk = jax.jit(agent.train_chunk)
    for _ in range(2):
        single, _, _ = single_chunk(single)
    for a, b in zip(
        jax.tree_util.tree_leaves(single.params),
        jax.tree_util.tree_leaves(jax.tree_util.tree_map(lambda x: x[1], vmapped.params)),
        strict=True,
    ):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(
        np.asarray(single.replay.storage.action), np.asarray(vmapped.replay.storage.action[1])
    )


# The agent's own loss, targets, priorities and soft update are checked against numpy
# after one update on a hand-filled replay in tests/test_agent_wiring.py.


# Budget of the learning test, in chunks of 100 iterations x 16 envs = 1600 env steps.
# On a loaded 2-core CPU seeds 0, 1 and 2 of this config first reach greedy success at
# chunks 8-10 and keep it from chunks 12-14 on; the budget leaves ~2x margin. The run
# stops once two evaluations in a row succeed: compiling, not stepping, is the cost.
LEARNING_CHUNKS = 30


def test_nddqn_learns_grid10(grid10):
    """NDDQN (a 64-64 network) learns to reach grid10's goal greedily, near the optimum.

    The one learning check of the DQN family; the ablation switches' wiring is checked
    exactly in tests/test_agent_wiring.py and above.
    """
    config = dqn.preset(
        "nddqn",
        num_envs=16,
        iterations_per_chunk=100,
        updates_per_iteration=4,
        learning_starts=500,
        epsilon_decay_steps=10_000,
        epsilon_end=0.01,
        beta_steps=32_000,
        hidden_sizes=(64, 64),
        learning_rate=1e-3,
    )
    agent = dqn.make_train(config, grid10)
    evaluate = jax.jit(make_evaluate(grid10, agent.greedy_action, 4, 120))
    state = agent.init(jax.random.PRNGKey(0))
    assert float(jnp.mean(evaluate(state.params, jax.random.PRNGKey(9)).outcome == 0)) == 0.0
    chunk = jax.jit(agent.train_chunk)
    greedy, returns_per_chunk = [], []
    while len(greedy) < LEARNING_CHUNKS and greedy[-2:] != [1.0, 1.0]:
        state, metrics, _ = chunk(state)
        assert not bool(metrics.nonfinite)
        returns_per_chunk.append(float(metrics.return_sum) / max(int(metrics.episodes), 1))
        result = evaluate(state.params, jax.random.PRNGKey(9))
        greedy.append(float(jnp.mean(result.outcome == 0)))
    assert greedy[-2:] == [1.0, 1.0], f"greedy success {greedy}, returns {returns_per_chunk}"
    assert int(jnp.max(result.length)) <= 2 * grid10.fewest_steps
    # The epsilon-greedy episodes improve too: a success pays +100, a crash -100.
    assert returns_per_chunk[-1] > returns_per_chunk[0] + 50, returns_per_chunk


def _adam_steps(config: dqn.DQNConfig, count: int) -> np.ndarray:
    """The parameter change of each of `count` updates under a constant gradient of 1."""
    optimizer = dqn.make_optimizer(config)
    params = jnp.zeros((), jnp.float32)
    state = optimizer.init(params)
    steps = []
    for _ in range(count):
        with jax.numpy_dtype_promotion("standard"):  # optax's own arithmetic, as the agent
            updates, state = optimizer.update(jnp.ones((), jnp.float32), state, params)
        params = params + updates
        steps.append(-float(updates))
    return np.asarray(steps)


def test_learning_rate_anneals_linearly_to_its_end():
    # Under a constant gradient Adam's bias-corrected step is exactly its rate (m̂ = g,
    # v̂ = g², up to eps), so each update's size reads off the schedule.
    constant = dqn.DQNConfig(learning_rate=1e-2)
    np.testing.assert_allclose(_adam_steps(constant, 5), 1e-2, rtol=1e-4)
    # 40 env steps over 4 envs at 2 updates per iteration: 20 updates of decay.
    annealed = dataclasses.replace(
        constant, learning_rate_end=1e-3, learning_rate_decay_steps=40, num_envs=4,
        updates_per_iteration=2,
    )  # fmt: skip
    assert annealed.learning_rate_decay_updates == 20
    expected = 1e-2 + (1e-3 - 1e-2) * np.minimum(np.arange(26), 20) / 20
    np.testing.assert_allclose(_adam_steps(annealed, 26), expected, rtol=1e-4)


@pytest.mark.parametrize(
    "field, value", [("learning_rate_end", 0.0), ("learning_rate_decay_steps", 0)]
)
def test_learning_rate_anneal_rejects_bad_values(field, value):
    with pytest.raises(ValueError, match=field):
        dqn.DQNConfig(**{field: value})


def test_a_swept_rate_refuses_an_anneal(grid10):
    config = dqn.DQNConfig(**SMALL, learning_rate_end=1e-4)
    with pytest.raises(ValueError, match="learning_rate_end"):
        dqn.make_train(config, grid10, traced=("learning_rate",))
