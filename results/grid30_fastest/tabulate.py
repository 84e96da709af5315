"""RESULTS.md's "grid30: the fastest configuration to a stop rule", from the files here.

    python results/grid30_fastest/tabulate.py

Each configuration ran as `python -m experiments.grid --size 30 --seed k FLAGS RULE` for
k = 0, 1, 2, one command at a time on the 2-core AMD EPYC box. RULE is one
of two (`RULES`): a greedy evaluation every `--eval-every` chunks of 32 episodes from the
map's start and 32 from random starts (the training task), stopping once, twice in a
row, (A) the first reach the target and at least 90 % of the second do, or (B) the
same with the first under range noise sigma = 0.05 m (`--eval-noise 0.05`), at least
90 % of each. The 1.2M-step budget is the cap. For each run,
`<config>_s<k>_eval.json` is its eval.json, `<config>_s<k>_config.json` its config.json,
`<config>_s<k>_greedy.csv` its greedy evaluations and `<config>_s<k>_time.txt` the
command's end-to-end seconds. A row: the configuration, its replayed samples per env step
(updates per iteration x batch / envs), how many runs the rule stopped before the cap, the
mean env steps and training seconds at the end, the end-to-end seconds (mean with its
95 % Student-t half width over the runs), and the final evaluation: the seeds whose
greedy policy reaches the target from the map's start, the mean SPL, and the pooled
success under range noise sigma = 0.05 m and on random start/goal pairs.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from experiments.search_table import common_cells, pooled_success, read_runs  # noqa: E402

HERE = Path(__file__).resolve().parent
RULES = {
    "A": "--eval-batch 32 --stop-when success=1.0,goals_success=0.9,consecutive=2",
    "B": "--eval-batch 32 --eval-noise 0.05 "
    "--stop-when success=0.9,goals_success=0.9,consecutive=2",
}
# name -> the flags it adds to `python -m experiments.grid --size 30 --seed k RULE`; the
# names ending in `_n05` ran under rule B, the others under rule A.
# `base` is the grid experiment's learner (16 envs, 4 updates per iteration, batch 64,
# learning rate 5e-4). --eval-every is scaled with --num-envs so that the rule looks
# about as often in env steps (every 20 000 at 16 envs, 24 000 at 32).
CONFIGS = {
    "base": "--eval-every 5",
    "u2": "--eval-every 5 --updates-per-iteration 2",
    "n32u4": "--eval-every 3 --num-envs 32",
    "lr1e3": "--eval-every 5 --learning-rate 1e-3",
    "u1": "--eval-every 5 --updates-per-iteration 1",
    "u2b128": "--eval-every 5 --updates-per-iteration 2 --batch-size 128",
    "base_n05": "--eval-every 5",
    "u2_n05": "--eval-every 5 --updates-per-iteration 2",
    "n32u4_n05": "--eval-every 3 --num-envs 32",
    "u1_n05": "--eval-every 5 --updates-per-iteration 1",
}


def rule_of(name: str) -> str:
    return "B" if name.endswith("_n05") else "A"


def row(name: str, flags: str) -> str | None:
    runs = read_runs(HERE, name)
    if not runs.evals:
        return None
    evals = runs.evals
    reach = sum(e["per_seed"][0]["success_rate"] == 1.0 for e in evals)
    spl = sum(e["per_seed"][0]["spl"] for e in evals) / len(evals)
    cells = [
        rule_of(name),
        f"`{name}` {flags}",
        *common_cells(runs),
        f"{reach}/{len(evals)}",
        f"{spl:.2f}",
        pooled_success(e["robustness"]["noise_0.05"] for e in evals),
        pooled_success(e["random_pairs"] for e in evals),
    ]
    return "| " + " | ".join(cells) + " |"


if __name__ == "__main__":
    for rule, text in RULES.items():
        print(f"- rule {rule}: `{text}`")
    print()
    print(
        "| rule | configuration | samples / env step | stopped | env steps | training s "
        "| end to end s | reach | SPL | σ = 0.05 m success | random pairs success |"
    )
    print("|" + "---|" * 11)
    for name, flags in CONFIGS.items():
        line = row(name, flags)
        if line is not None:
            print(line)
