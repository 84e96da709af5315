"""RESULTS.md's "E1: the fastest configuration to the stop rule", from the files here.

    python results/e1_fastest/tabulate.py

Each configuration ran as `python -m experiments.e1 --seed k FLAGS` for k = 0, 1, 2, one
command at a time on the 2-core box (the chain is `run` below, as in the
script). For each run, `<config>_s<k>_eval.json` is its eval.json, `<config>_s<k>_config.json`
its config.json and `<config>_s<k>_time.txt` the command's end-to-end seconds. A row: the
configuration, its replayed samples per env step (updates per iteration x batch / envs),
how many runs the stop rule stopped before the 400k cap, the mean env steps and training
seconds at the end, the end-to-end seconds (mean with its 95 % Student-t half width over
the runs), and the final evaluation pooled over the runs' episodes: random 7-goal
episodes, the tour from jittered starts, and the tour under range noise sigma = 0.05 m.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from experiments.search_table import common_cells, pooled_success, read_runs  # noqa: E402

HERE = Path(__file__).resolve().parent
# name -> the flags it adds to `python -m experiments.e1 --seed k` today. `base` is E1's
# learner before this search (16 envs, 4 updates per iteration, batch 64, learning rate
# 5e-4), run then without flags; `u2` is E1's default since.
CONFIGS = {
    "base": "--updates-per-iteration 4",
    "u2": "--updates-per-iteration 2",
    "u2b128": "--updates-per-iteration 2 --batch-size 128",
    "lr1e3": "--learning-rate 1e-3",
    "u2lr1e3": "--updates-per-iteration 2 --learning-rate 1e-3",
    "u1b256": "--updates-per-iteration 1 --batch-size 256",
    "n32b128": "--num-envs 32 --batch-size 128 --eval-every 3",
    "n64b256": "--num-envs 64 --batch-size 256 --eval-every 1",
    "u1": "--updates-per-iteration 1",
    "u2e3": "--updates-per-iteration 2 --eval-every 3",
    "n32u4": "--num-envs 32 --updates-per-iteration 4 --eval-every 3",
}


def row(name: str, flags: str) -> str | None:
    runs = read_runs(HERE, name)
    if not runs.evals:
        return None
    evals = runs.evals
    cells = [
        f"`{name}` {flags}",
        *common_cells(runs),
        pooled_success(e["random_goals"] for e in evals),
        pooled_success(e["robustness"]["start_jitter"] for e in evals),
        pooled_success(e["robustness"]["noise_0.05"] for e in evals),
    ]
    return "| " + " | ".join(cells) + " |"


if __name__ == "__main__":
    print(
        "| configuration | samples / env step | stopped | env steps | training s "
        "| end to end s | random goals | tour, start jitter | tour, σ = 0.05 m |"
    )
    print("|" + "---|" * 9)
    for name, flags in CONFIGS.items():
        line = row(name, flags)
        if line is not None:
            print(line)
