"""experiments.ablation: the Table 5 runner end to end, its tables, and comparison.md."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from experiments import ablation, outputs, report
from nddqn_jax.presets import LABELS, PRESETS

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_ablation_runner_writes_both_tables_for_all_five_configs(tmp_path):
    out = tmp_path / "abl"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    # A threshold every run reaches at its first chunk with episodes: with 4 envs x 64
    # iterations per chunk that is env step 256 for every seed, so the column is exact.
    # (Compilation dominates: 5 configs, about 60 s with a cold JAX cache, 20 s warm.)
    proc = subprocess.run(
        [sys.executable, "-m", "experiments.ablation", "--env", "grid10", "--seeds", "2",
         "--quick", "--total-steps", "1024", "--num-envs", "4", "--eval-episodes", "2",
         "--return-threshold", "-1000", "--no-progress", "--out", str(out)],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = list(csv.DictReader((out / "ablation.csv").open()))
    assert [r["config"] for r in rows] == list(PRESETS)
    for r in rows:
        assert r["seeds"] == "2" and r["env_steps"] == "1024"
        assert (r["reached"], r["not_reached"]) == ("2", "0")
        assert float(r["steps_to_threshold_mean"]) == 256.0
        assert float(r["steps_to_threshold_ci95"]) == 0.0
        assert 0.0 <= float(r["success_rate_mean"]) <= 1.0
        assert r["final_return_n"] == "2"
        assert (out / r["config"] / "eval.json").is_file()
    seeds = list(csv.DictReader((out / "ablation_seeds.csv").open()))
    assert len(seeds) == 2 * len(PRESETS)
    text = (out / "ablation.md").read_text()
    for name in PRESETS:
        assert f"| {LABELS[name]} |" in text  # the paper's labels
    assert "256 ± 0 (2/2 reached, 0 not reached)" in text
    assert "last 10% of chunks" in text
    # One ordinary run per configuration, as the notebooks read them.
    runs = outputs.select_runs(str(out))
    assert sorted(run.algo for run in runs) == sorted(PRESETS)
    # The notebook's table reads the same numbers as the runner's (one definition each).
    for r in rows:
        run = next(run for run in runs if run.algo == r["config"])
        row = outputs.summary_row([run], -1000.0)
        # ablation.csv keeps 6 significant digits
        assert np.mean(row["final_return"]) == pytest.approx(
            float(r["final_return_mean"]), rel=1e-5
        )
        assert row["steps_to_threshold"] == [256.0, 256.0]
    assert all(run.env_name == "grid10" and len(run.seeds) == 2 for run in runs)
    config = json.loads((out / "ablation.json").read_text())
    # Identical hyperparameters: the agents differ only in the three switches.
    agents = config["agents"]
    switches = {"double", "prioritized", "n_step"}
    reference = {k: v for k, v in agents["nddqn"].items() if k not in switches}
    for name, fields in agents.items():
        assert {k: v for k, v in fields.items() if k not in switches} == reference, name
    assert config["run"]["stop_at_threshold"] is False

    # --resume after an interruption before `dqn` started: the finished configurations
    # are reloaded (their checkpoints are not rewritten), `dqn` trains, and the table
    # comes out the same (training and evaluation are deterministic given the seeds).
    import shutil

    shutil.rmtree(out / "dqn")
    for name in ("ablation.md", "ablation.csv", "ablation_seeds.csv"):
        (out / name).unlink()
    ckpts = {p: p.stat().st_mtime_ns for p in out.glob("*/checkpoints/*")}
    proc = subprocess.run(
        [*proc.args, "--resume"], cwd=tmp_path, env=env, capture_output=True, text=True,
        timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.count("resumed from chunk") == len(PRESETS) - 1
    assert {p: p.stat().st_mtime_ns for p in ckpts} == ckpts
    assert list(csv.DictReader((out / "ablation_seeds.csv").open())) == seeds


def test_default_thresholds_and_defaults():
    assert ablation.default_return_threshold("grid10") == 50.0  # shaped: task return
    assert ablation.default_return_threshold("grid10", "paper") == 100.0
    assert ablation.default_return_threshold("e1", "progress") == 350.0
    with pytest.raises(ValueError, match="reward"):
        ablation.default_return_threshold("grid10", "sparse")
    with pytest.raises(ValueError, match="--return-threshold"):
        ablation.default_return_threshold("cartpole")
    e1 = ablation.experiment_defaults("e1")
    assert dict(e1.train_env_overrides) == {"task": "random-goals"}
    assert dict(e1.eval_env_overrides) == {"task": "tour"}
    assert ablation.experiment_defaults("grid20").total_steps == 300_000


def test_cli_errors_are_one_line(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.run(
        [sys.executable, "-m", "experiments.ablation", "--env", "grid10", "--seeds", "0",
         "--quick", "--out", str(tmp_path / "x")],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2
    assert "--seeds must be >= 1" in proc.stderr and "Traceback" not in proc.stderr


def _eval_json(path: Path, success, returns, lengths, steps, converged):
    per_seed = [
        {"success_rate": s, "mean_return": r, "path_length_m": length}
        for s, r, length in zip(success, returns, lengths, strict=True)
    ]
    path.mkdir(parents=True)
    (path / "eval.json").write_text(
        json.dumps(
            {
                "seeds": list(range(len(success))),
                "per_seed": per_seed,
                "converged_at": converged,
                "convergence_definition": "moving success >= 0.9",
                "train_env_steps": steps,
                "train_wall_s": 12.5,
            }
        )
    )


def test_comparison_table_is_mean_and_ci_over_seeds(tmp_path):
    _eval_json(tmp_path / "nddqn", [1, 2, 3, 4, 5], [10, 10, 10, 10, 10],
               [5.0, None, 7.0, 9.0, 11.0], 1000,
               [{"env_steps": 100}, None, {"env_steps": 300}, None, None])  # fmt: skip
    _eval_json(tmp_path / "ppo", [0.5, 0.5], [1.0, 3.0], [None, None], 1000, [None, None])
    text = report.write_comparison(tmp_path, ["nddqn", "ppo"], "grid10")
    assert text == (tmp_path / "comparison.md").read_text()
    # [1..5]: 3 ± 1.9632; [1, 3]: 2 ± 12.7062; path lengths of nddqn: 4 finite of 5.
    assert "| success_rate | 3.0 ± 2.0 | 0.50 ± 0.00 |" in text
    assert "| mean_return | 10 ± 0 | 2 ± 13 |" in text
    assert "| path_length_m | 8.0 ± 4.1 [4 of 5 finite] | n/a |" in text
    assert "200 ± 1271 (2/5 reached, 3 not reached)" in text
    assert "not reached (0/2)" in text
    assert "the same 1000 env steps per seed" in text
    with pytest.raises(FileNotFoundError, match="dqn"):
        report.write_comparison(tmp_path, ["nddqn", "dqn"], "grid10")


def test_algo_all_trains_each_algorithm_in_its_own_directory(tmp_path, monkeypatch):
    """The `--algo all` loop of experiments.common, with training replaced by a stub."""
    from experiments import cli, common, config

    calls = []

    def fake_run(session, defaults, args):
        calls.append((args.algo, Path(args.out), defaults.stop_at_threshold, args.seeds))
        _eval_json(Path(args.out), [1.0, 0.0], [5.0, 5.0], [3.0, 3.0], 4096, [None, None])
        return 0

    monkeypatch.setattr(common, "_run", fake_run)
    defaults = common.ExperimentDefaults(name="grid", env="grid10", total_steps=1000)
    parser = common.build_parser(defaults, "test")
    args = parser.parse_args(["--algo", "all", "--seeds", "2", "--out", str(tmp_path)])
    assert common.run_all(cli.Session("test"), defaults, config.from_args(defaults, args)) == 0
    # Every algorithm, in its own sub-directory, with early stopping off (equal budgets).
    assert calls == [(a, tmp_path / a, False, 2) for a in common.COMPARED_ALGOS]
    text = (tmp_path / "comparison.md").read_text()
    assert "| metric | NDDQN | DQN | PPO |" in text
    assert "| success_rate | 0.5 ± 6.4 | 0.5 ± 6.4 | 0.5 ± 6.4 |" in text


def test_interrupted_study_names_its_resume_command(tmp_path, monkeypatch, capsys):
    import jax

    from nddqn_jax import train

    def stopped(agent, run_config, out, **kwargs):
        raise train.TrainingInterrupted(
            f"stopped by SIGINT after chunk 2; checkpoint {out}/c.npz; "
            f"continue with --resume --out {out}"
        )

    monkeypatch.setattr(train, "run", stopped)
    out = tmp_path / "study"
    code = ablation.main(
        ["--env", "grid10", "--quick", "--seeds", "2", "--no-progress", "--out", str(out),
         "--devices", str(jax.local_device_count())]
    )  # fmt: skip
    err = capsys.readouterr().err
    assert code == 130
    assert err.startswith("interrupted: nddqn stopped by SIGINT after chunk 2; checkpoint ")
    assert err.strip().endswith(
        f"continue with: python -m experiments.ablation --resume --out {out}"
    )


def test_training_exit_codes(capsys):
    from experiments.common import training_exit
    from nddqn_jax import train

    assert training_exit(train.TrainingInterrupted("stopped")) == 130
    assert training_exit(train.NonFiniteError("nan in chunk 3")) == 3
    assert capsys.readouterr().err.splitlines() == ["interrupted: stopped", "error: nan in chunk 3"]
