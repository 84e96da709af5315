"""`python -m experiments.paper`: RESULTS.md's tables are its output, its intervals are
the textbook ones, and its command line fails in one line.

The page test reads every `- command: `python -m experiments.paper ...`` line of
RESULTS.md, regenerates that table from the committed `results/` data (`--tables-only`)
and requires the output, table and provenance lines, to stand in the page verbatim; a
second test requires every table of the page but the overview to be such an output.
A slow test makes the paper's tables (`all --quick`) end to end.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from scipy import stats as scipy_stats

from experiments.paper import command, files, launch
from experiments.stats import mean_ci, wilson_interval

REPO = Path(__file__).resolve().parents[1]
COMMAND = re.compile(r"^- command: `python -m experiments\.paper ([^`]*)`$", re.M)


def regenerate(argv: list[str], capsys) -> str:
    assert command.main([*argv, "--tables-only"]) == 0
    return capsys.readouterr().out


def mismatches(page: str, capsys) -> list[str]:
    """The commands of `page` whose regenerated output the page does not hold verbatim."""
    return [
        argv
        for argv in COMMAND.findall(page)
        if regenerate(argv.split(), capsys).rstrip("\n") not in page
    ]


@pytest.fixture
def page(monkeypatch) -> str:
    monkeypatch.chdir(REPO)  # the commands name their --out relative to the repository
    return (REPO / "RESULTS.md").read_text()


def test_every_results_table_is_the_commands_output(page, capsys):
    assert len(COMMAND.findall(page)) >= 25
    assert mismatches(page, capsys) == []


def test_an_edited_number_fails_the_page_check(page, capsys):
    table = "| 10×10 | NDDQN | 6/6 (SSSSSS) | 1.00 [0.99, 1.00] | 0.979 |"
    assert page.count(table) == 1
    edited = page.replace(table, table.replace("0.979", "0.978"))
    assert mismatches(edited, capsys) == ["table3 --out results/table3_shaped"]


def _generated_spans(page: str, capsys) -> list[tuple[int, int]]:
    spans = []
    for argv in COMMAND.findall(page):
        text = regenerate(argv.split(), capsys).rstrip("\n")
        start = page.index(text)
        spans.append((start, start + len(text)))
    return spans


def test_no_hand_typed_table_is_left(page, capsys):
    spans = _generated_spans(page, capsys)
    overview = page.index("| paper | ours | status |")
    offset, loose = 0, []
    for line in page.split("\n"):
        inside = any(a <= offset < b for a, b in spans)
        if (
            line.startswith("|")
            and not inside
            and not overview <= offset < page.index("\n\n", overview)
        ):
            loose.append(line)
        offset += len(line) + 1
    assert loose == []


@pytest.mark.slow
def test_all_quick_makes_every_paper_table(tmp_path, capsys):
    # Every table of the paper, one smoke run each, from the CLIs to the markdown.
    assert command.main(["all", "--quick", "--out", str(tmp_path)]) == 0
    printed = capsys.readouterr().out
    for name in command.PAPER:
        text = (tmp_path / name / f"{name}.md").read_text()
        shown = f"python -m experiments.paper {name} --quick --out {tmp_path / name}"
        assert f"- command: `{shown}`" in text and text in printed


def test_intervals_are_the_textbook_ones():
    values = [0.2, 0.5, 0.4, 0.9, 0.7, 0.6]
    mean, half, n = mean_ci(values)
    low, high = scipy_stats.t.interval(0.95, n - 1, loc=mean, scale=scipy_stats.sem(values))
    assert (mean - half, mean + half) == pytest.approx((low, high), rel=1e-12)
    # Wilson score interval, 5 of 10 and 0 of 300, from the formula by hand.
    assert wilson_interval(5, 10) == pytest.approx((0.236593, 0.763407), abs=1e-6)
    z = scipy_stats.norm.ppf(0.975)
    assert wilson_interval(0, 300) == pytest.approx((0.0, z * z / (300 + z * z)), abs=1e-12)


def test_a_page_cell_is_the_t_interval_of_its_data(page):
    e = json.loads((REPO / "results/table4_shaped/e1/nddqn_eval.json").read_text())
    steps = [c["env_steps"] for c in e["converged_at"]]
    mean = sum(steps) / len(steps)
    low, _ = scipy_stats.t.interval(0.95, len(steps) - 1, loc=mean, scale=scipy_stats.sem(steps))
    cell = f"{mean:,.0f} ± {mean - low:,.0f} (6/6)".replace(",", " ")
    assert cell == "164 000 ± 2 655 (6/6)"
    assert f"| env steps to convergence (training success ≥ 0.6 held) | {cell} |" in page


def test_a_started_run_is_resumed_and_a_finished_one_kept(tmp_path):
    run = launch.Run("grid10/nddqn", "experiments.grid", ("--size", "10"))
    fresh = launch.command_of(tmp_path, run, quick=True)
    assert fresh[1:3] == ["-m", "experiments.grid"] and "--quick" in fresh
    (tmp_path / "grid10" / "nddqn").mkdir(parents=True)
    (tmp_path / "grid10" / "nddqn" / "config.json").write_text("{}")
    assert launch.command_of(tmp_path, run, quick=True)[3:5] == ["--resume", "--out"]
    (tmp_path / "grid10" / "nddqn_eval.json").write_text("{}")  # the flat layout of results/
    assert launch.run_missing(tmp_path, [run], quick=True) == 0


def test_quick_table_trains_then_reuses(tmp_path, capsys):
    out = tmp_path / "t3"
    assert command.main(["table3", "--quick", "--out", str(out)]) == 0
    first = capsys.readouterr().out
    assert "| 10×10 | NDDQN | " in first and "[1/1] grid10/nddqn" in first
    assert f"- command: `python -m experiments.paper table3 --quick --out {out}`" in first
    assert files.read_json(out, "grid10/nddqn", "made.json")["machine"] == files.machine()
    assert command.main(["table3", "--quick", "--out", str(out)]) == 0
    again = capsys.readouterr().out
    assert "[1/1]" not in again and (out / "table3.md").read_text() in again


@pytest.mark.parametrize(
    "argv, words",
    [
        (["table9"], "invalid choice: 'table9'"),
        (["table3", "--seeds", "0"], "--seeds must be at least 1, got 0"),
        (["table5", "--part", "grid20"], "table5 has no part 'grid20'"),
        (["table3", "--reward", "paper", "--out", "results/table3_shaped"], "reward = shaped"),
    ],
)
def test_bad_input_is_one_line(argv, words, capsys, monkeypatch):
    monkeypatch.chdir(REPO)
    try:
        code = command.main([*argv, "--tables-only"])
    except SystemExit as stop:
        code = stop.code
    err = capsys.readouterr().err
    assert code == 2 and words in err and err.count("\n") == 1 and err.startswith("error: ")


def test_help_lists_every_table(capsys):
    with pytest.raises(SystemExit):
        command.main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert all(name in text for name in command.TARGETS)
