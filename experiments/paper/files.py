"""Where a table's runs are kept in an `--out` folder, and what is known of how they ran.

A run is named by a key such as `grid10/nddqn`. Its files are found in either of two
layouts, so that the same code reads the command's own runs and the data committed in
`results/`:

- a run directory, `OUT/grid10/nddqn/eval.json`, as the experiment CLIs write it;
- a flat file, `OUT/grid10/nddqn_eval.json`, as `results/` keeps a run's few files.

`OUT/paper.json` records, per table, the options the runs were made with (`seeds`,
`reward`, `quick`, and for some tables `flags` added to every run and `return_thresholds`
that a study is tabulated at), and, for data made before this command existed, the
commit and machine that made it. A run the command starts writes `made.json` into its
run directory: the commit, the machine and the command line. The table's last lines
(`provenance_lines`) come from these records only, so that a table regenerated from
committed data is the same text every time.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
from collections.abc import Iterable
from pathlib import Path
from typing import Any

RECORD = "paper.json"
MADE = "made.json"
REPO = Path(__file__).resolve().parents[2]


def find(out: Path, key: str, name: str) -> Path | None:
    """The file `name` (e.g. "eval.json") of run `key` in `out`, in either layout."""
    for path in (out / key / name, out / f"{key}_{name}"):
        if path.is_file():
            return path
    return None


def read_json(out: Path, key: str, name: str = "eval.json") -> dict[str, Any] | None:
    path = find(out, key, name)
    return None if path is None else json.loads(path.read_text())


def read_record(out: Path, target: str) -> dict[str, Any] | None:
    """This table's entry of `out/paper.json`, or None."""
    path = out / RECORD
    if not path.is_file():
        return None
    return json.loads(path.read_text()).get(target)


def write_record(out: Path, target: str, entry: dict[str, Any]) -> None:
    path = out / RECORD
    record = json.loads(path.read_text()) if path.is_file() else {}
    record[target] = entry
    out.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record, indent=2, ensure_ascii=False) + "\n")


def commit() -> str:
    """The short commit of the code, with a mark when the work tree has changes."""
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=REPO,
            capture_output=True,
            text=True,
        ).stdout.strip()
    except OSError:
        return "unknown"
    return f"{head} with uncommitted changes" if dirty else head or "unknown"


def machine() -> str:
    """The CPU model, its core count and the operating system."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} cores, {platform.system()}"


def write_made(run_dir: Path, command: list[str]) -> None:
    """Records in `run_dir` what made it (see the module docstring)."""
    made = {"commit": commit(), "machine": machine(), "command": " ".join(command)}
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / MADE).write_text(json.dumps(made, indent=2) + "\n")


def _distinct(values: Iterable[str]) -> str:
    seen = list(dict.fromkeys(v for v in values if v))
    return ", ".join(seen) if seen else "not recorded"


def provenance_lines(out: Path, target: str, keys: Iterable[str], command: str) -> list[str]:
    """The commit, the machine and the command under a table."""
    record = read_record(out, target) or {}
    made = [m for k in keys if (m := read_json(out, k, MADE)) is not None]
    commits = record.get("commit") or _distinct(m["commit"] for m in made)
    machines = record.get("machine") or _distinct(m["machine"] for m in made)
    return [f"- commit: {commits}", f"- machine: {machines}", f"- command: `{command}`"]
