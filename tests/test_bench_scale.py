"""experiments/bench/scale.py: its rows, its update counting and its plot, at tiny sizes."""

from __future__ import annotations

import argparse

import matplotlib.image
import pytest

from experiments.bench import SUBCOMMANDS, scale


def _args(**overrides) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    scale.add_arguments(parser)
    args = parser.parse_args([])
    for name, value in overrides.items():
        setattr(args, name, value)
    return args


def test_registered():
    assert SUBCOMMANDS["scale"] == "experiments.bench.scale"


def test_env_rows_cover_every_size():
    rows = scale._env_rows(_args(env="grid10", num_envs="1,8", steps=5, repeats=2))
    assert [r["num_envs"] for r in rows] == [1, 8]
    for r in rows:
        assert r["kind"] == "env" and r["devices"] == 1
        # env-steps/s is N * steps over the median call time, not something else.
        assert r["env_steps_per_s"] == pytest.approx(r["num_envs"] * 5 / r["median_s"])


def test_train_rows_count_the_updates_actually_done():
    # 4 envs x 10 iterations per chunk with learning_starts 256: the warm-up must run
    # enough chunks (8) that every timed chunk does all 3 x 10 updates.
    args = _args(env="grid10", train_num_envs="4", iterations=10, updates=3, repeats=2)
    (row,) = scale._train_rows(args)
    assert row["kind"] == "train" and row["num_envs"] == 4
    assert row["updates_per_s"] * row["median_s"] == pytest.approx(30.0)
    assert row["env_steps_per_s"] * row["median_s"] == pytest.approx(40.0)


def test_plot_writes_a_png(tmp_path):
    rows = [
        {"kind": "env", "num_envs": n, "devices": d, "env_steps_per_s": 1e3 * n * d}
        for n in (1, 4, 16)
        for d in (1, 2)
    ]
    rows.append(
        {"kind": "train", "num_envs": 4, "devices": 1, "env_steps_per_s": 50.0,
         "updates_per_iteration": 4}
    )  # fmt: skip
    path = tmp_path / "scale.png"
    scale.plot(rows, "grid10", str(path))
    image = matplotlib.image.imread(path)
    assert image.shape[0] > 100 and image.shape[1] > 100


def test_bad_sizes_are_refused():
    with pytest.raises(ValueError, match="env counts must be >= 1"):
        scale._sizes("4,0")


def test_gym_adapter_loop_rate_is_positive_and_counts_steps(monkeypatch):
    from envs import gym as gym_adapter
    from experiments.bench import env as bench_env

    calls = {"step": 0}
    real_make = gym_adapter.make

    def counting_make(*args, **kwargs):
        env = real_make(*args, **kwargs)
        step = env.step

        def counted(action):
            calls["step"] += 1
            return step(action)

        env.step = counted
        return env

    monkeypatch.setattr(gym_adapter, "make", counting_make)
    sps = bench_env.gym_steps_per_second("grid10", None, 30)
    assert sps > 0 and calls["step"] == 20 + 30  # warm-up, then the timed steps


def test_env_bench_compares_envs_side_by_side():
    import argparse

    from experiments.bench import env as bench_env

    parser = argparse.ArgumentParser()
    bench_env.add_arguments(parser)
    args = parser.parse_args(
        [
            "--env",
            "grid10,grid20",
            "--num-envs",
            "4,8",
            "--steps",
            "5",
            "--repeats",
            "1",
            "--gym-steps",
            "0",
        ]  # fmt: skip
    )
    out = bench_env.run(args)
    assert [e["env"] for e in out["envs"]] == ["grid10", "grid20"]
    assert [(r["num_envs"], r["env"]) for r in out["ratios"]] == [(4, "grid20"), (8, "grid20")]
    for k, ratio in enumerate(out["ratios"]):
        base, other = (e["results"][k] for e in out["envs"])
        # env-steps/s is N x steps per call over the median call time, for either env
        rate = [r["num_envs"] * 5 / r["median_s"] for r in (base, other)]
        assert ratio["env_steps_per_s"] == pytest.approx(rate[1] / rate[0])
    with pytest.raises(ValueError, match="grids with grids"):
        bench_env.run(parser.parse_args(["--env", "grid10,e1", "--gym-steps", "0"]))


def test_env_bench_measures_the_training_env_of_the_robot_options(monkeypatch):
    """`--rays 17 --train-movers 6` measures E2's training env (17 rays, 6 movers), not
    the scene's own, and skips the C peer (which builds the scene's own robot)."""
    import argparse

    import envs
    from experiments.bench import env as bench_env

    made = []
    real_make = envs.make
    monkeypatch.setattr(envs, "make", lambda *a, **k: made.append(k) or real_make(*a, **k))
    parser = argparse.ArgumentParser()
    bench_env.add_arguments(parser)
    args = parser.parse_args(
        "--env e2 --num-envs 2 --steps 2 --repeats 1 --gym-steps 0 --mode kinematic "
        "--rays 17 --train-movers 6".split()
    )
    out = bench_env.run(args)
    assert out["overrides"]["num_movers"] == 6 and len(out["overrides"]["sensor_angles"]) == 17
    assert made and made[-1]["num_movers"] == 6 and len(made[-1]["sensor_angles"]) == 17
    assert all(r["peer"] is None for r in out["results"])
