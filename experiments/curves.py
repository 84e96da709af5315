"""Curves over seeds as arrays, and how the notebooks draw them (numpy; matplotlib axes).

Knows nothing about run directories: `experiments.outputs` reads the runs and builds
the per-seed arrays (`seed_curves`, `episode_curves`) with `align` and
`moving_average`; `band` and `plot_band` turn an array `[S, K]` of seeds into a mean
line and a shaded band.

*Seed bands*: curves of several runs (or seeds that stopped early) are aligned by chunk
index and padded with NaN (`align`), and the band statistics skip the NaNs. A band of
a rate (success) is clipped to [0, 1] (`plot_band(..., bounds=(0, 1))`): mean ± std of
rates can leave the range a rate can take, the rates themselves cannot.
"""

from __future__ import annotations

import numpy as np


def align(xs: list[np.ndarray], ys: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Pad per-seed `xs`, `ys` (lists of `[K_i]`) with NaN to the longest: returns the
    NaN-skipping mean `x [K]` over the seeds and `values [S, K]`."""
    length = max((len(v) for v in ys), default=0)
    x_pad = np.full((len(xs), length), np.nan)
    y_pad = np.full((len(ys), length), np.nan)
    for k, (xv, yv) in enumerate(zip(xs, ys, strict=True)):
        x_pad[k, : len(xv)] = xv
        y_pad[k, : len(yv)] = yv
    with np.errstate(all="ignore"):
        x_mean = np.nanmean(x_pad, axis=0) if len(xs) else np.zeros((0,))
    return x_mean, y_pad


def moving_average(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over the last `window` values (fewer at the start): [T] -> [T]."""
    values = np.asarray(values, dtype=float)
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    cumsum = np.concatenate([[0.0], np.cumsum(values)])
    idx = np.arange(1, values.size + 1)
    lo = np.maximum(0, idx - window)
    return (cumsum[idx] - cumsum[lo]) / (idx - lo)


def band(values: np.ndarray) -> dict[str, np.ndarray]:
    """mean, std (ddof 0), min, max and count over seeds (axis 0) of `values [S, K]`,
    NaNs skipped."""
    values = np.asarray(values, dtype=float)
    count = np.sum(np.isfinite(values), axis=0)
    with np.errstate(all="ignore"), _quiet_nan_warnings():
        return {
            "mean": np.nanmean(values, axis=0),
            "std": np.nanstd(values, axis=0),
            "min": np.nanmin(values, axis=0),
            "max": np.nanmax(values, axis=0),
            "n": count,
        }


class _quiet_nan_warnings:
    """All-NaN columns (no seed at that chunk) are expected; keep numpy quiet."""

    def __enter__(self):
        import warnings

        self._ctx = warnings.catch_warnings()
        self._ctx.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)

    def __exit__(self, *exc):
        return self._ctx.__exit__(*exc)


def plot_band(
    ax,
    x,
    values,
    label: str,
    colour=None,
    kind: str = "std",
    bounds: tuple[float, float] | None = None,
    linestyle: str | None = None,
) -> None:
    """Mean line and a shaded band (`kind` "std": mean ± std, "minmax": min..max) on `ax`.

    `bounds`: (low, high) the band is clipped to, e.g. (0, 1) for a success rate, whose
    mean ± std over seeds would otherwise leave the range a rate can take.
    """
    stats = band(values)
    keep = stats["n"] > 0
    x, mean = np.asarray(x)[keep], stats["mean"][keep]
    if kind == "std":
        lo, hi = mean - stats["std"][keep], mean + stats["std"][keep]
    elif kind == "minmax":
        lo, hi = stats["min"][keep], stats["max"][keep]
    else:
        raise ValueError(f"kind must be 'std' or 'minmax', got {kind!r}")
    if bounds is not None:  # as experiments.stats.clip_interval (no scipy import here)
        lo, hi = np.clip(lo, *bounds), np.clip(hi, *bounds)
    seeds = int(np.max(stats["n"])) if stats["n"].size else 0
    (line,) = ax.plot(
        x,
        mean,
        color=colour,
        lw=1.5,
        ls=linestyle or "-",
        label=f"{label} ({seeds} seed{'s' if seeds != 1 else ''})",
    )
    ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.2, lw=0)
