"""`--resume --out DIR` alone continues a run with its own options; dash-free names; warnings.

The runs are `--quick` grid runs in-process, interrupted by a SIGINT after a chosen
chunk (as `tests/test_cli_signals.py` does).
"""

from __future__ import annotations

import json
import os
import signal
import warnings

import jax
import pytest

from experiments import ablation, cli, grid
from nddqn_jax import logs, train
from nddqn_jax.presets import LABELS, PRESETS, canonical

DEVICES = ["--devices", str(jax.local_device_count())]


def _stop_after_chunk(monkeypatch, chunk: int, only: str | None = None) -> None:
    real_run = train.run

    def run(agent, run_config, out, **kwargs):
        def on_chunk(done, rows):
            if done == chunk and (only is None or out.name == only):
                os.kill(os.getpid(), signal.SIGINT)

        return real_run(agent, run_config, out, on_chunk=on_chunk, **kwargs)

    monkeypatch.setattr(train, "run", run)


@pytest.mark.slow
def test_resume_alone_continues_with_the_runs_own_options(tmp_path, monkeypatch, capsys):
    # The case: a grid20, 2-seed run resumed with only --resume --out.
    out = tmp_path / "run"
    with monkeypatch.context() as patch:
        _stop_after_chunk(patch, 2)
        code = grid.cli(["--size", "20", "--seeds", "2", "--quick", "--no-progress",
                         "--out", str(out), *DEVICES])  # fmt: skip
    assert code == 130
    capsys.readouterr()
    code = grid.cli(["--resume", "--out", str(out), "--no-progress", *DEVICES])
    printed = capsys.readouterr()
    assert code == 0, printed.err
    assert "training nddqn on grid20 (2 seed(s)" in printed.out
    assert "resumed from chunk 2 of" in printed.out
    evaluation = json.loads((out / "eval.json").read_text())
    assert evaluation["seeds"] == [0, 1]

    # Options that contradict the run are one-line errors naming the option.
    for extra, option in (
        (["--size", "10"], "--size 10"),
        (["--algo", "dqn"], "--algo dqn"),
        (["--seeds", "1"], "--seeds 1"),
        (["--env", "grid10"], "--env grid10"),
    ):
        code = grid.cli(["--resume", "--out", str(out), *extra, *DEVICES])
        err = capsys.readouterr().err.strip()
        assert code == 2 and len(err.splitlines()) == 1, err
        assert err.startswith(f"error: {option} contradicts the"), err
    # ... while an option that agrees with it is fine.
    code = grid.cli(["--resume", "--out", str(out), "--seeds", "2", "--no-progress", *DEVICES])
    assert code == 0, capsys.readouterr().err


@pytest.mark.slow
def test_algo_all_resumes_every_algorithm_from_the_parent_directory(tmp_path, monkeypatch, capsys):
    out = tmp_path / "all"
    with monkeypatch.context() as patch:
        _stop_after_chunk(patch, 1, only="dqn")
        code = grid.cli(["--algo", "all", "--quick", "--no-progress", "--out", str(out), *DEVICES])
    err = capsys.readouterr().err
    assert code == 130
    assert err.strip().endswith(f"--resume --out {out}")  # the parent, not out/dqn
    assert not (out / "ppo").exists()
    code = grid.cli(["--resume", "--out", str(out), "--no-progress", *DEVICES])
    printed = capsys.readouterr()
    assert code == 0, printed.err
    assert printed.out.count("resumed from chunk") == 2  # nddqn (finished) and dqn
    assert (out / "comparison.md").is_file() and (out / "ppo" / "eval.json").is_file()
    # PPO has no epsilon or beta: nan in its metrics.csv, numbers in the DQN family's.
    ppo_rows = logs.read_csv(out / "ppo" / "metrics.csv")
    assert ppo_rows and all(r["epsilon"] == r["beta"] == "nan" for r in ppo_rows)
    dqn_rows = logs.read_csv(out / "dqn" / "metrics.csv")
    assert dqn_rows and all(0.0 <= float(r["epsilon"]) <= 1.0 for r in dqn_rows)


def test_resume_refuses_a_run_of_another_experiment(tmp_path, capsys):
    (tmp_path / "config.json").write_text(json.dumps({"experiment": "e1", "cli": {}}))
    code = grid.cli(["--resume", "--out", str(tmp_path), *DEVICES])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "python -m experiments.e1" in err


def test_names_need_no_leading_dash():
    assert not [name for name in PRESETS if name.startswith("-")]
    parser = ablation.build_parser()
    assert parser.parse_args(["--configs", "no-per", "dqn"]).configs == ["no-per", "dqn"]
    assert canonical("-PER") == "no-per"  # runs written under the old names still read
    assert LABELS["no-per"] == "\u2212PER"


def test_ablation_table_shows_the_papers_labels(tmp_path):
    results = [
        ablation.ConfigResult(name, (0, 1), (1.0, 2.0), (10, 20), (1.0, 0.5), 100, 1.0)
        for name in ("nddqn", "no-nstep", "no-per", "no-double", "dqn")
    ]
    text = ablation.write_tables(tmp_path, results, "grid10", 100.0, 4)
    for shown in ("| NDDQN |", "| \u2212N-step |", "| \u2212PER |", "| \u2212DQL |", "| DQN |"):
        assert shown in text


def test_one_seed_does_not_warn_and_a_warning_is_one_line(monkeypatch, capsys):
    monkeypatch.setattr(jax, "devices", lambda: ["cpu0", "cpu1"])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any warning fails the one-seed call
        assert train._shardings(None, 1) is None

    with pytest.warns(UserWarning, match="3 seed"):  # 3 seeds on 2 devices: it warns
        train._shardings(None, 3)
    shown = []

    def body(session):
        # Inside a CLI a warning prints as one line, without its source line.
        shown.append(warnings.formatwarning("3 seed(s) do not split", UserWarning, "x.py", 7))
        return 0

    assert cli.run_cli("prog", body) == 0
    assert shown == ["warning: 3 seed(s) do not split\n"]
    assert warnings.formatwarning("m", UserWarning, "x.py", 7) != "warning: m\n"  # restored


def test_help_has_size_and_no_none_defaults(capsys):
    with pytest.raises(SystemExit):
        grid.cli(["--help"])
    text = capsys.readouterr().out
    assert "--size {10,20,30}" in text
    assert "(default: None)" not in text and "(default: False)" not in text


def test_unknown_env_is_named(capsys):
    assert ablation.main(["--env", "nonexistent", *DEVICES]) == 2
    assert capsys.readouterr().err.startswith("error: unknown env 'nonexistent'")


def test_a_run_from_before_the_learner_options_resumes_with_its_own_learner():
    from experiments import common

    agent = {
        "learning_rate": 2e-4,
        "batch_size": 32,
        "updates_per_iteration": 3,
        "capacity": 50_000,
    }
    cli_entry = {"algo": "dqn", "env": "grid10"}  # no learner keys: written before them
    saved = {"algo": "dqn", "agent": {**agent, "gamma": 0.95}, "cli": cli_entry}
    options = common.saved_options(saved)
    assert {name: options[name] for name in agent} == agent
    assert options["gamma"] == 0.95  # the discount the run trained with, from its agent
    # Nor the teacher: a run from before it had none (None keeps the default, off).
    own = {*agent, "gamma"}
    assert all(options[name] is None for name in common.LEARNER_OPTIONS if name not in own)
    # PPO, and a study.json (no agent), keep None: the options do not apply there.
    ppo = {"algo": "ppo", "agent": {"learning_rate": 3e-4}, "cli": {"algo": "ppo"}}
    assert all(common.saved_options(ppo)[name] is None for name in common.LEARNER_OPTIONS)
    study = {"cli": {"algo": "all"}}
    assert all(common.saved_options(study)[name] is None for name in common.LEARNER_OPTIONS)
    # What the cli entry recorded wins over the agent (both agree in a real run).
    given = {**saved, "cli": {**cli_entry, "batch_size": 32}}
    assert common.saved_options(given)["batch_size"] == 32
