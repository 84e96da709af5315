"""RESULTS.md's "Table 3 under the shaped reward", from the files beside this script.

    python results/table3_shaped/tabulate.py

Each row reads `gridN/<algo>_eval.json` (the greedy evaluation the run wrote) and
`gridN/<algo>_metrics.csv` (its training log). Convergence is re-tabulated at this
version's grid threshold (`experiments.defaults.GRID_THRESHOLD`) with the training
loop's own `nddqn_jax.train.converged_at`, because some runs were made when the
threshold was 0.9. A seed "reaches" the target when its greedy policy does from the
map's start (its evaluation episodes are identical): S success, C crash, T time-out.
"""

import csv
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from experiments.defaults import GRID_THRESHOLD  # noqa: E402
from nddqn_jax.train import converged_at  # noqa: E402

HERE = Path(__file__).resolve().parent
NAMES = {"nddqn": "NDDQN", "dqn": "DQN", "ppo": "PPO"}


def history(path: Path) -> list[dict]:
    ints = ("chunk", "seed")
    return [
        {k: int(v) if k in ints else float(v) for k, v in row.items()}
        for row in csv.DictReader(path.open())
    ]


def row(size: int, algo: str, root: Path = HERE) -> str:
    """One table row from `root / gridN / <algo>_eval.json` and its `_metrics.csv`."""
    e = json.loads((root / f"grid{size}" / f"{algo}_eval.json").read_text())
    per = e["per_seed"]
    code = "".join(
        "S" if m["success_rate"] > 0.5 else "C" if m["collision_rate"] > 0.5 else "T" for m in per
    )
    low, high = e["pooled"]["success_wilson95"]
    ratios = [m["length_ratio"] for m in per if m["success_rate"] > 0.5]
    pairs = e["random_pairs"]
    pair_low, pair_high = pairs["pooled"]["success_wilson95"]
    noise = e["robustness"]["noise_0.05"]["per_seed"]
    hist = history(root / f"grid{size}" / f"{algo}_metrics.csv")
    steps = [c["env_steps"] for s in e["seeds"] if (c := converged_at(hist, s, GRID_THRESHOLD))]
    cells = [
        f"{size}×{size}",
        NAMES[algo],
        f"{code.count('S')}/{len(code)} ({code})",
        f"{np.mean([m['success_rate'] for m in per]):.2f} [{low:.2f}, {high:.2f}]",
        f"{np.mean([m.get('spl', 0.0) for m in per]):.3f}",
        f"{min(ratios):.2f}–{max(ratios):.2f}" if ratios else "–",
        f"{np.mean([m['success_rate'] for m in pairs['per_seed']]):.2f} "
        f"[{pair_low:.2f}, {pair_high:.2f}]",
        f"{np.mean([m['spl'] for m in pairs['per_seed']]):.2f}",
        f"{np.mean([m['success_rate'] for m in noise]):.2f}",
        f"{len(steps)}/{len(code)}" + (f", {np.mean(steps) / 1000:.0f}k" if steps else ""),
        f"{e['train_env_steps'] // 1000}k",
    ]
    return "| " + " | ".join(cells) + " |"


def table(root: Path = HERE, sizes=(10, 20, 30)) -> list[str]:
    """The table's lines for the maps of `sizes` whose runs are in `root`."""
    head = (
        "| map | algorithm | reach | success [95 % Wilson] | SPL | length ÷ A* (reaching seeds) "
        "| random pairs success [95 %] | pairs SPL | σ = 0.05 m success "
        f"| converged (≥ {GRID_THRESHOLD} held), mean steps | env steps per seed |"
    )
    return [head, "|" + "---|" * 11] + [row(n, a, root) for n in sizes for a in NAMES]


if __name__ == "__main__":
    print("\n".join(table()))
