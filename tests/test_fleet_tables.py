"""`python -m experiments.paper fleet`: its cells are the committed runs' counts, its
intervals the textbook Wilson ones, and RESULTS.md holds its output."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from scipy import stats as scipy_stats

from experiments.paper import command, fleet_tables

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "results" / "fleet"


def _pooled(folder: str, prefix: str) -> dict:
    evaluation = json.loads((OUT / folder / "eval.json").read_text())
    (pooled,) = [v["pooled"] for k, v in evaluation["policies"].items() if k.startswith(prefix)]
    return pooled


def test_a_rows_tours_are_the_wilson_interval_of_its_counts():
    success = _pooled("k8", "shared ")["success"]
    k, n = success["count"], success["n"]
    assert (k, n) == (105, 400)
    # Wilson's score interval from its closed form, z from scipy.
    z = scipy_stats.norm.ppf(0.975)
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    cell = f"{p:.2f} [{centre - half:.2f}, {centre + half:.2f}]"
    assert cell == "0.26 [0.22, 0.31]" == fleet_tables.tours(success)
    assert (success["low"], success["high"]) == pytest.approx((centre - half, centre + half))
    row = fleet_tables.fleet_row(OUT, "k8", fleet_tables.FLEET)
    assert row.startswith(f"| 8 | fleet-trained | 3M, 186 s | {cell} | 0.00 | 0.54 | 0.20 | 0.98 |")


def test_the_baseline_row_stands_for_both_four_robot_runs():
    # k4_12m evaluated E1's policy on the same fleet episodes as k4: one row for both.
    assert _pooled("k4", "baseline ") == _pooled("k4_12m", "baseline ")


def test_a_shielded_row_names_its_cap_and_its_overridden_share():
    evaluation = json.loads((OUT / "k4_e2learner_shield08" / "eval.json").read_text())
    (record,) = [v for k, v in evaluation["policies"].items() if k.startswith("shielded ")]
    share = record["pooled"]["override_share"]
    assert share["share"] == pytest.approx(share["overridden"] / share["steps"])
    row = fleet_tables.fleet_row(OUT, "k4_e2learner_shield08", fleet_tables.SHIELDED)
    percent = f"{100 * share['overridden'] / share['steps']:.1f} %"
    assert f"(speeds capped at 0.8 m/s; {percent} of steps overridden) | — |" in row
    assert row.split(" | ")[3] == fleet_tables.tours(record["pooled"]["success"])


def test_the_target_regenerates_the_page(monkeypatch, capsys):
    monkeypatch.chdir(REPO)
    assert command.main(["fleet", "--out", "results/fleet", "--tables-only"]) == 0
    text = capsys.readouterr().out
    assert text.endswith("- command: `python -m experiments.paper fleet --out results/fleet`\n")
    assert "- commit: bbd068c" in text and len(text.splitlines()) == 2 + 8 + 4
    assert text.rstrip("\n") in (REPO / "RESULTS.md").read_text()
