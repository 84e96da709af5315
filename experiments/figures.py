"""`python -m experiments.figures RUNS [--out DIR]`: the notebooks' figures, headless.

Executes the notebooks in `notebooks/` (nbclient, a fresh Python kernel) on the runs
named by RUNS (a run directory, a parent of several runs or a glob; the forms the
notebooks' `RUNS` cell takes) and leaves their PNGs in `--out` (default: `figures/`
beside the runs). The notebooks only read outputs; nothing trains. This is how the
figures in RESULTS.md were made, e.g.

    python -m experiments.figures runs/final/e1_all --out results/figures/e1 \\
        --notebooks reward_curves,paths

Needs the test extra (nbclient, nbformat, ipykernel): `pip install -e ".[test]"`.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path

from experiments import outputs

REPO = Path(__file__).resolve().parents[1]
NOTEBOOKS = REPO / "notebooks"
NAMES = ("reward_curves", "paths", "ablation")


@contextlib.contextmanager
def _environ(**values: str) -> Iterator[None]:
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def execute(name: str, runs: str | os.PathLike, fig_dir: str | os.PathLike, timeout: int = 240):
    """Run notebook `name` on `runs`, saving its figures to `fig_dir`; returns the notebook.

    Raises nbclient's CellExecutionError (with the failing cell's traceback) when a
    cell fails, and ValueError for an unknown notebook name.
    """
    if name not in NAMES:
        raise ValueError(f"unknown notebook {name!r}; choose from {list(NAMES)}")
    import nbclient
    import nbformat

    notebook = nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)
    path = os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))
    # The kernel runs in notebooks/, so relative paths (and globs) are made absolute.
    runs, fig_dir = os.path.abspath(runs), os.path.abspath(fig_dir)
    with _environ(**{outputs.ENV_VAR: runs, outputs.FIG_ENV_VAR: fig_dir, "PYTHONPATH": path}):
        client = nbclient.NotebookClient(
            notebook,
            timeout=timeout,
            kernel_name="python3",
            resources={"metadata": {"path": str(NOTEBOOKS)}},
        )
        client.execute()
    return notebook


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.figures", description=__doc__)
    parser.add_argument("runs", help="a run directory, a parent of runs, or a glob")
    parser.add_argument("--out", default=None, help="figure directory (default: beside the runs)")
    parser.add_argument(
        "--notebooks", default=",".join(NAMES), help=f"comma-separated, from {','.join(NAMES)}"
    )
    args = parser.parse_args(argv)
    names = [n for n in args.notebooks.split(",") if n]
    unknown = sorted(set(names) - set(NAMES))
    if unknown:
        print(f"error: unknown notebook(s) {unknown}; choose from {list(NAMES)}", file=sys.stderr)
        return 2
    try:
        runs = outputs.select_runs(args.runs)
    except outputs.RunNotFoundError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    fig_dir = outputs.figure_dir(runs, args.out)
    import nbclient

    for name in names:
        try:
            execute(name, args.runs, fig_dir)
        except nbclient.exceptions.CellExecutionError as error:
            print(f"error: notebook {name} failed: {error.ename}: {error.evalue}", file=sys.stderr)
            return 1
        print(f"{name}: figures in {fig_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
