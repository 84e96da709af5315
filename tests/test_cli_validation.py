"""Property test: invalid command lines of the experiment CLIs fail early and briefly.

Hypothesis builds argv lists with one invalid option (bad numbers, unknown envs or
sizes, a `--resume` without a run directory, a missing `--map`, ...) among valid
ones and calls the CLIs in-process (`experiments.grid.cli`, `experiments.e1.cli`,
`experiments.ablation.main`). Each must exit non-zero with a one-line `error: ...`
on stderr (or argparse's usage error), never a traceback, never building an MJX
scene and never starting training: `train.run` and the MJX env factories are
replaced by tripwires.
"""

from __future__ import annotations

from pathlib import Path

import jax
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import envs
from experiments import ablation, cli, common, e1, e2, grid
from experiments.defaults import E1
from nddqn_jax import train

CLIS = {"grid": grid.cli, "e1": e1.cli, "ablation": ablation.main}


class Tripwire(AssertionError):
    """Raised by a replaced function (an AssertionError: no `except` of a CLI eats it)."""


@pytest.fixture(scope="module")
def paths(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    empty = root / "empty_dir"
    empty.mkdir()
    not_a_run = root / "not_a_run"
    (not_a_run / "checkpoints").mkdir(parents=True)
    (not_a_run / "notes.txt").write_text("no checkpoints here\n")
    a_file = root / "a_file.txt"
    a_file.write_text("x\n")
    return {
        "empty": str(empty),
        "not_a_run": str(not_a_run),
        "file": str(a_file),
        "missing": str(root / "missing"),
        "missing_map": str(root / "no_such_map.txt"),
        "root": root,
    }


@pytest.fixture
def tripwires(monkeypatch, paths):
    def no_training(*args, **kwargs):
        raise Tripwire("training started")

    real_make = envs.make

    def cheap_make(name, *args, **kwargs):
        if name.startswith(("e1", "e2")):
            raise Tripwire(f"built the MJX scene {name} before rejecting the command line")
        return real_make(name, *args, **kwargs)

    monkeypatch.setattr(train, "run", no_training)
    monkeypatch.setattr(envs, "make", cheap_make)
    monkeypatch.chdir(paths["root"])  # anything written to runs/ stays out of the repo


NON_POSITIVE = st.integers(min_value=-(10**6), max_value=0).map(str)
NOT_AN_INT = st.sampled_from(["abc", "1.5", "", "1e3", "ten", "--"])
BAD_THRESHOLD = st.one_of(
    st.floats(max_value=0.0, allow_nan=False).map(repr),
    st.floats(min_value=1.0, exclude_min=True, allow_nan=False).map(repr),
    st.sampled_from(["nan", "inf", "-inf", "x"]),
)
ENV_NAME = st.text(alphabet="abcdegimrxz0123-_", min_size=1, max_size=10).filter(
    lambda name: name not in envs.list_envs() and not name.startswith("-")
)


def bad_options(cli: str, paths: dict):
    """Strategy of (argv fragment, its reason) with one invalid option."""
    options = [
        st.tuples(st.just("--seeds"), st.one_of(NON_POSITIVE, NOT_AN_INT)),
        st.tuples(st.just("--total-steps"), st.one_of(NON_POSITIVE, NOT_AN_INT)),
        st.tuples(st.just("--num-envs"), st.one_of(NON_POSITIVE, NOT_AN_INT)),
        st.tuples(st.just("--num-envs"), st.integers(50_001, 10**7).map(str)),  # > capacity
        st.tuples(st.just("--eval-episodes"), st.one_of(NON_POSITIVE, NOT_AN_INT)),
        st.tuples(st.just("--seed"), st.integers(max_value=-1).map(str)),
        st.tuples(st.just("--devices"), st.one_of(NON_POSITIVE, NOT_AN_INT)),
        st.tuples(st.just("--env"), ENV_NAME),
        st.tuples(st.just("--algo"), st.sampled_from(["ddqn", "NDDQN", "all2", ""])),
        st.tuples(st.just("--mode"), st.sampled_from(["fast", "", "Kinematic"])),
        st.tuples(st.just("--bogus-option"), st.just("1")),
        st.just(("--seeds",)),  # a missing value
        st.tuples(st.just("--resume")),
        st.tuples(
            st.just("--resume"),
            st.just("--out"),
            st.sampled_from([paths[k] for k in ("empty", "not_a_run", "file", "missing")]),
        ),
        st.tuples(st.just("--map"), st.sampled_from([paths["missing_map"], paths["empty"]])),
        st.just(("--map", paths["missing_map"], "--env", "e1")),
        # Greedy evaluations during training and their stop rule.
        st.tuples(
            st.just("--eval-every"), st.one_of(st.integers(max_value=-1).map(str), NOT_AN_INT)
        ),
        st.tuples(st.just("--eval-every"), st.just("2"), st.just("--eval-batch"), NON_POSITIVE),
        # A stop rule with no evaluations to stop on (E1/E2 evaluate by default: turn it off).
        st.tuples(
            st.just("--eval-every"), st.just("0"), st.just("--stop-when"), st.just("success=0.9")
        ),
        st.tuples(
            st.just("--eval-every"),
            st.just("1"),
            st.just("--stop-when"),
            st.sampled_from(
                [
                    "success=1.5",
                    "success=nan",
                    "per_leg=0",
                    "consecutive=2",
                    "speed=1",
                    "success",
                    "success=0.9,consecutive=0",
                    "success=0.9,consecutive=x",
                    "",
                ]
            ),
        ),  # fmt: skip
    ]
    if cli != "ablation":  # the robot options (experiments/robot_options.py)
        options += [
            st.tuples(st.just("--rays"), st.one_of(NON_POSITIVE, NOT_AN_INT)),
            st.tuples(st.just("--range-frames"), st.one_of(NON_POSITIVE, NOT_AN_INT)),
            st.tuples(
                st.just("--action-duration"), st.sampled_from(["0", "-1", "nan", "inf", "x"])
            ),
            st.tuples(st.just("--fan"), st.sampled_from(["180", "back", ""])),
            st.tuples(st.just("--action-set"), st.sampled_from(["stop", "Paper", ""])),
            st.tuples(st.just("--mover-speed"), st.sampled_from(["0.2", "-1", "nan", "x"])),
            # The DQN family's learner options (experiments.agent_options.LEARNER_OPTIONS).
            st.tuples(st.just("--batch-size"), st.one_of(NON_POSITIVE, NOT_AN_INT)),
            st.tuples(
                st.just("--updates-per-iteration"),
                st.one_of(st.integers(max_value=-1).map(str), NOT_AN_INT),
            ),
            st.tuples(st.just("--learning-rate"), st.sampled_from(["0", "-1e-3", "nan", "inf"])),
            st.tuples(
                st.just("--algo"),
                st.just("ppo"),
                st.sampled_from(["--batch-size", "--updates-per-iteration"]),
                st.just("8"),
            ),
        ]
    if cli != "ablation":  # the ablation's --threshold is a return, any number
        options.append(st.tuples(st.just("--threshold"), BAD_THRESHOLD))
    if cli == "grid":
        sizes = st.one_of(st.integers(-50, 200).filter(lambda s: s not in (10, 20, 30)).map(str))
        options.append(st.tuples(st.just("--size"), st.one_of(sizes, NOT_AN_INT)))
    return st.one_of(options)


def check_rejected(call, capsys) -> str:
    """Run `call()`; assert a non-zero exit and a short error; returns stderr."""
    try:
        code = call()
    except SystemExit as exit_:
        code = exit_.code
    out, err = capsys.readouterr()
    assert code not in (0, None), f"exit code {code!r}; stderr: {err!r}"
    assert "Traceback" not in err + out
    lines = err.strip().splitlines()
    assert lines, "no message on stderr"
    # argparse's own errors too: one line, not the usage block (experiments.cli.Parser)
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert len(lines[0]) < 400, "a short message"
    return err


@settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(data=st.data())
def test_invalid_command_lines_are_rejected(data, paths, tripwires, capsys):
    cli = data.draw(st.sampled_from(sorted(CLIS)))
    bad = list(data.draw(bad_options(cli, paths)))
    quick = data.draw(st.booleans())
    # --quick replaces the sizes in experiments.pipeline.run_spec (not in the ablation, where an
    # explicit option wins): a too-large --num-envs is then legitimately ignored.
    too_many_envs = bad[0] == "--num-envs" and bad[1].isdigit() and int(bad[1]) > 0
    assume(not (quick and cli != "ablation" and too_many_envs))
    argv = ["--devices", str(jax.local_device_count()), "--no-progress"]
    if quick:
        argv.append("--quick")
    if cli == "ablation" and data.draw(st.booleans()):
        argv += ["--env", "grid10"]  # else its default, e1: an MJX scene (tripwire)
    argv += bad
    capsys.readouterr()
    check_rejected(lambda: CLIS[cli](argv), capsys)


@pytest.mark.parametrize(
    "argv, reason",
    [
        (["--seeds", "-3"], "--seeds must be >= 1"),
        (["--total-steps", "0"], "--total-steps must be >= 1"),
        (["--total-steps", "0", "--quick"], "--total-steps must be >= 1"),
        (["--size", "13"], "argument --size: invalid choice: 13"),
        (["--env", "nosuchenv"], "unknown env 'nosuchenv'"),
        (["--eval-episodes", "abc"], "invalid int value: 'abc'"),
        (["--threshold", "1.5"], "--threshold must be in (0, 1], got 1.5"),
        (["--seed", "-1"], "--seed must be >= 0, got -1"),
        (["--resume"], "--resume needs --out"),
        (["--map", "no_such_map.txt"], "no_such_map.txt: not found"),
        (["--map", "no_such_map.txt", "--env", "e1"], "--map needs a grid env"),
        (["--rays", "0"], "--rays must be >= 1, got 0"),
        (["--range-frames", "0"], "--range-frames must be >= 1, got 0"),
        (["--action-duration", "-0.5"], "--action-duration must be a number of seconds > 0"),
        (["--action-duration", "nan"], "--action-duration must be a number of seconds > 0"),
        (["--action-duration", "1000"], "is longer than the episode's 800 s"),
        (["--fan", "180"], "argument --fan: invalid choice: '180'"),
        (["--action-set", "stop"], "argument --action-set: invalid choice: 'stop'"),
        (["--mover-speed", "0.2"], "--mover-speed needs a scene with moving obstacles"),
        (["--mover-speed", "0.2", "--env", "e1"], "got --env e1"),
        (["--mover-speed", "0.2", "--env", "e2-static"], "e2-static's stand still"),
        (["--mover-speed", "-1", "--env", "e2"], "--mover-speed must be a speed >= 0"),
        (["--batch-size", "0"], "--batch-size must be >= 1, got 0"),
        (["--updates-per-iteration", "-1"], "--updates-per-iteration must be >= 0"),
        (["--learning-rate", "inf"], "--learning-rate must be a finite number > 0"),
        (["--algo", "ppo", "--learning-rate", "1e-3"], "--learning-rate: the DQN family's"),
        (["--sweep", "learning_rate=1e-4,1e-3", "--learning-rate", "1e-3"], "give one of them"),
    ],
)
def test_examples_name_the_reason(argv, reason, paths, tripwires, capsys):
    err = check_rejected(
        lambda: grid.cli(["--devices", str(jax.local_device_count()), *argv]), capsys
    )
    assert reason in err


def test_resume_needs_a_run_directory(paths, tripwires, capsys):
    for out in ("empty", "not_a_run", "missing", "file"):
        argv = ["--devices", str(jax.local_device_count()), "--resume", "--out", paths[out]]
        err = check_rejected(lambda argv=argv: grid.cli(argv), capsys)
        assert "--resume" in err and ("not a run" in err or "not a directory" in err), err


@pytest.mark.parametrize(
    "main, argv, line",
    [
        (e1.cli, ["--seedz", "2"], "error: unrecognized option --seedz (did you mean --seeds?)"),
        (
            e1.cli,
            ["--seeds", "2", "--num-ens=4"],
            "unrecognized option --num-ens (did you mean --num-envs?)",
        ),
        (
            e1.cli,
            ["--algo", "nddq"],
            "argument --algo: invalid choice: 'nddq' (did you mean nddqn?)",
        ),
        (grid.cli, ["--sise", "20"], "error: unrecognized option --sise (did you mean --size?)"),
        (
            grid.cli,
            ["--size", "15"],
            "argument --size: invalid choice: 15 (choose from 10, 20, 30)",
        ),
        (e1.cli, ["--zzzz"], "--zzzz (python -m experiments.e1 --help lists the options)"),
        (
            ablation.main,
            ["--confgs", "dqn"],
            "unrecognized option --confgs (did you mean --configs?)",
        ),
    ],
)
def test_a_misspelled_option_or_choice_is_one_line_naming_the_closest(
    main, argv, line, tripwires, capsys
):
    err = check_rejected(lambda: main(argv), capsys)
    assert line in err


def test_closest_prefers_the_fewest_edits_then_the_same_length():
    known = ["--seed", "--seeds", "--out", "--sweep"]
    assert cli.closest("--seedz", known, strip="-") == "--seeds"
    assert cli.closest("--sed", known, strip="-") == "--seed"
    assert cli.closest("--bogus", known, strip="-") is None  # "--" alone is no likeness
    assert cli.closest("dqm", ["nddqn", "dqn", "ppo"]) == "dqn"


def test_help_shows_the_learner_and_greedy_defaults_the_experiment_runs_with():
    """`python -m experiments.e1 --help` says 2 updates per iteration and batches of 32:
    the values `config.from_args` gives e1 (E1_LEARNER, E1_STOP), not the generic ones."""
    parser = common.build_parser(E1, "e1")
    helps = {action.dest: " ".join(action.help.split()) for action in parser._actions}
    for name, value in (*E1.learner, *E1.greedy):
        expected = f"--{name.replace('_', '-')}" if value is True else f"default {value}"
        assert expected in helps[name], (name, helps[name])
    assert "default 2 on e1, else 4" in helps["updates_per_iteration"]
    assert "default 32 on e1, else 16" in helps["eval_batch"]
    e2_helps = {
        a.dest: " ".join(a.help.split())
        for a in common.build_parser(e2.DEFAULTS, "e2")._actions
        if a.help
    }
    assert "default 2 on e2, else 4" in e2_helps["updates_per_iteration"]  # E2_LEARNER's 2
    assert "default 2000000 on e2, else 50000" in e2_helps["capacity"]  # and its own replay
    assert "default 128 on e2, else 64" in e2_helps["batch_size"]


def test_e1_docstring_says_it_stops_when_trusted():
    assert "after the whole step budget" not in e1.__doc__
    assert "every 5 chunks" in e1.__doc__ and dict(E1.greedy)["eval_every"] == 5


@pytest.mark.parametrize("main", [e1.cli, e2.cli])
def test_a_grid_map_on_a_scene_experiment_is_refused(main, tripwires, capsys):
    grid10 = str(Path(envs.__file__).parent / "maps" / "grid10.txt")
    argv = ["--devices", str(jax.local_device_count()), "--map", grid10, "--quick"]
    err = check_rejected(lambda: main(argv), capsys)
    assert "--map needs a grid env" in err
