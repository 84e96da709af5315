"""The host loop: resume equals an uninterrupted run, SIGINT saves, NaN stops, CLI works."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from nddqn_jax import checkpoint, distributed, train
from nddqn_jax.agents import dqn
from nddqn_jax.logs import read_csv

SMALL = dict(
    num_envs=4,
    iterations_per_chunk=16,
    updates_per_iteration=1,
    learning_starts=32,
    batch_size=16,
    capacity=512,
    hidden_sizes=(16,),
)
CHUNK_STEPS = 4 * 16
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def agent():
    return dqn.make_train(dqn.preset("nddqn", **SMALL), envs.make("grid10"))


def _run(agent, out, chunks, resume=False, **kwargs):
    config = train.RunConfig(
        total_env_steps=chunks * CHUNK_STEPS,
        num_seeds=2,
        checkpoint_every=2,
        success_window=10,
        stop_at_threshold=False,
    )
    return train.run(agent, config, out, resume=resume, progress=False, **kwargs)


def _comparable(rows):
    skip = {"wall_s", "env_steps_per_s"}
    return [{k: v for k, v in r.items() if k not in skip} for r in rows]


def test_resume_equals_uninterrupted_run(agent, tmp_path):
    whole = _run(agent, tmp_path / "whole", 4)
    _run(agent, tmp_path / "split", 2)
    resumed = _run(agent, tmp_path / "split", 4, resume=True)
    for a, b in zip(
        jax.tree_util.tree_leaves(whole.state),
        jax.tree_util.tree_leaves(resumed.state),
        strict=True,
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert _comparable(read_csv(tmp_path / "whole" / "metrics.csv")) == _comparable(
        read_csv(tmp_path / "split" / "metrics.csv")
    )
    assert read_csv(tmp_path / "whole" / "episodes.csv") == read_csv(
        tmp_path / "split" / "episodes.csv"
    )
    assert len(read_csv(tmp_path / "whole" / "metrics.csv")) == 4 * 2  # chunks x seeds


def test_resume_refuses_another_config(agent, tmp_path):
    _run(agent, tmp_path, 1)
    other = dqn.make_train(dqn.preset("no-per", **SMALL), envs.make("grid10"))
    with pytest.raises(checkpoint.CheckpointError):
        _run(other, tmp_path, 2, resume=True)
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        _run(agent, tmp_path / "empty", 2, resume=True)


def test_sigint_finishes_the_chunk_and_checkpoints(agent, tmp_path):
    def interrupt(chunk, rows):
        if chunk == 1:
            os.kill(os.getpid(), signal.SIGINT)

    with pytest.raises(train.TrainingInterrupted, match="--resume"):
        _run(agent, tmp_path, 6, on_chunk=interrupt)
    latest = checkpoint.latest(tmp_path / "checkpoints")
    assert latest is not None and latest.name.endswith("000000001.npz")
    assert len(read_csv(tmp_path / "metrics.csv")) == 2  # chunk 1, both seeds
    # ... and the interrupted run resumes to the same end as an uninterrupted one.
    resumed = _run(agent, tmp_path, 3, resume=True)
    whole = _run(agent, tmp_path / "whole", 3)
    np.testing.assert_array_equal(
        np.asarray(resumed.state.params[0].w), np.asarray(whole.state.params[0].w)
    )


def test_nonfinite_loss_stops_with_the_last_good_checkpoint(agent, tmp_path):
    # The online weights turn NaN at the start of chunk 3, after chunks 1 and 2 were
    # checkpointed (checkpoint_every=1): the run must stop there, name chunk 2's
    # checkpoint as the last good one, and that checkpoint must load, finite.
    def poisoned_chunk(state):
        poison = state.env_steps >= 2 * CHUNK_STEPS
        params = jax.tree_util.tree_map(lambda p: jnp.where(poison, jnp.nan, p), state.params)
        return agent.train_chunk(state._replace(params=params))

    config = train.RunConfig(
        total_env_steps=6 * CHUNK_STEPS,
        num_seeds=2,
        checkpoint_every=1,
        success_window=10,
        stop_at_threshold=False,
    )
    with pytest.raises(train.NonFiniteError, match="non-finite") as err:
        train.run(agent._replace(train_chunk=poisoned_chunk), config, tmp_path, progress=False)
    message = str(err.value)
    assert "in chunk 3 " in message and "seed(s) [0, 1]" in message, message
    # Nothing of chunk 3 was written: no checkpoint, no metrics rows.
    ckpt_dir = tmp_path / "checkpoints"
    assert [chunk for chunk, _ in checkpoint.list_checkpoints(ckpt_dir)] == [1, 2]
    assert len(read_csv(tmp_path / "metrics.csv")) == 2 * 2  # chunks 1-2 x seeds
    named = Path(message.split("last good checkpoint: ")[1].strip())
    assert named == checkpoint.latest(ckpt_dir), message
    state, meta = checkpoint.load(named)
    assert meta["host"]["chunk"] == 2
    params = [v for k, v in state.items() if "params" in k]
    assert params and all(np.all(np.isfinite(v)) for v in params)


def test_converged_at_needs_the_rate_to_stay_above():
    rows = [
        {
            "seed": 0,
            "moving_success": r,
            "env_steps": i,
            "total_episodes": i,
            "wall_s": i,
            "chunk": i,
        }
        for i, r in enumerate([0.5, 0.95, 0.7, 0.92, 0.97])
    ]
    assert train.converged_at(rows, 0, 0.9)["env_steps"] == 3
    assert train.converged_at(rows[:3], 0, 0.9) is None


def test_run_config_validation():
    with pytest.raises(ValueError, match="num_seeds"):
        train.RunConfig(num_seeds=0)
    with pytest.raises(ValueError, match="success_threshold"):
        train.RunConfig(success_threshold=1.5)


def _cli(*args, cwd):
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run(
        [sys.executable, "-m", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )


@pytest.mark.parametrize("experiment", ["experiments.grid", "experiments.e1"])
@pytest.mark.slow
def test_quick_run_writes_every_output(tmp_path, experiment):
    out = tmp_path / "run"
    proc = _cli(experiment, "--quick", "--no-progress", "--out", str(out), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "Failed to import warp" not in proc.stdout
    for name in (
        "config.json",
        "metrics.csv",
        "episodes.csv",
        "eval.json",
        "eval_paths.npz",
        "reward_curve.png",
        "paths.png",
        "summary.md",
    ):
        assert (out / name).is_file(), name
    assert checkpoint.latest(out / "checkpoints") is not None
    evaluation = json.loads((out / "eval.json").read_text())
    assert 0.0 <= evaluation["aggregate"]["success_rate"]["mean"] <= 1.0


@pytest.mark.parametrize(
    "args, message",
    [
        (["--seeds", "0"], "--seeds must be >= 1"),
        (["--env", "grid11"], "unknown env"),
        (["--resume"], "--resume needs --out"),
    ],
)
def test_cli_errors_are_one_line(tmp_path, args, message):
    proc = _cli("experiments.grid", "--quick", "--no-progress", *args, cwd=tmp_path)
    assert proc.returncode == 2
    assert message in proc.stderr
    assert "Traceback" not in proc.stderr


SHARDED_SCRIPT = """
import sys, numpy as np, jax
import envs
from nddqn_jax import train
from nddqn_jax.agents import dqn
assert jax.device_count() == 2, jax.devices()
agent = dqn.make_train(dqn.preset("nddqn", **{small}), envs.make("grid10"))
config = train.RunConfig(total_env_steps={steps}, num_seeds=2, checkpoint_every=100,
                         success_window=10, stop_at_threshold=False)
result = train.run(agent, config, sys.argv[1], progress=False)
np.save(sys.argv[2], np.asarray(result.state.params[0].w))
"""


def test_seeds_sharded_over_two_devices_match_one_device(agent, tmp_path):
    script = SHARDED_SCRIPT.format(small=repr(SMALL), steps=2 * CHUNK_STEPS)
    env = dict(
        os.environ,
        PYTHONPATH=str(REPO),
        XLA_FLAGS="--xla_force_host_platform_device_count=2",
    )
    proc = subprocess.run(
        [sys.executable, "-c", script, str(tmp_path / "sharded"), str(tmp_path / "w.npy")],
        env=env, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    single = _run(agent, tmp_path / "single", 2)
    np.testing.assert_allclose(
        np.load(tmp_path / "w.npy"), np.asarray(single.state.params[0].w), rtol=1e-5, atol=1e-6
    )


EMPTY_LEAF_SCRIPT = """
import jax, jax.numpy as jnp, numpy as np
from nddqn_jax import train
assert jax.device_count() == 2, jax.devices()
state = {"w": jnp.arange(8.0).reshape(4, 2), "empty": jnp.zeros((4, 0, 2))}
shardings = train._shardings(jax.eval_shape(lambda: state), 4)
step = train.jit_over_seeds(lambda s: ({**s, "w": 2 * s["w"]}, jnp.sum(s["w"])), 4, shardings)
state = jax.device_put(state, shardings)
for _ in range(3):  # the second call gets the first's outputs back
    state, total = step(state)
np.testing.assert_array_equal(np.asarray(state["w"]), 8 * np.arange(8.0).reshape(4, 2))
np.testing.assert_array_equal(np.asarray(total), 4 * np.arange(8.0).reshape(4, 2).sum(1))
"""


def test_sharded_seeds_take_back_their_own_outputs_with_empty_leaves():
    # E1's states hold zero-size mover arrays, which XLA may return replicated: the
    # next chunk must still accept them (it once raised a sharding mismatch).
    env = dict(
        os.environ, PYTHONPATH=str(REPO), XLA_FLAGS="--xla_force_host_platform_device_count=2"
    )
    proc = subprocess.run(
        [sys.executable, "-c", EMPTY_LEAF_SCRIPT], env=env, capture_output=True, text=True,
        timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]


KILLED_SCRIPT = """
import sys
import envs
from nddqn_jax import train
from nddqn_jax.agents import dqn
agent = dqn.make_train(dqn.preset("nddqn", **{small}), envs.make("grid10"))
config = train.RunConfig(total_env_steps={steps}, num_seeds=2, checkpoint_every=1,
                         success_window=10, stop_at_threshold=False, keep_checkpoints=2)
train.run(agent, config, sys.argv[1], progress=False)
"""


@pytest.mark.slow
def test_kill_9_leaves_a_loadable_checkpoint_and_resume_matches(agent, tmp_path):
    import time

    out = tmp_path / "killed"
    script = KILLED_SCRIPT.format(small=repr(SMALL), steps=400 * CHUNK_STEPS)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen([sys.executable, "-c", script, str(out)], env=env)
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline:
            found = checkpoint.list_checkpoints(out / "checkpoints")
            if found and found[-1][0] >= 3:
                break
            assert proc.poll() is None, "the run ended before it could be killed"
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)  # at an arbitrary point, maybe mid-write
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    latest = checkpoint.latest(out / "checkpoints")
    chunk = int(latest.stem.split("_")[-1])
    resumed = _run(agent, out, chunk + 2, resume=True)
    whole = _run(agent, tmp_path / "whole", chunk + 2)
    for a, b in zip(
        jax.tree_util.tree_leaves(whole.state.params),
        jax.tree_util.tree_leaves(resumed.state.params),
        strict=True,
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert _comparable(read_csv(out / "metrics.csv")) == _comparable(
        read_csv(tmp_path / "whole" / "metrics.csv")
    )


def test_each_seed_of_a_multi_seed_run_is_its_own_single_run(agent, tmp_path, full_optimisation):
    # Seeds run side by side (a loop over seeds on the CPU, vmap elsewhere) compute
    # what each seed computes alone: seed k of a 2-seed run from base seed 0 is the
    # 1-seed run from base seed k, bit for bit on the CPU as a run compiles them (with
    # XLA's backend optimisations off the two programs differ in the last bit).
    both = _run(agent, tmp_path / "both", 2)
    for k in range(2):
        config = train.RunConfig(
            total_env_steps=2 * CHUNK_STEPS, num_seeds=1, seed=k, checkpoint_every=2,
            success_window=10, stop_at_threshold=False,
        )  # fmt: skip
        alone = train.run(agent, config, tmp_path / f"alone{k}", progress=False)
        for got, want in zip(
            jax.tree.leaves(both.state.params), jax.tree.leaves(alone.state.params), strict=True
        ):
            if jax.default_backend() == "cpu":
                np.testing.assert_array_equal(np.asarray(got)[k], np.asarray(want)[0])
            else:
                np.testing.assert_allclose(np.asarray(got)[k], np.asarray(want)[0], rtol=1e-5)


def test_over_seeds_matches_vmap_for_one_and_several_seeds():
    def fn(w, x):
        return {"y": jnp.tanh(x @ w), "s": jnp.sum(w)}

    rng = np.random.default_rng(0)
    for num_seeds in (1, 3):
        w = jnp.asarray(rng.normal(size=(num_seeds, 4, 5)), jnp.float32)
        x = jnp.asarray(rng.normal(size=(num_seeds, 2, 4)), jnp.float32)
        got = jax.jit(train.over_seeds(fn, num_seeds))(w, x)
        want = {"y": np.tanh(np.einsum("sij,sjk->sik", x, w)), "s": np.sum(w, axis=(1, 2))}
        assert got["y"].shape == (num_seeds, 2, 5) and got["s"].shape == (num_seeds,)
        np.testing.assert_allclose(got["y"], want["y"], rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(got["s"], want["s"], rtol=1e-5)


def test_training_compile_options_move_buffers_not_values(agent):
    # `compiler_options()` changes how XLA lays the loop-carried buffers out (fewer
    # copies in the compiled chunk), never a value: four chunks, across learning_starts,
    # bit for bit the same state and metrics with the options and without.
    options = train.compiler_options()
    assert options == train.CPU_COMPILER_OPTIONS  # this suite runs on the CPU
    init = jax.jit(agent.init)(train.seed_keys(0, 1)[0])
    lowered = jax.jit(agent.train_chunk).lower(init)
    plain, tuned = lowered.compile(), lowered.compile(options)
    assert tuned.as_text().count(" copy(") < plain.as_text().count(" copy(")
    states = {"plain": init, "tuned": init}
    for _ in range(4):
        outs = {}
        for name, chunk in (("plain", plain), ("tuned", tuned)):
            states[name], metrics, records = chunk(states[name])
            outs[name] = jax.tree.leaves((states[name], metrics, records))
        for a, b in zip(outs["plain"], outs["tuned"], strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert int(states["tuned"].num_updates) > 0


def test_compiler_options_fall_back_to_none_when_xla_refuses_them(monkeypatch):
    train.compiler_options.cache_clear()
    monkeypatch.setattr(distributed, "CPU_COMPILER_OPTIONS", {"xla_cpu_no_such_option": True})
    try:
        with pytest.warns(UserWarning, match="xla_cpu_no_such_option"):
            assert train.compiler_options() == {}
    finally:
        train.compiler_options.cache_clear()
