"""`python -m experiments.bench <name>`: the benchmark suite (JSON + a table per run).

Each sub-command lives in its own module here with `add_arguments(parser)` and
`run(args) -> dict`; `timing.py` holds the shared measuring and reporting helpers.
"""

SUBCOMMANDS = {
    "sumtree": "experiments.bench.sumtree",
    "env": "experiments.bench.env",
    "train": "experiments.bench.train",
    "soak": "experiments.bench.soak",
    "scale": "experiments.bench.scale",
    "gpu": "experiments.bench.gpu",
    "learner": "experiments.bench.learner",
    "eval": "experiments.bench.evaluation",
    "sweep": "experiments.bench.sweep",
}
