"""`python -m experiments.grid_paths`: a grid run's greedy path and the map's plan.

The greedy path is checked against the run's own evaluation (eval_paths.npz, written by
the evaluation pipeline, not by the tool), the plan against the layout header's
drivable length (computed by `envs/drivable_length.py` when the map was made), the
values against the exported numpy policy, and the discounting against a closed form.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from experiments import grid_paths
from experiments.export import policy_from_run
from tests.shared_runs import quick_grid_run


@pytest.fixture(scope="module")
def examined(tmp_path_factory):
    run = quick_grid_run(tmp_path_factory)
    out = tmp_path_factory.mktemp("grid-paths")
    assert grid_paths.main([str(run), "--out", str(out)]) == 0
    return run, json.loads((out / "grid_paths.json").read_text()), out


def test_the_greedy_path_is_the_evaluations_first_episode(examined):
    run, result, _ = examined
    poses = np.load(run / "eval_paths.npz")["poses"][0, :, 0]  # seed 0, episode 0
    replayed = np.array([row["pose"] for row in result["greedy"]])
    np.testing.assert_allclose(replayed, poses[: len(replayed)], atol=2e-3)
    summary = result["summary"]["greedy"]
    assert summary["steps"] == len(result["greedy"])
    assert summary["end"] in ("success", "collision", "timeout")


def test_the_values_are_the_exported_policys_and_the_action_their_argmax(examined):
    run, result, _ = examined
    policy = policy_from_run(run)
    for row in result["greedy"][:20]:
        q = policy.q_values(np.asarray(row["obs"], np.float32)[None])[0]
        np.testing.assert_allclose(row["values"], q, atol=2e-3)
        assert row["greedy"] == row["action"] == int(np.argmax(row["values"]))


def test_the_plan_reaches_the_target_at_the_drivable_length(examined):
    _, result, out = examined
    plan = result["summary"]["plan"]
    # grid10's header: 14 fewest steps, drivable 11.20 m = 14 full 0.8 m steps.
    assert (plan["steps"], plan["end"]) == (14, "success")
    assert plan["length_m"] == pytest.approx(result["summary"]["drivable_length_m"])
    agreement = result["summary"]["plan_agreement"]
    assert agreement["of"] == 14 and 0 <= agreement["agrees"] <= 14
    assert "| the map's plan | 14 | success | 11.2 m |" in (out / "grid_paths.md").read_text()


def test_discounting_against_the_closed_form():
    gamma = 0.95
    # A goal of +100 after 50 steps of nothing, and one band entry at t = 3.
    rewards = [0.0] * 50 + [100.0]
    rewards[3] = -1.0
    assert grid_paths.discounted(rewards, gamma) == pytest.approx(100 * gamma**50 - gamma**3)


def test_a_run_that_is_not_on_a_grid_map_is_refused(tmp_path):
    (tmp_path / "config.json").write_text(json.dumps({"env": "e1", "algo": "nddqn"}))
    assert grid_paths.main([str(tmp_path)]) == 2


def test_returns_to_go_against_a_hand_computed_episode():
    rows = [{"reward": r} for r in (1.0, -1.0, 10.0)]
    grid_paths.add_returns_to_go(rows, 0.5)
    # G2 = 10, G1 = -1 + 0.5 * 10 = 4, G0 = 1 + 0.5 * 4 = 3
    assert [r["return_to_go"] for r in rows] == [3.0, 4.0, 10.0]


def test_the_greedy_rows_return_to_go_ends_with_the_last_reward(examined):
    _, result, _ = examined
    last = result["greedy"][-1]
    assert last["return_to_go"] == pytest.approx(last["reward"], abs=1e-3)
