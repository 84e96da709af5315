"""The host-side counting of experiments.encounters and experiments.failures on
hand-made arrays."""

from __future__ import annotations

import numpy as np
import pytest

from experiments.encounters import count_encounters, parse_mix
from experiments.failures import first_end, summarise


def test_encounters_count_entries_not_steps_inside():
    # One env, two movers, 6 steps. Mover 0 comes in at step 1 and stays (one
    # encounter), leaves at 3, comes back at 4 (a second); mover 1 is inside at step 5
    # only, right after an episode ended at step 4: a fresh placement, not counted.
    dist = np.asarray([[3.0, 3.0], [1.0, 3.0], [1.2, 3.0], [2.0, 3.0], [1.0, 3.0], [1.0, 1.0]])
    done = np.asarray([0, 0, 0, 0, 1, 0], np.float32)
    encounters, episodes = count_encounters(dist[:, None, :], done[:, None], radius=1.5)
    assert (encounters, episodes) == (2, 1)


def test_parse_mix():
    assert parse_mix("6,4") == (6, 4, None) and parse_mix("own,0") == (None, 0, None)
    assert parse_mix("6,0,0.5") == (6, 0, 0.5)
    for bad in ("6", "6,0,0.5,1", "6,x"):
        with pytest.raises(ValueError, match="--mix"):
            parse_mix(bad)


def test_first_end_finds_each_episodes_first_end():
    done = np.asarray([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 0, 0]])  # [T, N]
    collision = np.asarray([[0, 0, 0], [1, 0, 0], [0, 0, 0], [0, 0, 0]])
    end, crashed = first_end(done, collision)
    np.testing.assert_array_equal(end, [1, 2, -1])
    np.testing.assert_array_equal(crashed, [True, False, False])


def _step(action, planner, escapes, in_fan=True, mover_m=0.3, beam_m=1.0, turn=0, bearing=0.0):
    mover = {"surface_m": mover_m, "bearing_deg": bearing, "in_fan": in_fan}
    return {"nearest_beam_m": beam_m, "nearest_beam_deg": 0.0, "mover": mover, "q": [0.0],
            "action": action, "turn": turn, "planner": planner, "escapes": escapes}  # fmt: skip


def test_summarise_shares():
    a = {"steps": [_step(0, 0, [0, 1]), _step(0, 1, [1]), _step(0, 3, [3])]}  # straight on
    b = {"steps": [_step(1, 1, []), _step(2, 2, [], turn=-1, bearing=-20.0),
                   _step(2, 2, [], in_fan=False, mover_m=2.0)]}  # fmt: skip
    out = summarise([a, b])
    assert out["failures"] == 2
    assert out["turned_in_last_3"] == 0.5  # b turned
    assert out["escape_at_last_step"] == 0.5  # a still had one
    assert out["took_unsafe_with_escape_last_3"] == 0.5
    assert out["planner_differs_last_3"] == 0.5
    assert out["mover_nearest_at_crash"] == 0.5  # b's mover was farther than its beam
    assert out["mover_in_fan_last_3"] == 1.0
    assert out["turned_toward_mover_last_3"] == 0.5  # b turned right to a mover on its right
