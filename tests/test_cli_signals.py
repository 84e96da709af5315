"""Ctrl-C at any moment of a CLI run: checkpoint kept, one line naming `--resume`, exit 130.

The CLIs run in-process on `--quick` grid budgets; a SIGINT is sent to this process
at a chosen moment (a training chunk, the last chunk, the evaluation, the figures,
between two configurations of an ablation) by wrapping the function that runs then.
Each interrupted run must then continue with `--resume --out DIR` alone.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import jax
import pytest

from experiments import ablation, grid, report
from nddqn_jax import checkpoint, train

DEVICES = ["--devices", str(jax.local_device_count())]
REPO = Path(__file__).resolve().parents[1]


def _sigint() -> None:
    os.kill(os.getpid(), signal.SIGINT)


def _interrupt_training_at(monkeypatch, chunk_of: callable) -> None:
    """Send SIGINT after chunk `chunk_of(total_chunks)` of every train.run."""
    real_run = train.run

    def run(agent, run_config, out, **kwargs):
        total = -(-run_config.total_env_steps // agent.config.steps_per_chunk)

        def on_chunk(chunk, rows):
            if chunk == chunk_of(total):
                _sigint()

        return real_run(agent, run_config, out, on_chunk=on_chunk, **kwargs)

    monkeypatch.setattr(train, "run", run)


def _interrupt_before(monkeypatch, module, name: str) -> None:
    real = getattr(module, name)

    def wrapped(*args, **kwargs):
        _sigint()  # arrives while the function runs; it finishes, then the CLI stops
        return real(*args, **kwargs)

    monkeypatch.setattr(module, name, wrapped)


def _check_interrupted(code: int, err: str, out: Path, prog: str) -> None:
    assert code == 130, err
    assert "Traceback" not in err
    lines = [line for line in err.strip().splitlines() if line.startswith("interrupted:")]
    assert len(lines) == 1, err
    assert lines[0].endswith(f"continue with: python -m experiments.{prog} --resume --out {out}")


MOMENTS = {
    "chunk 2": lambda mp: _interrupt_training_at(mp, lambda total: 2),
    "last chunk": lambda mp: _interrupt_training_at(mp, lambda total: total),
    "evaluation": lambda mp: _interrupt_before(mp, report, "evaluate_and_write"),
    "figures": lambda mp: _interrupt_before(mp, report, "write_figures"),
}


@pytest.mark.parametrize("moment", list(MOMENTS))
def test_grid_cli_stops_at_any_moment_and_resumes(moment, tmp_path, monkeypatch, capsys):
    out = tmp_path / "run"
    argv = ["--quick", "--no-progress", "--out", str(out), *DEVICES]
    with monkeypatch.context() as patch:
        MOMENTS[moment](patch)
        code = grid.cli(argv)
    _check_interrupted(code, capsys.readouterr().err, out, "grid")
    assert checkpoint.latest(out / "checkpoints") is not None
    # `--resume --out DIR` alone finishes the run from its checkpoint.
    code = grid.cli(["--resume", "--out", str(out), "--no-progress", *DEVICES])
    printed = capsys.readouterr()
    assert code == 0, printed.err
    assert "resumed from chunk" in printed.out
    assert (out / "summary.md").is_file() and (out / "paths.png").is_file()


@pytest.mark.slow
def test_ablation_signal_in_a_configurations_last_chunk_stops_the_study(
    tmp_path, monkeypatch, capsys
):
    out = tmp_path / "study"
    argv = ["--env", "grid10", "--quick", "--seeds", "1", "--configs", "nddqn", "dqn",
            "--no-progress", "--out", str(out), *DEVICES]  # fmt: skip
    trained = []
    real_run = train.run

    def run(agent, run_config, sub, **kwargs):
        trained.append(Path(sub).name)
        total = -(-run_config.total_env_steps // agent.config.steps_per_chunk)
        return real_run(
            agent, run_config, sub, on_chunk=lambda c, r: c == total and _sigint(), **kwargs
        )

    with monkeypatch.context() as patch:
        patch.setattr(train, "run", run)
        code = ablation.main(argv)
    err = capsys.readouterr().err
    _check_interrupted(code, err, out, "ablation")
    assert "nddqn stopped by SIGINT after chunk" in err
    assert trained == ["nddqn"]  # dqn never started
    assert not (out / "ablation.md").exists()

    code = ablation.main(["--resume", "--out", str(out), "--no-progress", *DEVICES])
    printed = capsys.readouterr()
    assert code == 0, printed.err
    assert "resumed from chunk" in printed.out
    assert (out / "dqn" / "eval.json").is_file() and (out / "ablation.md").is_file()
    # An option that contradicts the study is refused, naming it.
    code = ablation.main(["--resume", "--out", str(out), "--seeds", "3", *DEVICES])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.startswith("error: --seeds 3 contradicts the run in")


def test_sigint_in_a_real_process_exits_130_with_the_resume_command(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "experiments.grid", "--quick", "--no-progress", "--out", str(out)],
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": str(REPO)},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    line = proc.stdout.readline()  # "grid: training ... outputs in DIR": the run dir exists
    assert "training nddqn on grid10" in line, line
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    _check_interrupted(proc.returncode, err, out, "grid")
