"""`python -m experiments.figures` without the notebook packages, and its `figures` extra."""

from __future__ import annotations

import json
import re
import sys
import tomllib
from pathlib import Path

import pytest

from experiments import figures

REPO = Path(__file__).resolve().parents[1]


def _run_dir(path: Path) -> Path:
    path.mkdir(parents=True)
    (path / "config.json").write_text(json.dumps({"env": "grid10", "algo": "nddqn", "run": {}}))
    (path / "metrics.csv").write_text("chunk,seed,env_steps,mean_return,moving_success\n")
    return path


@pytest.mark.parametrize("module", ["nbclient", "nbformat"])
def test_missing_notebook_package_is_one_error_line_and_exit_2(
    module, tmp_path, monkeypatch, capsys
):
    run = _run_dir(tmp_path / "run")
    # `import <module>` raises ImportError from now on, as on a base install.
    monkeypatch.setitem(sys.modules, module, None)
    with pytest.raises(ImportError):
        __import__(module)
    code = figures.main([str(run), "--out", str(tmp_path / "figs")])
    captured = capsys.readouterr()
    assert code == 2
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("error: ") and module in lines[0]
    assert 'pip install -e ".[figures]"' in lines[0]
    assert not (tmp_path / "figs").exists()  # nothing was attempted


def test_missing_ipykernel_is_reported_too(monkeypatch):
    monkeypatch.setitem(sys.modules, "ipykernel", None)
    assert figures.missing_packages() == ["ipykernel"]
    with pytest.raises(
        figures.MissingPackagesError, match=re.escape('pip install -e ".[figures]"')
    ):
        figures.execute("paths", "runs", "figs")


def test_figures_extra_matches_the_test_extra():
    extras = tomllib.loads((REPO / "pyproject.toml").read_text())["project"][
        "optional-dependencies"
    ]

    def ranges(extra):
        return {re.split(r"[<>=!~ ]", spec, maxsplit=1)[0]: spec for spec in extras[extra]}

    figure_ranges, test_ranges = ranges("figures"), ranges("test")
    assert set(figure_ranges) == {"nbclient", "nbformat", "ipykernel"}
    for name, spec in figure_ranges.items():
        assert test_ranges[name] == spec  # the test extra keeps them, at the same ranges
    assert 'pip install -e ".[figures]"' in figures.__doc__


def _executed(argv, monkeypatch) -> list[str]:
    """The notebooks `figures.main(argv)` runs (their execution replaced by a record)."""
    names = []
    monkeypatch.setattr(figures, "execute", lambda name, runs, fig_dir: names.append(name))
    assert figures.main(argv) == 0
    return names


def test_a_single_run_gets_no_ablation_figures(tmp_path, monkeypatch, capsys):
    run = _run_dir(tmp_path / "runs" / "one")
    out = ["--out", str(tmp_path / "figs")]
    assert _executed([str(run), *out], monkeypatch) == ["reward_curves", "paths"]
    assert "ablation: skipped" in capsys.readouterr().out
    # asked for by name, it runs
    assert _executed([str(run), "--notebooks", "ablation", *out], monkeypatch) == ["ablation"]


def test_runs_of_several_configurations_get_the_ablation(tmp_path, monkeypatch):
    for algo in ("nddqn", "dqn"):
        run = _run_dir(tmp_path / "runs" / algo)
        config = json.loads((run / "config.json").read_text())
        (run / "config.json").write_text(json.dumps({**config, "algo": algo}))
    argv = [str(tmp_path / "runs"), "--out", str(tmp_path / "figs")]
    assert _executed(argv, monkeypatch) == list(figures.NAMES)


def test_the_kernel_prints_no_unencrypted_tcp_warning(capfd):
    pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    import nbclient
    import nbformat

    notebook = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell("print(6 * 7)")])
    with figures._kernel_manager() as km:
        nbclient.NotebookClient(notebook, timeout=120, kernel_name="python3", km=km).execute()
    assert notebook.cells[0].outputs[0]["text"] == "42\n"
    captured = capfd.readouterr()
    assert "without encryption" not in captured.err + captured.out
