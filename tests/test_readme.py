"""The README's commands: each one is tried by CI (`.ci/readme_commands.py`), none is stale.

Running them all takes minutes, so `.ci/run` does that after the tests; here only what
is cheap: every documented experiment command has smoke options (so CI runs it), and
every option it uses exists in that CLI's parser.
"""

from __future__ import annotations

import importlib.util
import re
import shlex
import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location(
    "readme_commands", REPO / ".ci" / "readme_commands.py"
)
readme_commands = importlib.util.module_from_spec(spec)
spec.loader.exec_module(readme_commands)

COMMANDS = [
    command
    for command, reason in readme_commands.commands((REPO / "README.md").read_text())
    if command.startswith("python -m experiments.") and reason is None
]


def _parser(module: str, words: list[str]):
    from experiments import (
        ablation,
        common,
        defaults,
        e2,
        failures,
        figures,
        generalise,
        grid,
        shielded,
    )

    if module == "experiments.ablation":
        return ablation.build_parser()
    if module == "experiments.grid":
        return common.build_parser(defaults.grid_defaults(10), "", grid._add_options)
    if module == "experiments.e1":
        return common.build_parser(defaults.E1, "")
    if module == "experiments.e2":
        return common.build_parser(defaults.E2, "", e2._add_options)
    if module == "experiments.shielded":
        return shielded.build_parser()
    if module == "experiments.failures":
        return failures.build_parser()
    if module == "experiments.generalise":
        return common.build_parser(defaults.GENERALISE, "", generalise._add_options)
    if module == "experiments.figures":
        return figures.build_parser()
    return None


def test_the_readme_documents_the_main_commands():
    modules = {shlex.split(c)[2] for c in COMMANDS}
    assert {"experiments.e1", "experiments.grid", "experiments.ablation"} <= modules
    assert "experiments.generalise" in modules
    # ... and CI runs them all: none is skipped by a name that merely contains a skip key
    assert {"experiments.export", "experiments.replay", "experiments.figures"} <= modules


@pytest.mark.parametrize("command", COMMANDS)
def test_each_documented_command_parses_and_has_smoke_options(command):
    readme_commands.smoke_options(command)  # raises for a command CI would not know
    words = shlex.split(command)
    parser = _parser(words[2], words)
    if parser is not None:
        parser.parse_args(words[3:])  # SystemExit (usage error) on a stale option


def test_the_extras_come_before_the_commands_that_need_them():
    readme = (REPO / "README.md").read_text()
    assert readme.index('pip install -e ".[export]"') < readme.index("python -m experiments.export")


def test_the_tensorboard_extra_installs_tensorboard():
    """`tensorboard --logdir` (docs/usage.md) needs tensorboard, not tensorboardX alone."""
    import tomllib

    extras = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    names = {
        re.split(r"[<>=\[ ]", spec)[0] for spec in extras["optional-dependencies"]["tensorboard"]
    }
    assert {"tensorboard", "tensorboardX"} <= names


@pytest.mark.parametrize("path", ["policy.onnx", "policy.npz", "my_policy.onnx"])
def test_exported_files_at_the_root_are_ignored(path):
    if shutil.which("git") is None or not (REPO / ".git").exists():
        pytest.skip("not a git checkout")
    ignored = subprocess.run(["git", "-C", str(REPO), "check-ignore", "-q", path])
    assert ignored.returncode == 0, f"{path} at the repository root is not in .gitignore"
