"""Statistics over seeds: mean ± 95 % confidence intervals and steps to a threshold.

Host-side numpy only; experiments call these on per-seed numbers after training.

*Confidence interval*: for n finite values with mean m and sample standard deviation
s (ddof = 1), the two-sided interval is m ± t_{(1+c)/2, n-1} · s / √n (Student t,
n - 1 degrees of freedom, c the confidence, 0.95 by default). With one value there
is no interval (the half width is NaN and the text says "n=1, no CI"); with none the
mean is NaN too. Non-finite values (e.g. a path metric of a seed that never succeeded)
are left out and `n` counts only the finite ones, so the count is always reported.

*Steps to a threshold*: per seed, the env steps of the first chunk at which the
moving mean episode return (episode-weighted mean of `mean_return` over the last
`window` chunks of `metrics.csv`) is at or above the threshold. A seed that never
gets there is "not reached": it is counted, never replaced by the budget, and the
mean ± CI is over the seeds that did reach it.

*Rates* (a success rate, in [0, 1]) get intervals that stay in [0, 1]. For k successes
in n episodes, the Wilson score interval (`wilson_interval`):

    centre = (p + z²/2n) / (1 + z²/n),  half = z √(p(1-p)/n + z²/4n²) / (1 + z²/n),

p = k / n and z the standard normal quantile at (1 + c)/2; unlike p ± z √(p(1-p)/n)
it never leaves [0, 1] and is not empty at p = 0 or 1. For the mean of per-seed rates
(a band over seeds) the Student-t or mean ± std interval is clipped to [0, 1]
(`clip_interval`, `rate_mean_ci`): a rate's mean cannot lie outside the range of the
rates, so the clipped part of a band is no information lost.
"""

from __future__ import annotations

import dataclasses
import math
import statistics
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
from scipy import stats as scipy_stats


def t_quantile(confidence: float, dof: int) -> float:
    """Two-sided Student-t quantile t_{(1+confidence)/2, dof}."""
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    if dof < 1:
        raise ValueError(f"degrees of freedom must be >= 1, got {dof!r}")
    return float(scipy_stats.t.ppf(0.5 * (1.0 + confidence), dof))


def mean_ci(values: Iterable[float], confidence: float = 0.95) -> tuple[float, float, int]:
    """(mean, half_width, n) of the finite `values`; see the module docstring.

    half_width is NaN for n < 2 (no interval from one value); mean is NaN for n = 0.
    """
    array = np.asarray(list(values), dtype=float).ravel()
    finite = array[np.isfinite(array)]
    n = int(finite.size)
    if n == 0:
        return math.nan, math.nan, 0
    mean = float(np.mean(finite))
    if n == 1:
        return mean, math.nan, 1
    sem = float(np.std(finite, ddof=1)) / math.sqrt(n)
    return mean, t_quantile(confidence, n - 1) * sem, n


def _auto_decimals(half_width: float, mean: float) -> int:
    """Decimals that show two significant digits of the half width (or of the mean)."""
    scale = half_width if math.isfinite(half_width) and half_width > 0 else abs(mean)
    if not math.isfinite(scale) or scale == 0:
        return 2
    return max(0, 1 - math.floor(math.log10(scale)))


def format_ci(mean: float, half_width: float, n: int, decimals: int | None = None) -> str:
    """ "12.3 ± 1.4"; "12.3 (n=1, no CI)"; "n/a" without data.

    `decimals=None` picks enough decimals for two significant digits of the half width.
    """
    if n == 0 or not math.isfinite(mean):
        return "n/a"
    digits = _auto_decimals(half_width, mean) if decimals is None else decimals
    if n < 2 or not math.isfinite(half_width):
        return f"{mean:.{digits}f} (n={n}, no CI)"
    return f"{mean:.{digits}f} ± {half_width:.{digits}f}"


def format_values(
    values: Iterable[float], confidence: float = 0.95, decimals: int | None = None
) -> str:
    """`format_ci(*mean_ci(values))`, with the count of finite values when some were not."""
    values = list(values)
    mean, half, n = mean_ci(values, confidence)
    text = format_ci(mean, half, n, decimals)
    if n and n < len(values):
        text += f" [{n} of {len(values)} finite]"
    return text


# The one definition of each training summary (the ablation runner, the notebooks and
# RESULTS.md all use these functions; docs/metrics.md describes them).
FINAL_FRACTION = 0.1  # final return: the last 10 % of a seed's chunks
MOVING_WINDOW_CHUNKS = 5  # steps to threshold: a 5-chunk moving mean return
FINAL_DEFINITION = (
    f"episode-weighted mean training return over the last {FINAL_FRACTION:.0%} of chunks "
    "(at least the last chunk) of each seed"
)


def steps_definition(threshold: float) -> str:
    """The words for `steps_to_threshold` at `threshold`, for tables."""
    return (
        f"env steps (per seed, summed over its envs) at the first chunk where the moving "
        f"mean episode return (episode-weighted over the last {MOVING_WINDOW_CHUNKS} chunks) "
        f"is at or above {threshold:g}"
    )


def _is_finite(value: Any) -> bool:
    return value is not None and isinstance(value, int | float) and math.isfinite(value)


def moving_mean_return(rows: Sequence[Mapping[str, Any]], window: int) -> list[float]:
    """Per chunk: episode-weighted mean return over this and the previous window-1 chunks.

    `rows` are one seed's metrics rows in chunk order (`mean_return`, `episodes`);
    chunks with no finished episode carry no weight. NaN until an episode finished.
    """
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window!r}")
    sums, counts, out = [], [], []
    for row in rows:
        episodes = int(row.get("episodes") or 0)
        ret = row.get("mean_return")
        if episodes > 0 and _is_finite(ret):
            sums.append(float(ret) * episodes)
            counts.append(episodes)
        else:
            sums.append(0.0)
            counts.append(0)
        total = sum(counts[-window:])
        out.append(sum(sums[-window:]) / total if total else math.nan)
    return out


def _seed_rows(history: Sequence[Mapping[str, Any]], seed: int) -> list[Mapping[str, Any]]:
    rows = [r for r in history if r["seed"] == seed]
    return sorted(rows, key=lambda r: r["chunk"])


def steps_to_threshold(
    history: Sequence[Mapping[str, Any]],
    seed: int,
    threshold: float,
    window: int = MOVING_WINDOW_CHUNKS,
) -> int | None:
    """Env steps at the first chunk whose moving mean return is >= threshold, else None."""
    rows = _seed_rows(history, seed)
    for row, value in zip(rows, moving_mean_return(rows, window), strict=True):
        if math.isfinite(value) and value >= threshold:
            return int(row["env_steps"])
    return None


def final_return(
    history: Sequence[Mapping[str, Any]], seed: int, fraction: float = FINAL_FRACTION
) -> float:
    """Episode-weighted mean return over the last `fraction` of the seed's chunks.

    At least the last chunk; NaN when no episode finished in those chunks.
    """
    if not 0 < fraction <= 1:
        raise ValueError(f"fraction must be in (0, 1], got {fraction!r}")
    rows = _seed_rows(history, seed)
    if not rows:
        raise ValueError(f"no metrics rows for seed {seed}")
    tail = rows[-max(1, math.ceil(fraction * len(rows))) :]
    return moving_mean_return(tail, len(tail))[-1]


@dataclasses.dataclass(frozen=True)
class ThresholdSummary:
    """Steps to a threshold over seeds, with the seeds that never reached it counted.

    Attributes:
      steps: per seed, env steps when it reached the threshold, or None.
      mean, half_width, num_reached: `mean_ci` over the seeds that reached it.
    """

    steps: tuple[int | None, ...]
    mean: float
    half_width: float
    num_reached: int

    @property
    def num_seeds(self) -> int:
        return len(self.steps)

    @property
    def num_not_reached(self) -> int:
        return self.num_seeds - self.num_reached

    def text(self, decimals: int | None = 0) -> str:
        """ "41000 ± 9000 (8/10 reached, 2 not reached)", or "not reached (0/10)"."""
        if self.num_reached == 0:
            return f"not reached (0/{self.num_seeds})"
        value = format_ci(self.mean, self.half_width, self.num_reached, decimals)
        return (
            f"{value} ({self.num_reached}/{self.num_seeds} reached, "
            f"{self.num_not_reached} not reached)"
        )


def summarize_steps(steps: Iterable[int | None], confidence: float = 0.95) -> ThresholdSummary:
    """`ThresholdSummary` of per-seed steps (None = not reached)."""
    steps = tuple(None if s is None else int(s) for s in steps)
    mean, half, n = mean_ci([s for s in steps if s is not None], confidence)
    return ThresholdSummary(steps=steps, mean=mean, half_width=half, num_reached=n)


def _z_quantile(confidence: float) -> float:
    """Two-sided standard normal quantile z_{(1+confidence)/2}."""
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    return statistics.NormalDist().inv_cdf(0.5 * (1.0 + confidence))


def wilson_interval(successes: float, n: float, confidence: float = 0.95) -> tuple[float, float]:
    """(low, high) Wilson score interval of a proportion: `successes` out of `n` trials.

    Always inside [0, 1] (see the module docstring); (NaN, NaN) for n = 0. Raises
    ValueError for n < 0 or successes outside [0, n].
    """
    if not (math.isfinite(n) and n >= 0):
        raise ValueError(f"n must be a finite number >= 0, got {n!r}")
    if not (math.isfinite(successes) and 0 <= successes <= n):
        raise ValueError(f"successes must be in [0, n={n}], got {successes!r}")
    z = _z_quantile(confidence)
    if n == 0:
        return math.nan, math.nan
    p = successes / n
    z2 = z * z
    denominator = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denominator
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / denominator
    # At p = 0 (p = 1) the bound is exactly 0 (1); say so instead of rounding noise.
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == n else min(1.0, centre + half)
    return low, high


def clip_interval(low, high, bounds: tuple[float, float] = (0.0, 1.0)):
    """`low` and `high` (numbers or arrays) clipped to `bounds`, e.g. a band of rates.

    NaN stays NaN. Returns numbers for numbers, arrays for arrays.
    """
    lower, upper = bounds
    if not lower <= upper:
        raise ValueError(f"bounds must be (low, high) with low <= high, got {bounds!r}")
    low_c, high_c = np.clip(low, lower, upper), np.clip(high, lower, upper)
    if np.ndim(low_c) == 0 and np.ndim(high_c) == 0:
        return float(low_c), float(high_c)
    return low_c, high_c


def rate_mean_ci(
    rates: Iterable[float], confidence: float = 0.95
) -> tuple[float, float, float, int]:
    """(mean, low, high, n) of per-seed rates in [0, 1]: the `mean_ci` interval clipped to
    [0, 1]. low and high are NaN for n < 2; all NaN for n = 0."""
    mean, half, n = mean_ci(rates, confidence)
    if n < 2 or not math.isfinite(half):
        return mean, math.nan, math.nan, n
    low, high = clip_interval(mean - half, mean + half)
    return mean, low, high, n
