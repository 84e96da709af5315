"""`python -m experiments.figures RUNS [--out DIR]`: the notebooks' figures, headless.

Executes the notebooks in `notebooks/` (nbclient, a fresh Python kernel) on the runs
named by RUNS (a run directory, a parent of several runs or a glob; the forms the
notebooks' `RUNS` cell takes) and leaves their PNGs in `--out` (default: `figures/`
beside the runs). The notebooks only read outputs; nothing trains. This is how the
figures in RESULTS.md were made, e.g.

    python -m experiments.figures runs/final/e1_all --out results/figures/e1 \\
        --notebooks reward_curves,paths

Needs the `figures` extra (nbclient, nbformat, ipykernel; the `test` extra has them
too): `pip install -e ".[figures]"`. Without them it prints one `error:` line that says
so and exits with status 2.

Without `--notebooks`, the ablation notebook runs only when the runs hold more than one
configuration to compare (`experiments.outputs.group_runs`); a plain single run gets
the reward curves and the paths. The notebooks' kernel talks to this process over
local IPC sockets (not TCP), so it prints no warning about unencrypted TCP.

Runs are never pooled across env, algorithm, budget (`run.total_env_steps`), `--quick`
or env overrides: pointed at a parent such as `runs/grid` that holds several kinds of
run, the notebooks draw one curve, table row or path per homogeneous group, labelled
with what differs (e.g. "NDDQN · grid20 · 300k steps"; smoke runs marked "quick"; see
`experiments.outputs.group_runs`).

Exit status: 0 done; 1 a notebook cell failed (its error is printed); 2 bad arguments,
no run found, or the notebook packages missing.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import importlib.util
import os
import sys
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path

from experiments import cli, outputs

REPO = Path(__file__).resolve().parents[1]
NOTEBOOKS = REPO / "notebooks"
NAMES = ("reward_curves", "paths", "ablation")
# What executing a notebook needs (the `figures` extra of pyproject.toml).
NOTEBOOK_PACKAGES = ("nbclient", "nbformat", "ipykernel")
INSTALL_HINT = 'pip install -e ".[figures]"'


class MissingPackagesError(ImportError):
    """A package that executing the notebooks needs is not installed."""


def missing_packages() -> list[str]:
    """Those of NOTEBOOK_PACKAGES that cannot be imported (ipykernel is only looked up:
    it runs in the kernel process, not in this one)."""
    missing = []
    for name in NOTEBOOK_PACKAGES:
        try:
            if name == "ipykernel":
                if importlib.util.find_spec(name) is None:
                    missing.append(name)
            else:
                importlib.import_module(name)
        except (ImportError, ValueError):
            missing.append(name)
    return missing


def require_packages() -> None:
    """Raise MissingPackagesError (a one-line message with the install command) when a
    package of NOTEBOOK_PACKAGES is missing."""
    missing = missing_packages()
    if missing:
        raise MissingPackagesError(
            f"executing the notebooks needs {', '.join(NOTEBOOK_PACKAGES)}; missing "
            f"{', '.join(missing)}: install them with {INSTALL_HINT}"
        )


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
    cell fails, ValueError for an unknown notebook name and MissingPackagesError when
    nbclient, nbformat or ipykernel is not installed.
    """
    if name not in NAMES:
        raise ValueError(f"unknown notebook {name!r}; choose from {list(NAMES)}")
    require_packages()
    import nbclient
    import nbformat

    notebook = nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)
    path = os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))
    # The kernel runs in notebooks/, so relative paths (and globs) are made absolute.
    runs, fig_dir = os.path.abspath(runs), os.path.abspath(fig_dir)
    env = {outputs.ENV_VAR: runs, outputs.FIG_ENV_VAR: fig_dir, "PYTHONPATH": path}
    with _environ(**env), _kernel_manager() as km:
        client = nbclient.NotebookClient(
            notebook,
            timeout=timeout,
            kernel_name="python3",
            km=km,
            resources={"metadata": {"path": str(NOTEBOOKS)}},
        )
        client.execute()
    return notebook


@contextlib.contextmanager
def _kernel_manager() -> Iterator[object | None]:
    """A kernel manager on IPC sockets in a temporary directory (POSIX), shut down on
    exit; None elsewhere (nbclient's own, over TCP). Over TCP, ipykernel warns on every
    start that the traffic is not encrypted; local sockets need no encryption."""
    if os.name != "posix":
        yield None
        return
    from jupyter_client import KernelManager

    with tempfile.TemporaryDirectory(prefix="nddqn-kernel-") as sockets:
        km = KernelManager(kernel_name="python3", transport="ipc", ip=f"{sockets}/kernel")
        try:
            yield km
        finally:
            if km.has_kernel:
                km.shutdown_kernel(now=True)


def build_parser() -> argparse.ArgumentParser:
    parser = cli.Parser(prog="python -m experiments.figures", description=__doc__)
    parser.add_argument("runs", help="a run directory, a parent of runs, or a glob")
    parser.add_argument("--out", default=None, help="figure directory (default: beside the runs)")
    parser.add_argument(
        "--notebooks",
        default=None,
        help=f"comma-separated, from {','.join(NAMES)} (default: all of them, the ablation "
        "only for runs of more than one configuration)",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Exit codes: 0 done, 1 a notebook failed, 2 bad input or missing packages, 130 Ctrl-C."""
    try:
        return _main(argv)
    except KeyboardInterrupt:
        # Nothing trains here, so nothing is lost: the figures written so far stay.
        print("interrupted: stopped by SIGINT; run the same command again", file=sys.stderr)
        return 130


def _main(argv: Sequence[str] | None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    names = [n for n in (args.notebooks or ",".join(NAMES)).split(",") if n]
    unknown = sorted(set(names) - set(NAMES))
    if unknown:
        print(f"error: unknown notebook(s) {unknown}; choose from {list(NAMES)}", file=sys.stderr)
        return 2
    try:
        require_packages()
    except MissingPackagesError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    try:
        runs = outputs.select_runs(args.runs)
    except outputs.RunNotFoundError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    fig_dir = outputs.figure_dir(runs, args.out)
    if args.notebooks is None and len(outputs.group_runs(runs)) < 2:
        names.remove("ablation")
        print("ablation: skipped (one configuration, nothing to compare; --notebooks ablation)")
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
