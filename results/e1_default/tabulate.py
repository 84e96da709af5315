"""RESULTS.md's "E1 main job" and "E1's stop rule" tables, from the files beside this script.

    python results/e1_default/tabulate.py main_job             # the main job on today's defaults
    python results/e1_default/tabulate.py main_job_slower_cpu  # the same commands on a slower CPU
    python results/e1_default/tabulate.py jitter_rule          # 4 updates, jittered-tour rule
    python results/e1_default/tabulate.py fixed_start_rule     # 4 updates, the first rule tried

In each folder, `seed<k>_eval.json` is the eval.json of `python -m experiments.e1 --seed
k` (one seed per run, as a user runs the main job; k = 0..5) and `seed<k>_time.txt` the
end-to-end seconds of that command. `main_job`: E1's defaults (2 gradient updates per
iteration, the evaluation loops stopping at their last episode's end) at e030396 on a
2-core AMD EPYC box; `main_job_slower_cpu`: the same commands at 9d3cac7 on a 2-core
Intel Xeon box; `jitter_rule`: 4 updates per iteration, the stop rule's tours from
jittered starts; `fixed_start_rule`: the same with the rule's tours from the fixed
start (`--no-eval-jitter --stop-when success=1,goals_per_leg=0.98,consecutive=2`). Per
evaluation: the mean over the six runs' success rates with its 95 % Student-t half
width, then the rate pooled over every episode with its 95 % Wilson interval; then where
each run stopped and what it cost.
"""

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from experiments.stats import format_ci, mean_ci, wilson_interval  # noqa: E402

HERE = Path(__file__).resolve().parent
SECTIONS = (
    ("the tour S → P1 … P6 → S (100 identical per seed)", lambda e: e),
    ("random start, 7 random goals (200 per seed)", lambda e: e["random_goals"]),
    ("random start, one random goal (200 per seed)", lambda e: e["random_pairs"]),
    ("tour, range noise σ = 0.05 m", lambda e: e["robustness"]["noise_0.05"]),
    ("tour, range noise σ = 0.08 m", lambda e: e["robustness"]["noise_0.08"]),
    ("tour, start jitter ≤ 0.3 m, ≤ 0.5 rad", lambda e: e["robustness"]["start_jitter"]),
)


def runs(folder: Path) -> list[dict]:
    out = []
    for path in sorted(folder.glob("seed*_eval.json")):
        e = json.loads(path.read_text())
        time_file = path.with_name(path.name.replace("_eval.json", "_time.txt"))
        e["_time_s"] = float(time_file.read_text()) if time_file.is_file() else float("nan")
        out.append(e)
    return out


if __name__ == "__main__":
    evals = runs(HERE / (sys.argv[1] if len(sys.argv) > 1 else "main_job"))
    print(f"| evaluation ({len(evals)} runs) | success, mean over runs | pooled [95 % Wilson] "
          "| per leg, pooled |")  # fmt: skip
    print("|---|---|---|---|")
    for name, pick in SECTIONS:
        parts = [pick(e) for e in evals]
        mean, half, n = mean_ci(m["success_rate"] for p in parts for m in p["per_seed"])
        wins = sum(p["pooled"]["successes"] for p in parts)
        total = sum(p["pooled"]["episodes"] for p in parts)
        low, high = wilson_interval(wins, total)
        legs = sum(p["pooled"]["legs_reached"] for p in parts)
        tried = sum(p["pooled"]["legs_attempted"] for p in parts)
        print(f"| {name} | {format_ci(mean, half, n, decimals=3)} | {wins / total:.3f} "
              f"[{low:.3f}, {high:.3f}] | {legs / tried:.3f} |")  # fmt: skip
    print()
    print("| seed | stopped by | at env steps | training s | end to end s |")
    print("|---|---|---|---|---|")
    for e in evals:
        at = e["stopped_at"]
        print(f"| {e['seeds'][0]} | {e['stopped_by']} | {at['env_steps']} | {at['wall_s']:.1f} "
              f"| {e['_time_s']:.0f} |")  # fmt: skip
