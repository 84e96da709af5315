"""RESULTS.md's tables under `--reward paper` (eq. 19-20 exactly), from the runs here.

    python results/paper_reward/tabulate.py table3          # every gridN/ folder here
    python results/paper_reward/tabulate.py table4 e1      # or e2
    python results/paper_reward/tabulate.py table5 grid10_ablation [THRESHOLD]
    python results/paper_reward/tabulate.py table5 e1_ablation
    python results/paper_reward/tabulate.py merge e1_ablation STUDY_DIR [STUDY_DIR ...]

The tables are the shaped-reward ones' (`results/table3_shaped`, `table4_shaped`,
`table5_shaped`: the same columns, made by the same functions) on the files beside
this script: `gridN/<algo>_eval.json` and `_metrics.csv` of `python -m experiments.grid
--size N --algo all --seeds 6 --reward paper`; `e1/<algo>_eval.json` of `python -m
experiments.e1 --algo all --seeds 6 --rays 5 --stop-when none --updates-per-iteration 4
--reward paper`; `e2/<algo>_eval.json` of `python -m experiments.e2 --algo all --seeds 6
--rays 5 --reward paper`; `grid10_ablation/`, the study folder of `python -m
experiments.ablation --env grid10 --seeds 10 --reward paper`; `e1_ablation/`, the
configurations of `python -m experiments.ablation --env e1 --seeds 10 --total-steps
400000 --reward paper`, each run as its own study (`--configs C --out DIR`, one at a
time, so that a run cut short keeps its finished configurations) and gathered by `merge`.
A configuration trains and evaluates the same whichever others share its study (the
same seeds, its own agent), so the gathered folder is the one study's.
"""

import csv
import importlib.util
import json
import shutil
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))
from nddqn_jax.presets import PRESETS  # noqa: E402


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


def merge(name: str, *studies: str) -> list[str]:
    """Gathers one-configuration studies (`experiments.ablation --configs C --out DIR`)
    into `HERE / name`, in the form `table5` reads: the rows of their `ablation.csv` and
    `ablation_seeds.csv` (in the presets' order, a configuration's newest study winning),
    `<config>_eval.json` and `<config>_metrics.csv`, and an `ablation.json` naming every
    configuration. The studies must agree on everything but the configurations."""
    where = HERE / name
    where.mkdir(exist_ok=True)
    sources = [where] if (where / "ablation.json").is_file() else []
    sources += [Path(s) for s in studies]
    rows: dict[str, dict] = {}
    seed_rows: dict[str, list[dict]] = {}
    study: dict | None = None
    for src in sources:
        saved = json.loads((src / "ablation.json").read_text())
        cli = {k: v for k, v in saved["cli"].items() if k != "configs"}
        if study is None:
            study = saved
        elif cli != {k: v for k, v in study["cli"].items() if k != "configs"}:
            raise SystemExit(f"{src}: its study options differ from the others'")
        with (src / "ablation.csv").open() as f:
            for row in csv.DictReader(f):
                rows[row["config"]] = row
        with (src / "ablation_seeds.csv").open() as f:
            fresh = list(csv.DictReader(f))
        for config in {r["config"] for r in fresh}:
            seed_rows[config] = [r for r in fresh if r["config"] == config]
        for config in saved["cli"]["configs"]:
            if src != where:
                shutil.copy(src / config / "eval.json", where / f"{config}_eval.json")
                shutil.copy(src / config / "metrics.csv", where / f"{config}_metrics.csv")
            study["agents"][config] = saved["agents"][config]
    configs = [c for c in PRESETS if c in rows]
    study["cli"]["configs"] = configs
    study["agents"] = {c: study["agents"][c] for c in configs}
    (where / "ablation.json").write_text(json.dumps(study, indent=2))
    for file, lines in (
        ("ablation.csv", [rows[c] for c in configs]),
        ("ablation_seeds.csv", [r for c in configs for r in seed_rows[c]]),
    ):
        with (where / file).open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(lines[0]))
            writer.writeheader()
            writer.writerows(lines)
    return [f"{where}: {', '.join(configs)}"]


if __name__ == "__main__":
    what, *rest = sys.argv[1:] or ["table3"]
    tables = {"table3": table3, "table4": table4, "table5": table5, "merge": merge}
    if what not in tables:
        raise SystemExit(
            f"usage: {sys.argv[0]} table3 | table4 DIR | table5 DIR | merge DIR STUDY..."
        )
    print("\n".join(tables[what](*rest)))
