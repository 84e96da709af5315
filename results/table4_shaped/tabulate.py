"""RESULTS.md's Table 4 sections under the shaped reward, from the eval.json files here.

    python results/table4_shaped/tabulate.py e2          # the paper's robot
    python results/table4_shaped/tabulate.py e2_17rays   # E2's default robot, 17 rays
    python results/table4_shaped/tabulate.py --col "5 rays=e1/nddqn_eval.json" \
        --col "17 rays=e1_17rays/nddqn_eval.json"

A directory (relative to this script) gives one column per `<algo>_eval.json` in it,
the eval.json of one algorithm of `python -m experiments.e1|e2 --algo all --seeds 6`;
`--col LABEL=FILE` names each column's file instead. A cell is the mean over the seeds
± its 95 % Student-t half width, and, for the rates pooled over every episode, the 95 %
Wilson interval in brackets. Scenes without movers show "–" for the collision classes.
"""

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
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
    shares = (e.get("collision_classes") or {}).get("shares")
    kinds = ("static", "mover_seen", "mover_unseen")
    return [
        rate(e),
        rate(e, "per_leg_success"),
        rate(e["random_goals"]),
        rate(e["random_goals"], "per_leg_success"),
        rate(e["random_pairs"]),
        rate(e["random_pairs"], "spl"),
        rate(e["robustness"]["noise_0.05"]),
        rate(e["robustness"]["start_jitter"]),
        " / ".join(f"{100 * shares[k]:.0f} %" for k in kinds) if shares else "–",
        f"{e['train_wall_s']:.0f} s",
    ]


ROWS = (
    "tour S → P1 … P6 → S (100 per seed; E2: the movers' starts random)",
    "tour, per leg",
    "random start, 7 random goals",
    "the same, per leg",
    "random start, one random goal",
    "its SPL",
    "tour, range noise σ = 0.05 m",
    "tour, start jitter ≤ 0.3 m, ≤ 0.5 rad",
    "tour collisions: static / mover seen / mover unseen",
    "training wall-clock, 6 seeds together",
)


def columns_of(argv: list[str]) -> dict[str, Path]:
    """{label: eval.json} from a directory name or `--col LABEL=FILE` pairs."""
    if len(argv) == 1 and not argv[0].startswith("--"):
        where = HERE / argv[0]
        return {
            n: where / f"{a}_eval.json"
            for a, n in ALGOS.items()
            if (where / f"{a}_eval.json").is_file()
        }
    out = {}
    for flag, pair in zip(argv[::2], argv[1::2], strict=True):
        label, sep, path = pair.partition("=")
        if flag != "--col" or not sep:
            raise SystemExit(f"usage: {sys.argv[0]} DIR | --col LABEL=FILE ...")
        out[label] = HERE / path
    return out


def table(present: dict[str, Path]) -> list[str]:
    """The table's lines, one column per `{label: eval.json}` of `present`."""
    columns = {label: column(json.loads(path.read_text())) for label, path in present.items()}
    lines = ["| evaluation | " + " | ".join(present) + " |", "|---|" + "---|" * len(present)]
    for i, name in enumerate(ROWS):
        lines.append(f"| {name} | " + " | ".join(columns[label][i] for label in present) + " |")
    return lines


if __name__ == "__main__":
    print("\n".join(table(columns_of(sys.argv[1:] or ["e2"]))))
