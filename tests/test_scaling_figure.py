"""`experiments.scaling_figure`: an arm's curve and final point against the committed
runs' greedy.csv and eval.json read here by hand (the csv module, scipy's Wilson
interval), the option's checks, and the PNG written."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from scipy import stats as scipy_stats

from experiments import scaling_figure

REPO = Path(__file__).resolve().parents[1]
LEVERS = REPO / "results" / "e2" / "levers"
TWO = [LEVERS / "default_12m8", LEVERS / "default_12m8_seed2"]  # seeds 0-1 and seed 2


def _greedy_rows(path: Path) -> list[dict[str, str]]:
    with open(path / "greedy.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_an_arm_pools_its_runs_seeds():
    arm = scaling_figure.load_arm("default", TWO)
    evals = [json.loads((p / "eval.json").read_text()) for p in TWO]
    reached = sum(e["pooled"]["legs_reached"] for e in evals)
    attempted = sum(e["pooled"]["legs_attempted"] for e in evals)
    assert (arm.legs_reached, arm.legs_attempted, arm.seeds) == (reached, attempted, 3)
    ci = scipy_stats.binomtest(reached, attempted).proportion_ci(method="wilson")
    assert arm.interval == pytest.approx((ci.low, ci.high), abs=1e-9)
    assert arm.final_steps == 12_800_000
    assert arm.final_wall == pytest.approx(np.mean([e["train_wall_s"] for e in evals]))
    # The curve: one row per seed, in the runs' order, each seed's evaluations by chunk.
    per_seed = []
    for path in TWO:
        rows = _greedy_rows(path)
        for seed in sorted({int(r["seed"]) for r in rows}):
            mine = sorted(
                (r for r in rows if int(r["seed"]) == seed), key=lambda r: int(r["chunk"])
            )
            per_seed.append([float(r["per_leg_success"]) for r in mine])
    assert arm.curve_per_leg.shape == (3, max(map(len, per_seed)))
    for k, values in enumerate(per_seed):
        np.testing.assert_allclose(arm.curve_per_leg[k, : len(values)], values)
    first = _greedy_rows(TWO[0])[0]
    assert arm.curve_steps[0] == float(first["env_steps"])


def test_an_arm_without_a_greedy_curve_is_its_final_point():
    arm = scaling_figure.load_arm("3.2M", [LEVERS / "scale_3m2"])
    assert arm.curve_per_leg is None and arm.seeds == 4 and arm.final_steps == 3_200_000


def test_arms_are_checked(tmp_path):
    for bad in ("no-equals", "=runs/x", "label="):
        with pytest.raises(ValueError, match="--arm takes"):
            scaling_figure.parse_arm(bad)
    assert scaling_figure.parse_arm("a b=x,y") == ("a b", [Path("x"), Path("y")])
    with pytest.raises(ValueError, match="different budgets"):
        scaling_figure.load_arm("mixed", [LEVERS / "scale_3m2", LEVERS / "default_12m8"])


def test_the_figure_is_written(tmp_path, capsys):
    out = tmp_path / "scaling.png"
    argv = ["--arm", f"default={TWO[0]},{TWO[1]}", "--arm", f"3.2M={LEVERS / 'scale_3m2'}"]
    assert scaling_figure.main([*argv, "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = capsys.readouterr().out
    assert "| default | 3 | 12,800,000 |" in table and "| 3.2M | 4 | 3,200,000 |" in table
