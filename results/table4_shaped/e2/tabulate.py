"""RESULTS.md's "Table 4, E2, under the shaped reward", from the files beside this script.

    python results/table4_shaped/e2/tabulate.py

Each column reads `<algo>_eval.json`, the eval.json of one algorithm of `python -m
experiments.e2 --algo all --seeds 6` (the paper's robot). A cell is the mean over the
6 seeds ± its 95 % Student-t half width, and, for the rates pooled over every episode,
the 95 % Wilson interval in brackets.
"""

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))
from experiments.stats import format_ci, mean_ci  # noqa: E402

HERE = Path(__file__).resolve().parent
ALGOS = {"nddqn": "NDDQN", "dqn": "DQN", "ppo": "PPO"}


def rate(section: dict, key: str = "success_rate", wilson: bool = True) -> str:
    mean, half, n = mean_ci(m[key] for m in section["per_seed"])
    text = format_ci(mean, half, n, decimals=3)
    if wilson and key == "success_rate":
        low, high = section["pooled"]["success_wilson95"]
        text += f" [{low:.3f}, {high:.3f}]"
    return text


def column(e: dict) -> list[str]:
    shares = e["collision_classes"]["shares"]
    kinds = ("static", "mover_seen", "mover_unseen")
    return [
        rate(e),
        rate(e, "per_leg_success"),
        rate(e["random_goals"]),
        rate(e["random_pairs"]),
        rate(e["random_pairs"], "spl"),
        rate(e["robustness"]["noise_0.05"]),
        rate(e["robustness"]["start_jitter"]),
        " / ".join(f"{100 * shares[k]:.0f} %" for k in kinds),
        f"{e['train_wall_s']:.0f} s",
    ]


ROWS = (
    "tour S → P1 … P6 → S, movers' starts random (100 per seed)",
    "tour, per leg",
    "random start, 7 random goals",
    "random start, one random goal",
    "its SPL",
    "tour, range noise σ = 0.05 m",
    "tour, start jitter ≤ 0.3 m, ≤ 0.5 rad",
    "tour collisions: static / mover seen / mover unseen",
    "training wall-clock, 6 seeds together",
)

if __name__ == "__main__":
    present = {a: n for a, n in ALGOS.items() if (HERE / f"{a}_eval.json").is_file()}
    columns = {a: column(json.loads((HERE / f"{a}_eval.json").read_text())) for a in present}
    print("| evaluation | " + " | ".join(present.values()) + " |")
    print("|---|" + "---|" * len(present))
    for i, name in enumerate(ROWS):
        print(f"| {name} | " + " | ".join(columns[a][i] for a in present) + " |")
