"""RESULTS.md's E2 ablation under the shaped reward, from the files beside this script.

    python results/e2_ablation_shaped/tabulate.py

Each row reads `<name>_eval.json`, the eval.json of one `python -m experiments.e2`
run (NDDQN, 400 000 env steps per seed, its robot options in ROWS, written as today's
`experiments.e2` takes them: it senses with 17 front rays unless told `--rays 5`; every
row was run with its sensors given explicitly). Tour success is
the mean over seeds with a 95 % Student-t interval over seeds, then the pooled rate
with its 95 % Wilson interval over every tour; per-leg success is pooled over tours.
Rows whose file is missing are printed as "not run".
"""

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from experiments.stats import format_ci, mean_ci  # noqa: E402

HERE = Path(__file__).resolve().parent
# name, scene (its movers), frames, control interval (s), sensors, the command's options
ROWS = (
    ("paper", "e2: 2 bouncing at 0.4 m/s", 1, 1.0, "5 front (paper)", "--rays 5"),
    ("frames2", "e2", 2, 1.0, "5 front", "--rays 5 --range-frames 2"),
    ("frames4", "e2", 4, 1.0, "5 front", "--rays 5 --range-frames 4"),
    ("dt05", "e2", 1, 0.5, "5 front", "--rays 5 --action-duration 0.5"),
    ("dt025", "e2", 1, 0.25, "5 front", "--rays 5 --action-duration 0.25"),
    ("rays9", "e2", 1, 1.0, "9 front", "--rays 9"),
    ("17rays", "e2", 1, 1.0, "17 front (E2's default now)", ""),
    ("rays33", "e2", 1, 1.0, "33 front", "--rays 33"),
    ("17rays_f2", "e2", 2, 1.0, "17 front", "--range-frames 2"),
    ("fan360", "e2", 1, 1.0, "16 over 360°", "--rays 16 --fan 360"),
    ("combo", "e2", 4, 0.5, "17 front", "--range-frames 4 --action-duration 0.5"),
    # The paper's five actions and a stop (a 4-seed probe at 798b6bf).
    ("stop", "e2", 1, 1.0, "5 front, + stop action", "--rays 5 --action-set paper-stop"),
    # Trained among 6 bouncing capsules, evaluated with E2's two.
    ("crowd6", "e2, trained among 6", 1, 1.0, "5 front", "--rays 5 --train-movers 6"),
    # The movers: standing still, slower, patrolling fixed segments.
    ("static", "e2-static: standing still", 1, 1.0, "5 front", "--rays 5 --env e2-static"),
    ("speed01", "e2 at 0.1 m/s", 1, 1.0, "5 front", "--rays 5 --mover-speed 0.1"),
    ("speed02", "e2 at 0.2 m/s", 1, 1.0, "5 front", "--rays 5 --mover-speed 0.2"),
    ("patrol", "e2-patrol: 3 m segments at 0.2 m/s", 1, 1.0, "5 front", "--rays 5 --env e2-patrol"),
)


def row(name, scene, frames, interval, sensors, options) -> str:
    path = HERE / f"{name}_eval.json"
    if not path.is_file():
        return f"| {scene} | {frames} | {interval:g} | {sensors} | not run | | | | | `{options}` |"
    e = json.loads(path.read_text())
    tours = [m["success_rate"] for m in e["per_seed"]]
    mean, half, n = mean_ci(tours)
    pooled = e["pooled"]
    low, high = pooled["success_wilson95"]
    legs = pooled["legs_reached"] / pooled["legs_attempted"]
    goals = e["random_goals"]["pooled"]
    shares = e["collision_classes"]["shares"]
    kinds = ("static", "mover_seen", "mover_unseen")
    classes = " / ".join(f"{100 * shares[k]:.0f} %" for k in kinds)
    cells = [
        scene,
        str(frames),
        f"{interval:g}",
        sensors,
        f"{format_ci(mean, half, n, decimals=2)} (n={n})",
        f"{pooled['successes'] / pooled['episodes']:.3f} [{low:.3f}, {high:.3f}]",
        f"{legs:.3f}",
        f"{goals['successes'] / goals['episodes']:.3f}",
        classes,
        f"`{options}`" if options else "(defaults)",
    ]
    return "| " + " | ".join(cells) + " |"


if __name__ == "__main__":
    print(
        "| movers | frames | interval s | sensors | tour success, mean over seeds [95 %] "
        "| pooled tours [95 % Wilson] | per leg | 7 random goals "
        "| collisions static / mover seen / unseen | `python -m experiments.e2 --seeds 4` plus |"
    )
    print("|" + "---|" * 10)
    for spec in ROWS:
        print(row(*spec))
