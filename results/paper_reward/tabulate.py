"""RESULTS.md's tables under `--reward paper` (eq. 19-20 exactly), from the runs here.

    python results/paper_reward/tabulate.py table3          # every gridN/ folder here
    python results/paper_reward/tabulate.py table4 e1      # or e2
    python results/paper_reward/tabulate.py table5 grid10_ablation [THRESHOLD]

The tables are the shaped-reward ones' (`results/table3_shaped`, `table4_shaped`,
`table5_shaped`: the same columns, made by the same functions) on the files beside
this script: `gridN/<algo>_eval.json` and `_metrics.csv` of `python -m experiments.grid
--size N --algo all --seeds 6 --reward paper`; `e1/<algo>_eval.json` of `python -m
experiments.e1 --algo all --seeds 6 --rays 5 --stop-when none --updates-per-iteration 4
--reward paper`; `e2/<algo>_eval.json` of `python -m experiments.e2 --algo all --seeds 6
--rays 5 --reward paper`; `grid10_ablation/`, the study folder of `python -m
experiments.ablation --env grid10 --seeds 10 --reward paper`.
"""

import importlib.util
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _tabulator(name: str):
    path = HERE.parent / name / "tabulate.py"
    spec = importlib.util.spec_from_file_location(f"{name}_tabulate", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def table3() -> list[str]:
    """The rows of every `gridN/<algo>_eval.json` here."""
    t3 = _tabulator("table3_shaped")
    head = t3.table(HERE, sizes=())
    rows = [
        t3.row(n, algo, HERE)
        for n in (10, 20, 30)
        for algo in t3.NAMES
        if (HERE / f"grid{n}" / f"{algo}_eval.json").is_file()
    ]
    return head + rows


def table4(name: str) -> list[str]:
    t4 = _tabulator("table4_shaped")
    where = HERE / name
    present = {n: where / f"{a}_eval.json" for a, n in t4.ALGOS.items()}
    return t4.table({n: p for n, p in present.items() if p.is_file()})


def table5(name: str, threshold: str | None = None) -> list[str]:
    """The study's table; with `threshold`, the steps to that moving mean return."""
    t5 = _tabulator("table5_shaped")
    return t5.table(name, HERE, None if threshold is None else float(threshold))


if __name__ == "__main__":
    what, *rest = sys.argv[1:] or ["table3"]
    tables = {"table3": table3, "table4": table4, "table5": table5}
    if what not in tables:
        raise SystemExit(f"usage: {sys.argv[0]} table3 | table4 DIR | table5 DIR")
    print("\n".join(tables[what](*rest)))
