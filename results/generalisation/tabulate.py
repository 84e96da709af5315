"""RESULTS.md's "Generalisation" tables, from the files beside this script.

    python results/generalisation/tabulate.py

`<trained>_<algo>_eval.json` is the eval.json of `python -m experiments.generalise`
(trained on `scene-random`) or of `python -m experiments.generalise --policy-from RUN`
(the E1- and E2-trained runs of `experiments.e1` / `experiments.e2`), each with the
sections `e1_tour`, `e2_tour` and `held_out`. A cell is the mean over seeds of the
per-seed success rate with its 95 % Student-t interval over seeds (clipped to [0, 1]);
the held-out column adds the pooled SPL. Missing files print as "not run".
"""

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from experiments.stats import rate_mean_ci  # noqa: E402

HERE = Path(__file__).resolve().parent
ALGOS = {"nddqn": "NDDQN", "dqn": "DQN", "ppo": "PPO"}
TRAINED = {
    "e1": "E1 (fixed boxes)",
    "e2": "E2 (E1 + 2 movers)",
    "e2-train6": "E2 among 6 movers (`--train-movers 6`)",
    "scene-random": "scene-random, 5 rays (the paper's robot)",
    "scene-random-17rays": "scene-random, 17 rays (today's default)",
}
# Grid rows: trained on the committed map (`experiments.grid`) or on its random pool.
GRID_TRAINED = {"grid{n}": "grid{n} (the committed map)", "grid{n}-random": "grid{n}-random pool"}
GRID_SECTIONS = ("fixed_map", "held_out")
# Probes run for NDDQN only: their other algorithms are not rows.
NDDQN_ONLY = {"e2-train6"}
SECTIONS = ("e1_tour", "e2_tour", "held_out")


def cell(section: dict) -> str:
    rates = [m["success_rate"] for m in section["per_seed"]]
    mean, low, high, _ = rate_mean_ci(rates)
    return f"{mean:.2f} [{low:.2f}, {high:.2f}]"


def row(trained: str, name: str, algo: str, sections) -> str:
    path = HERE / f"{trained}_{algo}_eval.json"
    if not path.is_file():
        return f"| {name} | {ALGOS[algo]} | not run |" + " |" * (len(sections) + 1)
    e = json.loads(path.read_text())
    seeds = len(e["seeds"])
    held = e["held_out"]
    spl = np.mean([m["spl"] for m in held["per_seed"]])
    cells = [name, ALGOS[algo], str(seeds), *(cell(e[s]) for s in sections)]
    cells.append(f"{spl:.3f}")
    return "| " + " | ".join(cells) + " |"


if __name__ == "__main__":
    print(
        "| trained on | algorithm | seeds | E1 tour | E2 tour | held-out layouts, random pairs "
        "| held-out SPL |"
    )
    print("|" + "---|" * 7)
    for trained, name in TRAINED.items():
        for algo in ("nddqn",) if trained in NDDQN_ONLY else ALGOS:
            print(row(trained, name, algo, SECTIONS))
    print()
    print("| trained on | algorithm | seeds | the committed map | held-out pool, random pairs "
          "| held-out SPL |")  # fmt: skip
    print("|" + "---|" * 6)
    for n in (10, 20, 30):
        for trained, name in GRID_TRAINED.items():
            for algo in ALGOS:
                print(row(trained.format(n=n), name.format(n=n), algo, GRID_SECTIONS))
