"""experiments.stats against hand-computed confidence intervals and threshold crossings."""

from __future__ import annotations

import math

import pytest

from experiments import stats


def test_t_quantiles_match_the_table():
    # Two-sided 95 % Student-t quantiles from a printed table.
    for dof, expected in ((1, 12.7062), (4, 2.7764), (9, 2.2622), (30, 2.0423)):
        assert stats.t_quantile(0.95, dof) == pytest.approx(expected, abs=1e-4)
    with pytest.raises(ValueError, match="degrees of freedom"):
        stats.t_quantile(0.95, 0)
    with pytest.raises(ValueError, match="confidence"):
        stats.t_quantile(1.0, 3)


def test_mean_ci_hand_computed():
    # mean 3, sample std sqrt(2.5) = 1.5811, sem 0.7071, t_{0.975,4} = 2.7764.
    mean, half, n = stats.mean_ci([1, 2, 3, 4, 5])
    assert (mean, n) == (3.0, 5)
    assert half == pytest.approx(2.7764 * 1.5811 / math.sqrt(5), abs=1e-4)
    assert half == pytest.approx(1.9632, abs=1e-4)
    # Two values: std sqrt(2), sem 1, so the half width is t_{0.975,1} = 12.7062.
    mean, half, n = stats.mean_ci([1.0, 3.0])
    assert (mean, n) == (2.0, 2)
    assert half == pytest.approx(12.7062, abs=1e-4)
    # 90 % interval of the same five values: t_{0.95,4} = 2.1318.
    assert stats.mean_ci([1, 2, 3, 4, 5], 0.90)[1] == pytest.approx(2.1318 * 0.70711, abs=1e-4)


def test_mean_ci_degenerate_cases():
    mean, half, n = stats.mean_ci([7.5])
    assert (mean, n) == (7.5, 1) and math.isnan(half)
    mean, half, n = stats.mean_ci([])
    assert n == 0 and math.isnan(mean) and math.isnan(half)
    # Non-finite values are left out and not counted.
    assert stats.mean_ci([1.0, float("nan"), 3.0, float("inf")])[::2] == (2.0, 2)
    assert stats.mean_ci([4.0, 4.0, 4.0]) == (4.0, 0.0, 3)


def test_format_ci():
    assert stats.format_ci(3.0, 1.9632, 5) == "3.0 ± 2.0"
    assert stats.format_ci(12.34, 1.43, 5) == "12.3 ± 1.4"
    assert stats.format_ci(0.95, 0.0512, 10) == "0.950 ± 0.051"
    assert stats.format_ci(0.95, 0.0512, 10, decimals=2) == "0.95 ± 0.05"
    assert stats.format_ci(3.0, math.nan, 1) == "3.0 (n=1, no CI)"
    assert stats.format_ci(math.nan, math.nan, 0) == "n/a"
    assert stats.format_values([1, 2, 3, 4, 5]) == "3.0 ± 2.0"
    assert stats.format_values([1.0, float("nan"), 3.0]) == "2 ± 13 [2 of 3 finite]"


def _rows(seed, pairs, steps_per_chunk=100):
    return [
        {"seed": seed, "chunk": i + 1, "env_steps": (i + 1) * steps_per_chunk,
         "episodes": episodes, "mean_return": ret}
        for i, (episodes, ret) in enumerate(pairs)
    ]  # fmt: skip


def test_moving_mean_return_is_episode_weighted():
    rows = _rows(0, [(2, 10.0), (0, math.nan), (1, 40.0), (3, 0.0)])
    # window 2: 10; (2*10)/2 = 10; (1*40)/1 = 40; (40 + 0)/(1 + 3) = 10.
    assert stats.moving_mean_return(rows, 2) == [10.0, 10.0, 40.0, 10.0]
    assert stats.moving_mean_return(_rows(0, [(0, math.nan), (4, 2.0)]), 3)[1] == 2.0
    assert math.isnan(stats.moving_mean_return(_rows(0, [(0, math.nan)]), 3)[0])
    with pytest.raises(ValueError, match="window"):
        stats.moving_mean_return(rows, 0)


def test_steps_to_threshold_with_seeds_not_reaching():
    history = (
        _rows(0, [(2, 10.0), (0, math.nan), (1, 40.0), (3, 0.0)])
        + _rows(1, [(1, 5.0), (1, 5.0), (1, 5.0), (1, 5.0)])
        + _rows(2, [(1, 35.0), (1, 35.0), (1, 0.0), (1, 0.0)])
    )
    # Seed 0 crosses 30 at chunk 3 (window 2); seed 1 never does; seed 2 at chunk 1
    # even though it falls back later (reaching, not staying).
    steps = [stats.steps_to_threshold(history, s, 30.0, window=2) for s in (0, 1, 2)]
    assert steps == [300, None, 100]
    summary = stats.summarize_steps(steps)
    assert (summary.num_reached, summary.num_not_reached, summary.num_seeds) == (2, 1, 3)
    assert summary.mean == 200.0
    # std of [300, 100] = 141.42, sem 100, t_{0.975,1} = 12.7062.
    assert summary.half_width == pytest.approx(1270.62, abs=0.01)
    assert summary.text() == "200 ± 1271 (2/3 reached, 1 not reached)"
    assert stats.summarize_steps([None, None]).text() == "not reached (0/2)"
    assert stats.summarize_steps([500, None]).text() == (
        "500 (n=1, no CI) (1/2 reached, 1 not reached)"
    )


def test_final_return_uses_the_last_tenth_of_chunks():
    pairs = [(1, 0.0)] * 18 + [(1, 10.0), (3, 30.0)]
    history = _rows(0, pairs) + _rows(1, [(2, 1.0), (2, 3.0)])
    # 20 chunks: the last 2, episode-weighted (10 + 90) / 4 = 25.
    assert stats.final_return(history, 0) == 25.0
    # 2 chunks: 10 % rounds up to the last chunk.
    assert stats.final_return(history, 1) == 3.0
    assert math.isnan(stats.final_return(_rows(3, [(1, 1.0), (0, math.nan)]), 3))
    with pytest.raises(ValueError, match="no metrics rows"):
        stats.final_return(history, 9)


def _wilson_closed_form(k, n, z):
    # The textbook formula, written out independently of experiments.stats.
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = (z / (1 + z * z / n)) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return centre - half, centre + half


def test_wilson_interval_hand_computed_and_closed_form():
    # 7 of 10, z = 1.959964: centre 0.644612, half 0.247821.
    low, high = stats.wilson_interval(7, 10)
    assert (low, high) == (pytest.approx(0.396778, abs=1e-6), pytest.approx(0.892209, abs=1e-6))
    for k, n, confidence, z in (
        (3, 8, 0.95, 1.959964),
        (45, 50, 0.9, 1.644854),
        (1, 1, 0.99, 2.575829),
    ):
        expected = _wilson_closed_form(k, n, z)
        got = stats.wilson_interval(k, n, confidence)
        assert got == (pytest.approx(max(0.0, expected[0]), abs=1e-6),
                       pytest.approx(min(1.0, expected[1]), abs=1e-6))  # fmt: skip
    # No successes / all successes: a real interval that touches 0 / 1, never leaves [0, 1].
    assert stats.wilson_interval(0, 10) == (0.0, pytest.approx(0.277533, abs=1e-6))
    assert stats.wilson_interval(10, 10) == (pytest.approx(0.722467, abs=1e-6), 1.0)
    assert all(math.isnan(v) for v in stats.wilson_interval(0, 0))
    with pytest.raises(ValueError, match="successes"):
        stats.wilson_interval(11, 10)
    with pytest.raises(ValueError, match="n must be"):
        stats.wilson_interval(0, -1)
    with pytest.raises(ValueError, match="confidence"):
        stats.wilson_interval(1, 2, 1.0)


def test_bands_of_rates_never_leave_the_unit_interval():
    import numpy as np

    from experiments import curves

    # Three seeds' success rates: two saturated, one not (mean ± std reaches 1.26).
    rates = np.array([[0.0, 0.9, 1.0, 1.0], [0.0, 0.0, 1.0, 1.0], [0.0, 0.1, 0.2, 0.3]])
    for confidence in (0.5, 0.95, 0.99):
        for column in rates.T:
            mean, low, high, n = stats.rate_mean_ci(column, confidence)
            assert n == 3 and 0.0 <= low <= mean <= high <= 1.0
            centre, half, _ = stats.mean_ci(column, confidence)  # the t interval, clipped
            assert (low, high) == (max(0.0, centre - half), min(1.0, centre + half))
    mean, half, _ = stats.mean_ci(rates[:, 1])
    assert half > mean and stats.rate_mean_ci(rates[:, 1])[1] == 0.0

    class Axes:  # records what plot_band draws
        def plot(self, x, y, **kw):
            class Line:
                def get_color(self):
                    return "k"

            return (Line(),)

        def fill_between(self, x, lo, hi, **kw):
            self.band = (np.asarray(lo), np.asarray(hi))

    for kind in ("std", "minmax"):
        ax = Axes()
        curves.plot_band(ax, np.arange(4), rates, "NDDQN", kind=kind, bounds=(0.0, 1.0))
        lo, hi = ax.band
        assert np.all((lo >= 0.0) & (hi <= 1.0) & (lo <= hi))
    ax = Axes()
    curves.plot_band(ax, np.arange(4), rates, "NDDQN")  # a return: not clipped
    assert ax.band[1].max() > 1.0
    lows, highs = stats.clip_interval(np.array([-0.2, 0.5, np.nan]), np.array([0.3, 1.4, np.nan]))
    np.testing.assert_array_equal(lows, [0.0, 0.5, np.nan])
    np.testing.assert_array_equal(highs, [0.3, 1.0, np.nan])
    assert stats.clip_interval(-1.0, 2.0) == (0.0, 1.0)
