"""The experiments' robot options (experiments/robot_options.py) and the movers' tracks
in eval_paths.npz and paths.png (experiments/report.py, envs/render.py).

A `--quick` grid run with `--range-frames 2 --rays 9` (and the learner options
`--updates-per-iteration 2 --batch-size 16 --learning-rate 1e-3`) is checked through what
it wrote (config.json, metrics.csv's update count, the checkpoint's first layer, the
export); the angles against values written out by hand; the mover tracks on a scripted
E2 episode's figure.
"""

from __future__ import annotations

import csv
import json
import math
from types import SimpleNamespace

import jax
import numpy as np
import pytest

import envs
from envs import render
from experiments import export as export_cli
from experiments import grid, report, robot_options
from nddqn_jax import checkpoint


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("robot-options") / "run"
    argv = ["--quick", "--no-progress", "--range-frames", "2", "--rays", "9",
            "--updates-per-iteration", "2", "--batch-size", "16", "--learning-rate", "1e-3",
            "--out", str(out), "--devices", str(jax.local_device_count())]  # fmt: skip
    assert grid.cli(argv) == 0
    return out


def test_quick_run_records_and_trains_with_the_robot_options(quick_run):
    config = json.loads((quick_run / "config.json").read_text())
    overrides = config["env_overrides"]
    assert overrides["range_frames"] == 2
    want = [math.radians(d) for d in (-90, -67.5, -45, -22.5, 0, 22.5, 45, 67.5, 90)]
    np.testing.assert_allclose(overrides["sensor_angles"], want, atol=1e-12)
    assert config["cli"]["range_frames"] == 2 and config["cli"]["rays"] == 9
    assert config["cli"]["fan"] is None and config["cli"]["mover_speed"] is None
    flat, _ = checkpoint.load(checkpoint.latest(quick_run / "checkpoints"))
    assert flat[".params[0].w"].shape[1] == 2 * 9 + 5  # [seeds, inputs, outputs]
    # The export reads the same robot back from config.json.
    policy = export_cli.policy_from_run(quick_run)
    assert policy.metadata["observation"]["size"] == 23
    assert policy.q_values(np.zeros((1, 23), np.float32)).shape == (1, 5)


def test_quick_run_trains_with_the_learner_options(quick_run):
    config = json.loads((quick_run / "config.json").read_text())
    agent = config["agent"]
    assert (agent["updates_per_iteration"], agent["batch_size"]) == (2, 16)
    assert agent["learning_rate"] == 1e-3 and config["cli"]["batch_size"] == 16
    # By hand: --quick's chunk is 64 iterations of 8 envs; a 3-step transition is stored
    # from the third iteration on, 8 an iteration, so the 256 that learning waits for
    # are there after iteration 34, and iterations 34..64 (31 of them) update twice each.
    with open(quick_run / "metrics.csv") as f:
        first = next(csv.DictReader(f))
    assert int(first["num_updates"]) == 31 * 2


@pytest.mark.parametrize("option", [["--rays", "5"], ["--batch-size", "64"]])
def test_resume_refuses_a_changed_robot_or_learner_option(quick_run, option, capsys):
    argv = ["--resume", "--out", str(quick_run), *option, "--no-progress",
            "--devices", str(jax.local_device_count())]  # fmt: skip
    assert grid.cli(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: {' '.join(option)} contradicts the run") and "\n" not in err


def test_sensor_angles_by_hand():
    q = math.pi / 4
    assert robot_options.sensor_angles(5) == pytest.approx((-2 * q, -q, 0.0, q, 2 * q))
    assert robot_options.sensor_angles(5) == pytest.approx(
        envs.default_config("e1").robot.sensor_angles
    )
    assert robot_options.sensor_angles(1) == (0.0,)
    assert robot_options.sensor_angles(4, "360") == pytest.approx((-math.pi, -2 * q, 0.0, 2 * q))
    assert robot_options.sensor_angles(3, "360") == pytest.approx(
        (-2 * math.pi / 3, 0.0, 2 * math.pi / 3)
    )


def _args(**given):
    return SimpleNamespace(**{**dict.fromkeys(robot_options.OPTIONS), **given})


def test_overrides_reach_the_env_config():
    from envs.registry import apply_overrides

    over = robot_options.env_overrides(
        _args(action_duration=0.5, rays=8, fan="360", action_set="paper-stop"), "grid10"
    )
    robot = apply_overrides(envs.default_config("grid10"), over).robot
    assert robot.action_duration == 0.5 and robot.episode_step_limit == 1600  # 800 s kept
    assert robot.num_sensors == 8 and 0.0 in robot.sensor_angles
    assert robot.num_actions == 6 and robot.action_speeds[-1] == 0.0
    assert robot_options.env_overrides(_args(), "e1") == {}
    scene = apply_overrides(
        envs.default_config("e2-patrol"),
        robot_options.env_overrides(_args(mover_speed=0.1), "e2-patrol"),
    )
    assert scene.layout.mover_speed == 0.1 and scene.layout.mover_motion == "patrol"


def test_train_movers_change_the_training_scene_only():
    from envs.registry import apply_overrides

    args = _args(train_movers=6)
    assert robot_options.env_overrides(args, "e2") == {}  # evaluations keep E2's two
    over = robot_options.train_overrides(args, "e2")
    layout = apply_overrides(envs.default_config("e2"), over).layout
    starts = np.asarray(layout.mover_starts)
    assert layout.num_movers == 6 and starts.shape == (6, 2)
    assert len({tuple(p) for p in starts.tolist()}) == 6  # six distinct places
    assert np.all(layout.clearance(starts) >= 1.0 - 1e-9)  # in free space, 1 m from boxes
    assert robot_options.train_overrides(_args(), "e2") == {}
    for env_name, value in (("e2-patrol", 4), ("e1", 4), ("e2", 0)):
        with pytest.raises(ValueError, match="--train-movers"):
            robot_options.train_overrides(_args(train_movers=value), env_name)


class _ScriptedE2:
    """An env with E2's drawing: enough for `write_figures`."""

    def scene_drawing(self):
        return render.scene_drawing(envs.default_config("e2").layout)


def test_paths_figure_draws_the_mover_tracks(tmp_path, monkeypatch):
    made = []
    original = render._figure
    monkeypatch.setattr(render, "_figure", lambda size: made.append(original(size)) or made[-1])
    steps, n, m = 6, 2, 2
    poses = np.full((1, steps + 1, n, 3), np.nan)
    poses[0, :5, :, :2] = np.stack([np.linspace(1.2, 4.4, 5), np.full(5, 1.2)], -1)[:, None]
    movers = np.full((1, steps + 1, n, m, 2), np.nan)
    movers[0, :5, 0, 0] = np.stack([np.full(5, 7.6), np.linspace(3.0, 3.8, 5)], -1)
    movers[0, :5, 0, 1] = np.stack([np.linspace(4.5, 4.1, 5), np.full(5, 7.6)], -1)
    np.savez(tmp_path / "eval_paths.npz", poses=poses, outcome=np.ones((1, n)), movers=movers)
    history = [{"seed": 0, "chunk": 1, "env_steps": 64, "mean_return": 0.0, "moving_success": 0.0}]
    report.write_figures(tmp_path, _ScriptedE2(), SimpleNamespace(history=history),
                         {"threshold": 0.6}, "nddqn")  # fmt: skip
    (ax,) = made[-1].axes
    tracks = [ln for ln in ax.lines if ln.get_gid() == "mover"]
    starts = [ln for ln in ax.lines if ln.get_gid() == "mover-start"]
    assert len(tracks) == m and len(starts) == m
    np.testing.assert_allclose(np.column_stack(tracks[0].get_data()), movers[0, :5, 0, 0])
    np.testing.assert_allclose(np.column_stack(starts[1].get_data()), [[4.5, 7.6]])
    assert tracks[0].get_linewidth() < 2.0  # thinner than every robot path
    robot = [ln for ln in ax.lines if str(ln.get_label()).startswith("seed 0")]
    assert len(robot) == 1 and robot[0].get_linewidth() >= 2.0
    # A scene without movers draws none.
    np.savez(tmp_path / "eval_paths.npz", poses=poses, outcome=np.ones((1, n)))
    report.write_figures(tmp_path, _ScriptedE2(), SimpleNamespace(history=history),
                         {"threshold": 0.6}, "nddqn")  # fmt: skip
    assert not [ln for ln in made[-1].axes[0].lines if ln.get_gid() == "mover"]


def test_eval_paths_hold_the_movers_of_an_e2_evaluation(tmp_path):
    """`evaluate_and_write` on E2 with a policy that always turns: movers [S, T+1, N, M, 2]."""
    env = envs.make("e2-patrol", max_episode_steps=5)

    class Turning:
        def greedy_action(self, params, obs):
            return jax.numpy.full(obs.shape[:-1], 3, jax.numpy.int32)

    result = SimpleNamespace(
        state=SimpleNamespace(params=np.zeros((1, 1), np.float32), env_steps=np.zeros(1)),
        converged_at=[None],
        wall_s=0.0,
    )
    run = SimpleNamespace(num_seeds=1, seed=0, success_threshold=0.6, success_window=100)
    report.evaluate_and_write(tmp_path, Turning(), env, result, 3, run, robustness=False)
    with np.load(tmp_path / "eval_paths.npz") as data:
        movers, poses = data["movers"], data["poses"]
    assert movers.shape == (1, 7, 3, 2, 2) and poses.shape == (1, 7, 3, 3)
    first = movers[0, :6, 0]  # 5 steps then the time-out: on the segments throughout
    np.testing.assert_allclose(first[:, 0, 0], 7.6, atol=1e-5)
    np.testing.assert_allclose(first[:, 1, 1], 7.6, atol=1e-5)
    assert np.all(np.isnan(movers[0, 6]))


def _spec(defaults, argv):
    from experiments import common, config

    args = config.from_args(defaults, common.build_parser(defaults, "test").parse_args(argv))
    return args, common.run_spec(defaults, args)


def test_the_scene_experiments_sense_with_17_front_rays_unless_told():
    from experiments.defaults import E1, E2, generalise_defaults

    want = [math.radians(-90 + 11.25 * k) for k in range(17)]  # 180 degrees / 16 gaps
    cases = [(E1, "e1"), *((E2, name) for name in ("e2", "e2-static", "e2-patrol"))]
    cases += [(generalise_defaults(name), name) for name in ("scene-random", "scene-random-movers")]
    for defaults, env_name in cases:
        args, spec = _spec(defaults, ["--env", env_name])
        np.testing.assert_allclose(spec.env_overrides["sensor_angles"], want, atol=1e-12)
        assert spec.cli["rays"] == 17  # recorded, so --resume and the export read it back
    _, paper = _spec(E2, ["--rays", "5"])
    np.testing.assert_allclose(
        paper.env_overrides["sensor_angles"], [math.radians(d) for d in (-90, -45, 0, 45, 90)]
    )
    _, fan = _spec(E2, ["--fan", "360"])
    assert len(fan.env_overrides["sensor_angles"]) == 17
    # Another env run through an experiment keeps that env's own five.
    assert "sensor_angles" not in _spec(E2, ["--env", "e1"])[1].env_overrides
    assert "sensor_angles" not in _spec(E1, ["--env", "grid10"])[1].env_overrides
    # A resumed run's options come from its config.json: None there is the env's robot.
    args, _ = _spec(E2, ["--resume", "--out", "somewhere"])
    assert args.rays is None


def test_e2_acts_with_a_stop_action_unless_told():
    import envs
    from experiments import e2
    from experiments.defaults import E1, E2, E2_PRESETS

    # The scene's own five arcs (the paper's) at the robot's speed, and a sixth that
    # stands still.
    five = list(envs.default_config("e2").robot.omegas)
    assert len(five) == 5
    for env_name in ("e2", "e2-static", "e2-patrol"):
        args, spec = _spec(E2, ["--env", env_name])
        assert spec.cli["action_set"] == "paper-stop", env_name
        omegas, speeds = spec.env_overrides["omegas"], spec.env_overrides["speeds"]
        assert len(omegas) == len(speeds) == 6 and (omegas[5], speeds[5]) == (0.0, 0.0)
        assert sorted(omegas[:5]) == pytest.approx(sorted(five)) and len(set(speeds[:5])) == 1
        assert speeds[0] > 0
    # Told otherwise, the paper's preset, E1 and another env keep the paper's five.
    for defaults, argv in ((E2, ["--action-set", "paper"]), (E1, []), (E2, ["--env", "e1"])):
        omegas = _spec(defaults, argv)[1].env_overrides.get("omegas")
        assert omegas is None or len(omegas) == 5, argv
    assert E2_PRESETS["paper"].robot_options == ()
    assert dict(E2_PRESETS["default"].robot_options)["action_set"] == "paper-stop"
    assert e2.E2_PRESETS is E2_PRESETS


def test_e1_stops_on_its_greedy_evaluations_unless_told():
    from experiments.defaults import E1, E2
    from nddqn_jax.greedy import GreedyStop

    rule = GreedyStop(min_success=0.95, min_goals_per_leg=0.98, consecutive=2)
    _, spec = _spec(E1, [])
    assert (spec.run.eval_every, spec.run.eval_batch, spec.run.greedy_stop) == (5, 32, rule)
    assert spec.cli["stop_when"] == "success=0.95,goals_per_leg=0.98,consecutive=2"
    assert spec.greedy_jitter and spec.config_json()["greedy_jitter"]
    assert not _spec(E1, ["--no-eval-jitter"])[1].greedy_jitter
    _, spec = _spec(E1, ["--eval-every", "2"])  # the rule kept, evaluated more often
    assert (spec.run.eval_every, spec.run.greedy_stop) == (2, rule)
    for off in (["--eval-every", "0"], ["--stop-when", "none"], ["--quick"]):
        _, spec = _spec(E1, off)
        assert spec.run.greedy_stop is None, off
    assert _spec(E1, ["--eval-every", "0"])[1].run.eval_every == 0
    assert _spec(E1, ["--quick"])[1].run.eval_every == 0
    # Another env through experiments.e1, and a resumed run: no evaluations.
    for defaults, argv in ((E1, ["--env", "grid10"]), (E1, ["--resume", "--out", "x"])):
        _, spec = _spec(defaults, argv)
        assert (spec.run.eval_every, spec.run.greedy_stop) == (0, None), argv
        assert not spec.greedy_jitter
    # E2 records a greedy learning curve and trains its whole budget (no rule).
    _, spec = _spec(E2, [])
    assert (spec.run.eval_every, spec.run.eval_batch, spec.run.greedy_stop) == (50, 32, None)
    assert not spec.greedy_jitter


def test_grid30_stops_on_noisy_greedy_evaluations_with_2_updates_unless_told():
    from experiments.defaults import generalise_defaults, grid_defaults
    from nddqn_jax.greedy import GreedyStop

    rule = GreedyStop(min_success=0.9, min_goals_success=0.9, consecutive=2)
    _, spec = _spec(grid_defaults(30), [])
    assert (spec.run.eval_every, spec.run.eval_batch, spec.run.greedy_stop) == (5, 32, rule)
    assert spec.greedy_noise == 0.05 and not spec.greedy_jitter
    assert spec.cli["stop_when"] == "success=0.9,goals_success=0.9,consecutive=2"
    assert spec.agent.updates_per_iteration == 2 and spec.run.total_env_steps == 1_200_000
    assert _spec(grid_defaults(30), ["--eval-noise", "0"])[1].greedy_noise == 0.0
    for off in (["--eval-every", "0"], ["--stop-when", "none"], ["--quick"]):
        assert _spec(grid_defaults(30), off)[1].run.greedy_stop is None, off
    assert _spec(grid_defaults(30), ["--algo", "ppo"])[1].run.greedy_stop == rule
    # grid10 and grid20 stop on the same rule (grid10 looks every 2 chunks) but learn
    # with 4 updates; the grid30 pool keeps the whole budget.
    for defaults, argv, every in (
        (grid_defaults(10), [], 2),
        (grid_defaults(20), [], 5),
    ):
        _, spec = _spec(defaults, argv)
        assert (spec.run.eval_every, spec.run.greedy_stop, spec.greedy_noise) == (every, rule, 0.05)
        assert spec.agent.updates_per_iteration == 4, (defaults.name, argv)
    # Another env under grid30's defaults, and the grid30 pool, keep the whole budget.
    for defaults, argv in (
        (grid_defaults(30), ["--env", "grid10"]),
        (generalise_defaults("grid30-random"), []),
    ):
        _, other = _spec(defaults, argv)
        assert (other.run.eval_every, other.run.greedy_stop, other.greedy_noise) == (0, None, 0.0)
        assert other.agent.updates_per_iteration == 4


def test_e1_learns_with_2_updates_per_iteration_unless_told():
    from experiments.defaults import E1, E2, generalise_defaults

    args, spec = _spec(E1, [])
    assert spec.agent.updates_per_iteration == 2 and spec.cli["updates_per_iteration"] == 2
    assert (spec.agent.batch_size, spec.agent.learning_rate) == (64, 5e-4)  # the paper's
    assert _spec(E1, ["--algo", "dqn"])[1].agent.updates_per_iteration == 2
    assert _spec(E1, ["--updates-per-iteration", "4"])[1].agent.updates_per_iteration == 4
    # PPO keeps its own learner; E2 learns with 2 too (E2_LEARNER); every other
    # experiment, env and a resumed run keep 4 (a resumed run's value comes from its
    # config.json).
    args, _ = _spec(E1, ["--algo", "ppo"])
    assert args.updates_per_iteration is None
    assert _spec(E2, [])[1].agent.updates_per_iteration == 2
    assert _spec(E2, ["--updates-per-iteration", "4"])[1].agent.updates_per_iteration == 4
    others = [(generalise_defaults("scene-random"), []), (E1, ["--env", "grid10"])]
    for defaults, argv in others:
        assert _spec(defaults, argv)[1].agent.updates_per_iteration == 4, defaults.name
    args, _ = _spec(E1, ["--resume", "--out", "x"])
    assert args.updates_per_iteration is None


def test_algo_all_gives_e1s_learner_to_the_dqn_family_only(tmp_path, monkeypatch):
    from experiments import cli, common, config, report
    from experiments.defaults import E1

    seen = {}

    def run(session, defaults, args):
        seen[args.algo] = args.updates_per_iteration
        return 0

    monkeypatch.setattr(common, "_run", run)
    monkeypatch.setattr(report, "write_comparison", lambda *a, **k: "")
    args = common.build_parser(E1, "test").parse_args(["--algo", "all", "--out", str(tmp_path)])
    args = config.from_args(E1, args)
    common.run_all(cli.Session("test"), E1, args)
    assert seen == {"nddqn": 2, "dqn": 2, "ppo": None}
    # A resumed study: each algorithm keeps what its own config.json records.
    (tmp_path / "dqn").mkdir()
    saved = {"algo": "dqn", "agent": {"learning_rate": 5e-4, "batch_size": 64,
             "updates_per_iteration": 4}, "cli": {}}  # fmt: skip
    (tmp_path / "dqn" / "config.json").write_text(json.dumps(saved))
    args = args.replace(resume=True)
    common.run_all(cli.Session("test"), E1, args)
    assert seen == {"nddqn": 2, "dqn": 4, "ppo": None}
    # Given on the command line: the DQN family trains with it, PPO with its own.
    argv = ["--algo", "all", "--updates-per-iteration", "3", "--out", str(tmp_path / "new")]
    args = common.build_parser(E1, "test").parse_args(argv)
    args = config.from_args(E1, args)
    common.run_all(cli.Session("test"), E1, args)
    assert seen == {"nddqn": 3, "dqn": 3, "ppo": None}


def test_learning_rate_end_anneals_over_the_budget_and_is_checked():
    from experiments.defaults import E1, E2

    _, spec = _spec(E1, ["--learning-rate-end", "1e-4", "--total-steps", "640000"])
    assert (spec.agent.learning_rate, spec.agent.learning_rate_end) == (5e-4, 1e-4)
    assert spec.agent.learning_rate_decay_steps == 640_000
    assert _spec(E1, [])[1].agent.learning_rate_end is None  # a constant rate
    # E2 anneals to 5e-5 over its whole budget unless told otherwise.
    default = _spec(E2, [])[1].agent
    assert (default.learning_rate_end, default.learning_rate_decay_steps) == (5e-5, 12_800_000)
    assert _spec(E2, ["--learning-rate-end", "1e-4"])[1].agent.learning_rate_end == 1e-4
    for bad in ("0", "-1e-4", "nan"):
        with pytest.raises(ValueError, match="--learning-rate-end"):
            _spec(E2, [f"--learning-rate-end={bad}"])


def test_gamma_sets_the_learners_discount_and_the_shapings_and_is_checked():
    from experiments import pipeline
    from experiments.defaults import E1, grid_defaults

    _, spec = _spec(grid_defaults(30), ["--gamma", "0.99"])
    assert spec.agent.gamma == 0.99
    assert _spec(E1, [])[1].agent.gamma == 0.95  # the paper's unless told
    # The train env's potential discounts with the learner's gamma, not the default.
    env = pipeline.make_env(cli_session(), spec.env, reward=spec.reward,
                            shaping_gamma=spec.agent.gamma, **spec.train_env_overrides)  # fmt: skip
    assert env.config.reward.shaping_gamma == 0.99
    env.check_gamma(0.99)  # what make_train asks of it
    for bad in ("0", "1", "1.5", "nan"):
        with pytest.raises(ValueError, match="--gamma"):
            _spec(E1, [f"--gamma={bad}"])
    with pytest.raises(ValueError, match="--gamma"):
        _spec(E1, ["--algo", "ppo", "--gamma", "0.99"])


def cli_session():
    from experiments import cli

    return cli.Session("test")


def test_train_task_trains_a_grid_map_on_random_pairs_and_evaluates_its_start():
    from experiments import pipeline
    from experiments.defaults import E1, grid_defaults

    _, spec = _spec(grid_defaults(10), ["--train-task", "random-pairs"])
    assert spec.train_only_overrides == {"task": "random-pairs"}
    assert spec.cli["train_task"] == "random-pairs"  # what --resume reads back
    session = cli_session()
    env = pipeline.training_env(session, spec)
    assert env.config.task == "random-pairs"
    # The stop rule's second batch is the training task itself; the main evaluation
    # stays the map's own start and target.
    assert pipeline.training_task_env(session, spec, env) is env
    assert spec.eval_env_overrides == {"task": "fixed"}
    # Left out: random starts to the map's target, as before.
    _, plain = _spec(grid_defaults(10), [])
    assert plain.train_only_overrides == {}
    assert pipeline.training_env(session, plain).config.task == "random-starts"
    with pytest.raises(ValueError, match="--train-task needs a grid env"):
        _spec(E1, ["--train-task", "random-pairs"])


def test_plan_starts_mixes_the_maps_plan_into_a_grids_random_starts():
    from experiments import pipeline
    from experiments.defaults import E1, grid_defaults

    _, spec = _spec(grid_defaults(30), ["--plan-starts", "0.25"])
    assert spec.train_only_overrides == {"plan_start_fraction": 0.25}
    env = pipeline.training_env(cli_session(), spec)
    assert (env.config.task, env.config.plan_start_fraction) == ("random-starts", 0.25)
    assert pipeline.training_task_env(cli_session(), spec, env) is env
    for argv, message in (
        (["--plan-starts", "1.5"], "in \\[0, 1\\]"),
        (["--plan-starts", "0.2", "--train-task", "random-pairs"], "has none"),
    ):
        with pytest.raises(ValueError, match=message):
            _spec(grid_defaults(30), argv)
    with pytest.raises(ValueError, match="--plan-starts needs grid10"):
        _spec(E1, ["--plan-starts", "0.2"])


def test_n_step_and_dueling_reach_the_learner_and_are_checked():
    from experiments.defaults import E2

    _, spec = _spec(E2, ["--n-step", "5", "--dueling"])
    assert (spec.agent.n_step, spec.agent.dueling, spec.agent.algorithm) == (5, True, "nddqn")
    default = _spec(E2, [])[1].agent
    assert (default.n_step, default.dueling) == (3, False)  # the paper's unless told
    with pytest.raises(ValueError, match="--n-step"):
        _spec(E2, ["--n-step", "0"])
