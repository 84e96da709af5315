"""experiments/bench/learner.py and learner_profile.py: the FLOP count, the rows, the ratio,
the flag plumbing, the profile's pieces."""

from __future__ import annotations

import argparse

import jax
import pytest

from experiments.bench import SUBCOMMANDS, learner, learner_profile
from nddqn_jax import networks


def _args(**overrides) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    learner.add_arguments(parser)
    args = parser.parse_args([])
    for name, value in overrides.items():
        setattr(args, name, value)
    return args


def test_registered():
    assert SUBCOMMANDS["learner"] == "experiments.bench.learner"


def test_flops_per_update_by_hand():
    # A 3-4-2 network at batch 5, counted by hand (2 FLOPs per multiply-add):
    # one forward: 2*5*(3*4) + 2*5*(4*2) = 120 + 80 = 200;
    # backward: weight gradients 120 + 80, input gradient of layer 2 only 80 -> 280;
    # Double DQN: online(s) + online(s') + target(s') = 600, plus the backward -> 880.
    params = networks.init(jax.random.key(0), (3, 4, 2))
    shapes = learner.layer_shapes(params)
    assert shapes == [(3, 4), (4, 2)]
    flops = learner.flops_per_update(shapes, 5)
    assert flops == {"forward": 200, "forwards": 600, "backward": 280, "total": 880}
    # Without double Q (the -DQL switch) there is no online pass on s'.
    assert learner.flops_per_update(shapes, 5, double=False)["total"] == 400 + 280
    assert learner.largest_layer(shapes) == (3, 4)


def test_paper_network_flops():
    # 10-256-256-128-5 at batch 64: 12.99 MFLOP a forward, 64.63 MFLOP an update.
    shapes = [(10, 256), (256, 256), (256, 128), (128, 5)]
    flops = learner.flops_per_update(shapes, 64)
    assert flops["forward"] == 2 * 64 * (2560 + 65536 + 32768 + 640)
    assert flops["total"] == 5 * flops["forward"] - 2 * 64 * 2560
    assert learner.largest_layer(shapes) == (256, 256)


@pytest.mark.parametrize("shape, per_iteration", [((8, 8), 2 * 4 * 64), ((6, 3), 4 * 4 * 18)])
def test_ceiling_loop_counts_its_matmuls(shape, per_iteration):
    # Square: one [B, i] x [i, i] matmul per iteration; non-square: x @ W @ W^T, two.
    call, flops = learner.ceiling_loop(4, shape, 50)
    call()
    assert flops == per_iteration * 50


@pytest.mark.slow
def test_rows_exist_with_positive_rates_and_ratio_measured_over_ceiling():
    args = _args(env="grid10", hidden_sizes="16,16", updates=16, repeats=2)
    result = learner.measure_rows(args)
    rows = {r["row"]: r for r in result["rows"]}
    timed = ["learner", "train_chunk", "learner, default copies", "train_chunk, default copies"]
    assert list(rows) == ["ceiling", *timed]  # on the CPU, where the copy option is in use
    ceiling = rows["ceiling"]
    assert ceiling["ratio"] == 1.0 and ceiling["gflop_per_s"] > 0
    # The ceiling's updates/s is its FLOP/s over the update's FLOPs.
    assert ceiling["updates_per_s"] == pytest.approx(
        ceiling["gflop_per_s"] * 1e9 / result["flops"]["total"]
    )
    for name in timed:
        row = rows[name]
        assert row["updates_per_call"] == 16  # counted from the state, K per call
        assert row["updates_per_s"] > 0 and row["cpu_ms_per_update"] > 0
        assert row["ratio"] == pytest.approx(row["updates_per_s"] / ceiling["updates_per_s"])
        assert row["updates_per_s"] == pytest.approx(16 / row["median_s"])


def test_flag_settings_and_merging():
    assert learner.flag_settings("default;--a=1 --b=2") == ["", "--a=1 --b=2"]
    assert learner.flag_settings("") == [""]
    # The setting's flags win over the environment's; the others are kept.
    merged = learner.xla_flags("--x=1 --a=0", "--a=1 --b=2")
    assert merged.split() == ["--x=1", "--a=1", "--b=2"]
    assert learner.xla_flags("", "") == ""


def test_subprocess_sees_the_setting_and_the_environments_flags(monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=1")
    seen = learner._subprocess(_args(), "echo", "--xla_cpu_multi_thread_eigen=false")
    assert seen["xla_flags"].split() == [
        "--xla_force_host_platform_device_count=1",
        "--xla_cpu_multi_thread_eigen=false",
    ]


def test_pieces_from_hlo_metadata():
    # A gradient through networks.apply: its backward dots are the "backward" piece.
    params = networks.init(jax.random.key(0), (3, 4, 2))

    def loss(p, x):
        return jax.numpy.sum(networks.apply(p, x))

    x = jax.numpy.ones((5, 3))
    hlo = jax.jit(jax.grad(loss)).lower(params, x).compile().as_text()
    sources = learner_profile._hlo_sources(hlo)
    pieces = {learner_profile.piece_of(name, source) for name, source in sources.items()}
    assert "backward (online net, s)" in pieces
    assert learner_profile.piece_of("copy.3", None) == "copies (loop-carried buffers)"
    assert learner_profile.piece_of("x", ("", "/a/nddqn_jax/sum_tree.py", "update.<locals>.f")) == (
        "priority write-back (sum-tree update)"
    )
    gather = ("", "/a/nddqn_jax/replay.py", "sample.<locals>.<lambda>")
    assert learner_profile.piece_of("x", gather) == "replay gather"
