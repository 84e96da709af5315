"""Tests of experiments/bench/peers.py and `bench train --peers`.

The peer tests skip unless the `peers` extra (torch, stable-baselines3, tianshou) is
installed; CI installs only `.[test]`. The rest needs no torch: the one-line error
without the extra, the stop rule of the shared clock, and that importing the bench
does not import torch.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import subprocess
import sys

import pytest

from experiments.bench import peers, train_peers
from experiments.bench import train as bench_train

TORCH_INSTALLED = importlib.util.find_spec("torch") is not None


def _bench_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    bench_train.add_arguments(parser)
    return parser.parse_args(argv)


def _require_peer(name: str) -> None:
    pytest.importorskip("torch")
    pytest.importorskip({"sb3": "stable_baselines3", "tianshou": "tianshou"}[name])


# ---------------------------------------------------------------------------
# No torch needed
# ---------------------------------------------------------------------------


def test_missing_extra_gives_one_line_error(monkeypatch):
    monkeypatch.setattr(peers, "_installed", lambda module: False)
    with pytest.raises(SystemExit) as info:
        bench_train.run(_bench_args(["--peers", "sb3,tianshou"]))
    message = str(info.value.code)
    assert message.startswith("error: ")
    assert 'pip install -e ".[peers]"' in message
    assert "\n" not in message


@pytest.mark.skipif(TORCH_INSTALLED, reason="torch is installed: the extra is not missing")
def test_cli_without_extra_fails_clearly():
    proc = subprocess.run(
        [sys.executable, "-m", "experiments.bench", "train", "--peers", "sb3"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode != 0
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert 'pip install -e ".[peers]"' in lines[0]


def test_unknown_peer_is_rejected():
    with pytest.raises(SystemExit, match="unknown peer"):
        bench_train.run(_bench_args(["--peers", "sb3,rllib"]))
    with pytest.raises(ValueError, match="at least one"):
        peers.parse_peers(" , ")


def test_importing_the_bench_does_not_import_torch():
    code = (
        "import sys, experiments.bench.train, experiments.bench.train_peers, "
        "experiments.bench.peers; "
        "print('torch' in sys.modules)"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "False"


def _threshold_run(reached_s, wall_s, stopped_by, cap=3000.0):
    reached = None if reached_s is None else {"env_steps": 1, "episodes": 1, "wall_s": reached_s}
    return {"reached": reached, "wall_s": wall_s, "stopped_by": stopped_by,
            "time_cap_s": cap, "env_steps": 400_000}  # fmt: skip


def test_unreached_peer_counts_at_the_time_it_ran_not_at_the_cap():
    ours = train_peers._threshold_summary(
        [_threshold_run(40.0, 40.0, "threshold"), _threshold_run(50.0, 50.0, "threshold")]
    )
    assert ours["all_reached"] and ours["median_wall_s"] == 45.0
    # One peer seed stopped by its env-step budget after 900 s, one by the cap at 3000 s:
    # their times to the threshold are > 900 and > 3000, so the median bound is 1950 s.
    peer = train_peers._threshold_summary(
        [_threshold_run(None, 900.0, "budget"), _threshold_run(None, 3000.0, "cap")]
    )
    assert peer["reached"] == "0/2" and not peer["all_reached"]
    assert peer["median_wall_s"] == 1950.0
    assert peer["unreached_stopped_by"] == ["budget", "cap"]
    ratio = train_peers._threshold_ratio(ours, peer)
    assert ratio["peer_over_ours_wall"] == pytest.approx(1950.0 / 45.0)
    assert ratio["ratio_kind"].startswith("lower bound")
    assert "budget" in ratio["ratio_kind"] and "cap" in ratio["ratio_kind"]
    # Both stopped by the budget, well before the cap: the bound is theirs, not 3000 s.
    budget_only = train_peers._threshold_summary(
        [_threshold_run(None, 875.0, "budget"), _threshold_run(None, 968.0, "budget")]
    )
    assert budget_only["median_wall_s"] == 921.5
    assert "cap" not in train_peers._threshold_ratio(ours, budget_only)["ratio_kind"]
    # A peer that reached it on one seed: that seed counts at its time to the threshold.
    mixed = train_peers._threshold_summary(
        [_threshold_run(300.0, 300.0, "threshold"), _threshold_run(None, 900.0, "budget")]
    )
    assert mixed["median_wall_s"] == 600.0 and mixed["min_wall_s"] == mixed["max_wall_s"] == 300.0
    ours_unreached = train_peers._threshold_summary([_threshold_run(None, 60.0, "budget")])
    assert train_peers._threshold_ratio(ours_unreached, mixed)["peer_over_ours_wall"] is None


def _probe(seconds: float) -> dict:
    """What a pinned call sees: its process, its cores, when it ran."""
    import os
    import time

    start = time.time()
    time.sleep(seconds)
    return {"pid": os.getpid(), "cores": sorted(os.sched_getaffinity(0)), "start": start,
            "end": time.time(), "seconds": seconds}  # fmt: skip


def test_run_pinned_gives_each_call_a_core_of_its_own_in_a_fresh_process():
    import os

    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("needs 2 cores")
    calls = [(_probe, {"seconds": s}) for s in (0.6, 0.2, 0.2)]
    out = train_peers.run_pinned(calls, jobs=2)
    assert [r["seconds"] for r in out] == [0.6, 0.2, 0.2]  # the order of the calls
    assert len({r["pid"] for r in out} | {os.getpid()}) == 4  # a fresh process each
    for r in out:
        assert r["cores"] == [r["core"]]
    # Calls that overlapped in time ran on different cores; never more than 2 at once.
    for i, a in enumerate(out):
        for b in out[i + 1 :]:
            if a["start"] < b["end"] and b["start"] < a["end"]:
                assert a["core"] != b["core"]
    assert not all(
        a["start"] < b["end"] and b["start"] < a["end"]
        for i, a in enumerate(out) for b in out[i + 1 :]
    )  # fmt: skip
    # One job: in this process, unpinned.
    alone = train_peers.run_pinned(calls[:1], jobs=1)
    assert alone[0]["pid"] == os.getpid() and alone[0]["core"] is None
    with pytest.raises(ValueError, match="core"):
        train_peers.run_pinned(calls, jobs=len(os.sched_getaffinity(0)) + 1)


class _FakeEnv:
    def __init__(self):
        self.outcomes: list[tuple[int, bool]] = []


def test_clock_stops_at_first_full_window_at_threshold():
    env = _FakeEnv()
    clock = peers._Clock(env, total_steps=10**6, threshold=0.75, window=4)
    # Episodes (one per step): F T T T -> 3/4 = 0.75 once the window is full at step 4.
    pattern = [False, True, True, True]
    stops = []
    for step, success in enumerate(pattern, start=1):
        env.outcomes.append((step, success))
        stops.append(clock(step))
    assert stops == [False, False, False, True]
    assert clock.reached["env_steps"] == 4 and clock.reached["episodes"] == 4


def test_clock_stops_at_budget_and_cap():
    env = _FakeEnv()
    clock = peers._Clock(env, total_steps=3, threshold=0.5, window=2)
    assert [clock(s) for s in (1, 2, 3)] == [False, False, True]
    assert clock.reached is None and not clock.capped
    capped = peers._Clock(env, total_steps=100, time_cap_s=0.0)
    assert capped(1) and capped.capped


def test_settings_schedules_and_target_interval():
    settings = peers.PeerSettings(
        epsilon_start=1.0, epsilon_end=0.1, epsilon_decay_steps=100, tau=0.001
    )
    assert settings.epsilon(0) == 1.0
    assert math.isclose(settings.epsilon(50), 0.55)
    assert math.isclose(settings.epsilon(1000), 0.1)
    assert settings.hard_target_interval == 1000
    with pytest.raises(ValueError, match="train_freq must be an int >= 1"):
        peers.PeerSettings(train_freq=0)


def test_summarise_median_and_spread():
    out = peers.summarise([1.0, 2.0, 4.0], 100, [100, 100, 100])
    assert out["env_steps_per_s"] == 50.0
    assert out["env_steps_per_s_min"] == 25.0 and out["env_steps_per_s_max"] == 100.0


# ---------------------------------------------------------------------------
# With the peers installed
# ---------------------------------------------------------------------------


def _our_param_count(obs_size: int, num_actions: int) -> int:
    import jax

    from nddqn_jax import networks

    net = networks.make_q_network(obs_size, num_actions)
    return networks.num_params(net.init_fn(jax.random.key(0)))


@pytest.mark.parametrize("name", peers.PEERS)
def test_peer_network_is_the_paper_mlp(name):
    _require_peer(name)
    import torch

    peer = peers.make_peer(name, "grid10", peers.PeerSettings(capacity=1_000))
    obs_size = peer.env.observation_space.shape[0]
    num_actions = peer.env.action_space.n
    # Independent reference: the paper's 256-256-128 widths, written out here.
    assert peers.linear_shapes(peer.network) == [
        (obs_size, 256),
        (256, 256),
        (256, 128),
        (128, num_actions),
    ]
    relus = [m for m in peer.network.modules() if isinstance(m, torch.nn.ReLU)]
    assert len(relus) == 3
    by_formula = (obs_size + 1) * 256 + 257 * 256 + 257 * 128 + 129 * num_actions
    assert peers.count_params(peer.network) == by_formula
    assert peers.count_params(peer.network) == _our_param_count(obs_size, num_actions)


@pytest.mark.parametrize("name", peers.PEERS)
def test_tiny_peer_throughput_run_is_well_formed(name):
    _require_peer(name)
    settings = peers.PeerSettings(capacity=1_000, learning_starts=32, batch_size=16)
    out = peers.throughput(name, "grid10", settings, steps=20, repeats=2)
    assert out["peer"] == name and out["env"] == "grid10" and out["repeats"] == 2
    # One update per env step in every timed segment.
    assert out["segment_updates"] == [20, 20]
    for key in ("env_steps_per_s", "updates_per_s"):
        assert math.isfinite(out[key]) and out[key] > 0
        assert out[key + "_min"] <= out[key] <= out[key + "_max"]


@pytest.mark.parametrize("name", peers.PEERS)
def test_tiny_peer_threshold_run_is_well_formed(name):
    _require_peer(name)
    settings = peers.PeerSettings(capacity=1_000, learning_starts=50, batch_size=16, train_freq=4)
    out = peers.time_to_threshold(
        name, "grid10", settings, threshold=1.0, time_cap_s=600.0, budget=120
    )
    assert out["stopped_by"] == "budget" and out["reached"] is None
    assert out["env_steps"] == 120
    # Updates every 4 env steps once past learning_starts: steps 52, 56, ..., 120 (SB3
    # skips the last round when its callback stops training).
    assert abs(out["num_updates"] - len(range(52, 121, 4))) <= 1
    assert out["episodes"] >= 0 and out["wall_s"] > 0


def test_settings_from_our_config():
    from nddqn_jax.agents import dqn

    config = dqn.DQNConfig(learning_starts=123, beta0=0.3, n_step=5)
    settings = peers.settings_from_config(config, train_freq=4)
    # The paper's Table 1 values (docs/training.md), written out independently of DQNConfig.
    assert settings.hidden_sizes == (256, 256, 128)
    assert (settings.batch_size, settings.capacity) == (64, 50_000)
    assert (settings.gamma, settings.learning_rate, settings.tau) == (0.95, 5e-4, 0.001)
    assert (settings.beta_start, settings.n_step, settings.learning_starts) == (0.3, 5, 123)
    assert settings.train_freq == 4


def _cli_agent(experiment: str, argv: list[str]):
    """The agent config the experiment's own command line trains (its run spec)."""
    from experiments import common, config
    from experiments.defaults import experiment_defaults

    defaults = experiment_defaults(experiment)
    args = common.build_parser(defaults, "test").parse_args(argv)
    return common.run_spec(defaults, config.from_args(defaults, args)).agent


@pytest.mark.parametrize("env_name", ["grid30", "grid10", "e1"])
def test_threshold_runs_time_the_agent_the_experiments_command_line_trains(env_name):
    config, _ = train_peers._threshold_config(env_name, None)
    assert config == _cli_agent(env_name, [])
    forced, _ = train_peers._threshold_config(env_name, 4)
    assert forced == _cli_agent(env_name, ["--updates-per-iteration", "4"])
    # The peers' update-to-data ratio: 16 envs per iteration, so one update every 8 env
    # steps at 2 updates per iteration and every 4 at 4.
    assert train_peers.peer_train_freq(forced) == 4
    assert train_peers.peer_train_freq(config) == 16 // config.updates_per_iteration
    assert (config.updates_per_iteration == 2) == (env_name != "grid10")


def test_threshold_updates_per_iteration_must_be_positive():
    with pytest.raises(SystemExit, match="--updates-per-iteration must be >= 1"):
        train_peers._check_peer_args(
            _bench_args(
                ["--peers", "sb3", "--peer-mode", "threshold", "--updates-per-iteration", "0"]
            )  # fmt: skip
        )
