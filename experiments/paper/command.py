"""`python -m experiments.paper TABLE`: the runs a table needs, then the table.

It makes what `--out` lacks by calling the experiment CLIs (`experiments.paper.launch`:
finished runs are kept, interrupted ones resumed), then prints the table as markdown,
followed by the commit, the machine and this command (`experiments.paper.files`), and
writes the same text to `OUT/TABLE.md`. `--tables-only` trains nothing and writes no
file: it prints the table of what `--out` holds, as RESULTS.md's tables are made from
`results/`. `all` makes the paper's tables, each in `OUT/<table>/`; its generalisation
table evaluates the policies that the other tables trained.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

from experiments import cli
from experiments.paper import (
    e2_tables,
    files,
    fleet_tables,
    launch,
    more_targets,
    targets,
    versus,
)
from experiments.paper.targets import Options, Target

TARGETS: dict[str, Target] = {
    t.name: t
    for t in (
        targets.TABLE3,
        targets.TABLE4,
        targets.TABLE5,
        targets.E2,
        targets.GENERALISE,
        more_targets.E1_MAIN,
        targets.E1_RAYS,
        more_targets.E1_SEARCH,
        more_targets.GRID30_SEARCH,
        more_targets.GRID30_PATHS,
        more_targets.GRID_TASKS_TARGET,
        more_targets.E2_ABLATION,
        e2_tables.E2_LEVERS,
        e2_tables.E2_FAILURES,
        e2_tables.E2_SAFETY,
        e2_tables.E2_SAFETY_SCALE,
        versus.VERSUS,
        fleet_tables.FLEET_TABLE,
    )
}
PAPER = ("table3", "table4", "table5", "e2", "generalise")  # what `all` makes


def parser() -> cli.Parser:
    listing = "; ".join(f"{name}: {t.help}" for name, t in TARGETS.items())
    p = cli.Parser(
        prog="python -m experiments.paper",
        description=__doc__.split("\n\n")[0] + f" Tables: {listing}; all: {', '.join(PAPER)}.",
    )
    p.add_argument("table", choices=[*TARGETS, "all"], help="which table")
    p.add_argument("--seeds", type=int, help="seeds per run (default: the table's, 1 with --quick)")
    p.add_argument("--reward", choices=("shaped", "paper"), help="reward preset (default shaped)")
    p.add_argument("--quick", action="store_true", help="a smoke budget: one run per table")
    p.add_argument("--out", help="folder of the runs and tables (default runs/paper/<table>)")
    p.add_argument("--part", help="one part of a table with several (table5: grid10, e1; ...)")
    p.add_argument("--tables-only", action="store_true", help="train nothing, print the table")
    return p


def _options(target: Target, out: Path, args) -> Options:
    """The table's options: those given, else those its runs in `out` were made with."""
    record = files.read_record(out, target.name) or {}
    default_seeds = 1 if args.quick else target.seeds
    chosen = {
        "seeds": args.seeds if args.seeds is not None else record.get("seeds", default_seeds),
        "reward": args.reward or record.get("reward", "shaped"),
        "quick": args.quick or record.get("quick", False),
    }
    for name, value in chosen.items():
        if name in record and record[name] != value:
            raise ValueError(
                f"{out} holds {target.name} runs made with {name} = {record[name]}, not "
                f"{value}; leave the option out or choose another --out"
            )
    return Options(
        **chosen,
        flags=tuple(record.get("flags", "").split()),
        thresholds=record.get("return_thresholds", {}),
    )


def command_text(target: Target, opts: Options, part: str | None, out: str) -> str:
    words = ["python -m experiments.paper", target.name]
    if part:
        words += ["--part", part]
    if opts.seeds != (1 if opts.quick else target.seeds):
        words += ["--seeds", str(opts.seeds)]
    if opts.reward != "shaped":
        words += ["--reward", opts.reward]
    if opts.quick:
        words.append("--quick")
    return " ".join([*words, "--out", out])


def render(target: Target, out: Path, opts: Options, part: str | None, shown: str) -> str:
    """The table's text: its parts, then the commit, the machine and the command."""
    parts = [part] if part else list(target.parts)
    lines: list[str] = []
    for name in parts:
        if len(parts) > 1:
            lines += [f"**{name}**", ""]
        lines += [*target.parts[name].table(out, opts), ""]
    if opts.flags:
        lines.append(f"- added to every run: `{' '.join(opts.flags)}`")
    keys = targets.keys_of(
        targets.all_runs(target, out, dataclasses.replace(opts, quick=False), parts)
    )
    lines += files.provenance_lines(out, target.name, keys, command_text(target, opts, part, shown))
    return "\n".join(lines) + "\n"


def make(target: Target, out: Path, args, shown: str, sources=None) -> str:
    """Runs what `out` lacks for `target` (unless --tables-only); returns its text."""
    opts = dataclasses.replace(_options(target, out, args), sources=sources or {})
    if args.part is not None and args.part not in target.parts:
        names = ", ".join(p for p in target.parts if p) or "none"
        raise ValueError(f"{target.name} has no part {args.part!r} (its parts: {names})")
    parts = [args.part] if args.part else list(target.parts)
    if not args.tables_only:
        if files.read_record(out, target.name) is None:
            files.write_record(
                out, target.name, {k: getattr(opts, k) for k in ("seeds", "reward", "quick")}
            )
        launch.run_missing(out, targets.all_runs(target, out, opts, parts), opts.quick)
    text = render(target, out, opts, args.part, shown)
    if not args.tables_only:
        suffix = f"-{args.part}" if args.part else ""
        (out / f"{target.name}{suffix}.md").write_text(text)
    return text


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    if args.seeds is not None and args.seeds < 1:
        return cli.fail(f"--seeds must be at least 1, got {args.seeds}")
    if args.table == "all" and args.part:
        return cli.fail("--part names a part of one table, not of all")
    shown = args.out or f"runs/paper/{args.table}"
    out = Path(shown)
    try:
        if args.table != "all":
            print(make(TARGETS[args.table], out, args, shown), end="")
            return 0
        sources = {"e1": out / "table4", "e2": out / "e2", "grid": out / "table3"}
        for name in PAPER:
            text = make(
                TARGETS[name],
                out / name,
                args,
                f"{shown}/{name}",
                sources if name == "generalise" else None,
            )
            print(f"## {name}\n\n{text}")
        return 0
    except (ValueError, FileNotFoundError, launch.RunFailed) as err:
        return cli.fail(str(err))


if __name__ == "__main__":
    sys.exit(main())
