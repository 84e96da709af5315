"""Run every command the README documents, on a smoke budget, as a new user would.

`python .ci/readme_commands.py [--list]` reads README.md's ```bash and ```python
blocks, and runs, in a fresh temporary directory (so `runs/` and `figs/` land there):
- each `python -m experiments.<name> ...` line, with the smoke options of
  `SMOKE_OPTIONS[<name>]` appended (`--quick --no-progress` for the experiments; small
  sizes for the benchmarks), in the README's order, so that `experiments.figures runs/grid`
  finds the grid runs made above it;
- each ```python block, as a script.
Lines that need what this machine does not have are skipped with the reason (`SKIP`):
GPUs, SLURM, several processes (tests/test_distributed.py covers those), jupyter,
package installs. A documented experiment command without an entry in SMOKE_OPTIONS
is an error, so a new README command cannot go untried. Exits non-zero on the first
command that fails, printing its output.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
EXPERIMENT = ("--quick", "--no-progress")
SMOKE_OPTIONS = {
    "experiments.e1": EXPERIMENT,
    "experiments.e2": EXPERIMENT,
    "experiments.generalise": EXPERIMENT,
    "experiments.grid": EXPERIMENT,
    "experiments.ablation": EXPERIMENT,
    "experiments.paper": ("--quick",),
    "experiments.oracle": ("--quick",),
    "experiments.shielded": ("--episodes", "2", "--no-random-goals", "--depth", "2"),
    "experiments.grid_paths": (),
    "experiments.failures": ("--episodes", "4", "--count", "1", "--steps", "2", "--horizon", "1"),
    "experiments.figures": (),
    "experiments.export": (),
    "experiments.replay": ("--episodes", "1", "--stride", "4"),
    "experiments.bench sumtree": (
        "--sizes",
        "4096:64",
        "--iters",
        "20",
        "--repeats",
        "1",
        "--drift-updates",
        "1000",
    ),  # fmt: skip
}
SKIP = {
    "--coordinator": "several processes (tests/test_distributed.py runs them)",
    "srun ": "SLURM",
    "CUDA_VISIBLE_DEVICES": "GPUs",
    "jax[cuda": "GPUs",
    "jupyter": "jupyter is not a dependency",
    "pip install": "the packages are installed already",
    "export ": "environment set-up of a skipped command",
    "--num-envs 1024": "sized for a GPU",
}


def _matches(key: str, part: str) -> bool:
    """A SKIP key ending in a space is a command name (matched at the start)."""
    return part.startswith(key) if key.endswith(" ") else key in part


def _blocks(text: str, language: str) -> list[str]:
    return re.findall(rf"```{language}\n(.*?)```", text, flags=re.S)


def commands(readme: str) -> list[tuple[str, str | None]]:
    """(command or python source, skip reason or None), in README order."""
    found: list[tuple[int, str, str | None]] = []
    for match in re.finditer(r"```(bash|python)\n(.*?)```", readme, flags=re.S):
        language, body = match.groups()
        if language == "python":
            found.append((match.start(), body, None))
            continue
        for line in body.replace("\\\n", " ").splitlines():
            for part in line.split("&&"):
                part = part.split(" # ")[0].split("#", 1)[0] if part.strip() else ""
                part = part.strip().rstrip("&;").strip()
                if "python -m experiments." not in part and "pip install" not in part:
                    continue
                reason = next((why for key, why in SKIP.items() if _matches(key, part)), None)
                found.append((match.start(), part, reason))
    return [(command, reason) for _, command, reason in found]


def smoke_options(command: str) -> tuple[str, ...]:
    words = shlex.split(command)
    module = words[words.index("-m") + 1]
    for key in (f"{module} {words[words.index('-m') + 2]}" if len(words) > 3 else "", module):
        if key in SMOKE_OPTIONS:
            return SMOKE_OPTIONS[key]
    raise KeyError(f"README command {command!r} has no smoke options in .ci/readme_commands.py")


def main(argv: list[str]) -> int:
    listed = commands((REPO / "README.md").read_text())
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
    }
    with tempfile.TemporaryDirectory(prefix="readme-") as tmp:
        shutil.copy(REPO / "envs" / "maps" / "grid10.txt", Path(tmp) / "my_map.txt")
        for command, reason in listed:
            if reason is not None:
                print(f"skip ({reason}): {command.splitlines()[0]}")
                continue
            if command.lstrip().startswith("python -m"):
                args = [*shlex.split(command), *smoke_options(command)]
                args[0] = sys.executable
                shown = "python " + " ".join(args[1:])
            else:  # a ```python block
                args = [sys.executable, "-c", command]
                shown = "python block: " + command.strip().splitlines()[0]
            if "--list" in argv:
                print(shown)
                continue
            start = time.perf_counter()
            proc = subprocess.run(args, cwd=tmp, env=env, capture_output=True, text=True)
            status = "ok" if proc.returncode == 0 else "FAILED"
            print(f"{status} ({time.perf_counter() - start:.0f} s): {shown}", flush=True)
            if proc.returncode != 0:
                print(proc.stdout[-3000:], proc.stderr[-3000:], sep="\n", file=sys.stderr)
                return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
