"""`experiments.paper.e2_tables`: E2's levers, failures and safety-layer tables.

Their cells are checked against the committed data read here by hand: a pooled row's
counts are the sums of its two run folders, and its intervals scipy's Wilson interval of
them; the failures' step tables, read back, give the tool's own summary lines; and each
table regenerates from `results/e2` (test_paper.py checks that RESULTS.md holds it).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from scipy import stats as scipy_stats

from experiments.failures import summarise
from experiments.paper import command, e2_tables, files

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "results" / "e2"
DEFAULT = ("levers/default_12m8_upi2", "levers/default_12m8_upi2_seed3")  # today's default
SHIELDED = ("levers/default_12m8_lrend", "levers/default_12m8_lrend_seed2")  # e2-safety's runs


def _load(key: str, name: str = "eval.json") -> dict:
    return json.loads((OUT / key / name).read_text())


def _wilson_cell(k: int, n: int) -> str:
    ci = scipy_stats.binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    return f"{k / n:.3f} [{ci.low:.3f}, {ci.high:.3f}]"


def _levers_row(key: str) -> list[str]:
    spec = next(s for s in e2_tables.LEVERS if key in s[2])
    return [c.strip("* ") for c in e2_tables.levers_row(OUT, *spec).strip("|").split(" | ")]


def test_the_default_pools_its_two_folders():
    a, b = (_load(k) for k in DEFAULT)
    cells = _levers_row(DEFAULT[0])
    wins = a["pooled"]["successes"] + b["pooled"]["successes"]
    tours = a["pooled"]["episodes"] + b["pooled"]["episodes"]
    legs = a["pooled"]["legs_reached"] + b["pooled"]["legs_reached"]
    tried = a["pooled"]["legs_attempted"] + b["pooled"]["legs_attempted"]
    goals = [e["random_goals"]["pooled"] for e in (a, b)]
    classes = [sum(e["collision_classes"][k] for e in (a, b)) for k in e2_tables.COLLISION_KINDS]
    assert (wins, tours) == (331, 400)  # the 4 seeds' 100 tours each
    assert cells[2:8] == [
        "4",
        _wilson_cell(wins, tours),
        _wilson_cell(legs, tried),
        _wilson_cell(sum(g["successes"] for g in goals), sum(g["episodes"] for g in goals)),
        f"{sum(g['legs_reached'] for g in goals) / sum(g['legs_attempted'] for g in goals):.3f}",
        " / ".join(map(str, classes)),
    ]
    together = "seeds 0–2 together; tests beside it for its first 10 min"
    assert cells[8] == (
        f"{a['train_wall_s']:,.0f} s ({together}); ".replace(",", " ")
        + f"{b['train_wall_s']:,.0f} s (seed 3 alone)".replace(",", " ")
    )


def test_a_one_folder_row_is_its_eval_json():
    e = _load("levers/scale_3m2")
    cells = _levers_row("levers/scale_3m2")
    low, high = e["pooled"]["success_wilson95"]  # the evaluation's own interval
    assert cells[3] == f"{e['pooled']['successes'] / 400:.3f} [{low:.3f}, {high:.3f}]"
    assert cells[2] == "4" and cells[8] == "1 172 s (4 seeds together)"


def test_rows_of_other_tables_runs():
    robot = _levers_row("../table4_shaped/e2/nddqn")
    e = json.loads((REPO / "results/table4_shaped/e2/nddqn_eval.json").read_text())
    assert robot[2:4] == ["6", _wilson_cell(e["pooled"]["successes"], 600)]
    planner = _levers_row("../oracle_e2_h3")
    assert planner[2:4] == ["—", _wilson_cell(98, 100)]
    assert planner[5:] == ["—", "—", "1 / 1 / 0", "—"]


def test_a_safety_row_pools_both_runs():
    lines = e2_tables.safety_table(OUT, None)
    rows = [_load(k, "shield.json")["main"] for k in SHIELDED]
    tracked = [e2_tables.shield_row(r, (True, 0.4)) for r in rows]
    k, n = sum(r["successes"] for r in tracked), sum(r["episodes"] for r in tracked)
    assert (k, n) == (251, 300)
    row = next(line for line in lines if line.startswith("| **tracking, speeds capped at 0.4"))
    assert f"**{_wilson_cell(k, n)}**" in row
    # 2 seeds of one run, 1 of the other: the share of overridden steps weighted so.
    share = (2 * tracked[0]["override_share"] + tracked[1]["override_share"]) / 3
    assert row.endswith(f"| {100 * share:.1f} % |")
    assert lines[0].startswith("| `default_12m8_lrend`, 3 seeds |")


@pytest.mark.parametrize(
    "runs, name",
    [
        (("levers/a_b", "levers/a_b_seed3"), "a_b"),
        (("levers/a_seed0", "levers/a_seed1", "levers/a_seed12"), "a"),
        (("levers/a_seed0", "levers/b_seed1"), "a_seed0"),  # two arms: the first folder
        (("levers/a_seedx",), "a_seedx"),
    ],
)
def test_an_arm_is_named_by_its_folders_without_their_seed(runs, name):
    assert e2_tables.arm_name(runs) == name


def test_a_setting_not_evaluated_is_an_error():
    rows = _load(SHIELDED[0], "shield.json")["main"]
    with pytest.raises(ValueError, match="0 rows"):
        e2_tables.shield_row(rows, (True, 0.2))


@pytest.mark.parametrize("md, run", e2_tables.FAILURE_COLUMNS.values())
def test_the_failures_step_tables_give_their_summary_lines(md, run):
    from experiments.export import action_spec, run_robot

    robot = run_robot(files.read_json(OUT, run, "config.json"))
    actions = {a["name"]: a for a in action_spec(robot)}
    lines, failures = e2_tables.read_failures(OUT / md, actions)
    recomputed = summarise(failures)
    assert recomputed["failures"] == len(failures) == 20
    # Every share the file states but the one that compares two rounded distances.
    shared = set(lines) & set(recomputed) - {"mover_nearest_at_crash"}
    assert len(shared) == 7
    assert {k: recomputed[k] for k in shared} == {k: lines[k] for k in shared}
    shares = e2_tables.failure_shares(OUT, md, run)
    assert shares["mover_nearest_at_crash"] == lines["mover_nearest_at_crash"]
    assert shares["turned_toward_mover_last_3"] == recomputed["turned_toward_mover_last_3"]


@pytest.mark.parametrize("table", ["e2-levers", "e2-failures", "e2-safety", "e2-safety-scale"])
def test_each_table_regenerates_from_results(table, capsys, monkeypatch):
    monkeypatch.chdir(REPO)
    assert command.main([table, "--out", "results/e2", "--tables-only"]) == 0
    text = capsys.readouterr().out
    record = files.read_record(Path("results/e2"), table)
    assert f"- commit: {record['commit']}\n" in text
    assert text.endswith(f"- command: `python -m experiments.paper {table} --out results/e2`\n")
