"""`python -m experiments.paper versus`: the paper's Tables 3 and 4 beside ours, each of
ours checked against a computation straight from the committed eval.json files."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from experiments.paper import versus

RESULTS = Path(__file__).resolve().parents[1] / "results"


def _wilson(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    centre = (k + z * z / 2) / (n + z * z)
    half = z * math.sqrt(k * (n - k) / n + z * z / 4) / (n + z * z)
    return centre - half, centre + half


def _row(rows, start: str, algo: str) -> list[str]:
    hits = [r for r in rows if r.startswith(f"| {start} | {algo} |")]
    assert len(hits) == 1, (start, algo, hits)
    return [c.strip() for c in hits[0].strip("|").split("|")]


def test_the_grid30_length_row_against_the_runs_own_numbers():
    rows = versus.table3_rows(RESULTS)
    e = json.loads((RESULTS / "table3_shaped/grid30/nddqn_eval.json").read_text())
    lengths = [m["path_length_m"] for m in e["per_seed"] if m["success_rate"] > 0.5]
    cells = _row(rows, "Table 3, 30×30: path length", "NDDQN")
    assert cells[2] == "40.05 m"
    mean = sum(lengths) / len(lengths)
    assert cells[3].startswith(f"{mean:.2f} m ({len(lengths)}/{len(e['per_seed'])} seeds reach)")
    assert cells[3].endswith(f"{mean / e['shortest_length_m']:.2f}× A*")
    dqn = _row(rows, "Table 3, 30×30: path length", "DQN")
    assert dqn[2] == f"42.32 m, {42.32 / 40.05:.2f}× NDDQN's"


def test_the_e2_default_pools_its_two_runs_with_the_wilson_interval():
    rows = versus.table4_rows(RESULTS)
    evals = [json.loads((RESULTS / k / "eval.json").read_text()) for k in versus.E2_DEFAULT]
    k = sum(e["pooled"]["successes"] for e in evals)
    n = sum(e["pooled"]["episodes"] for e in evals)
    low, high = _wilson(k, n)
    cells = _row(rows, "Table 4, E2: tour success", "NDDQN, E2's default (12.8M steps)")
    assert cells[3] == f"{100 * k / n:.1f} % [{100 * low:.1f}, {100 * high:.1f}] (4 seeds)"


def test_a_missing_run_shows_as_a_dash(tmp_path):
    rows = versus.table4_rows(tmp_path)
    assert all("| – |" in r for r in rows)


def test_table3s_drivable_spl_is_the_evaluations_own_where_it_has_one():
    """The fallback (success x drivable / max(length, drivable)) against the SPL the
    evaluation computed per episode, on runs that recorded it."""
    from experiments.paper.grid_tables import spl_drivable

    for name in ("grid10", "grid20"):
        e = json.loads((RESULTS / f"grid_tasks/{name}_eval.json").read_text())
        drivable = e["drivable_length_m"]
        for m in e["per_seed"]:
            own = m["spl_drivable"]
            bare = {k: v for k, v in m.items() if k != "spl_drivable"}
            assert spl_drivable(bare, drivable) == pytest.approx(own, abs=1e-6)
            assert spl_drivable(m, drivable) == own
