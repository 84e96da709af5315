"""Dispatch `python -m experiments.bench <sub-command> [options]`."""

from __future__ import annotations

import importlib
import sys

from experiments import cli
from experiments.bench import SUBCOMMANDS


def main(argv: list[str] | None = None) -> int:
    from nddqn_jax.runtime import enable_compilation_cache

    parser = cli.Parser(prog="python -m experiments.bench", description=__doc__)
    sub = parser.add_subparsers(
        dest="name", required=True, metavar="{" + ",".join(SUBCOMMANDS) + "}"
    )
    modules = {}
    for name, module_name in SUBCOMMANDS.items():
        module = importlib.import_module(module_name)
        modules[name] = module
        p = sub.add_parser(name, help=(module.__doc__ or "").strip().splitlines()[0])
        p.add_argument("--json", default=None, help="also write the results to this JSON file")
        module.add_arguments(p)
    args = parser.parse_args(argv)
    enable_compilation_cache()
    result = modules[args.name].run(args)
    from experiments.bench.timing import machine, write_json

    print(f"machine: {machine()}")
    write_json(args.json, args.name, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
