"""`python -m experiments.scaling_figure --arm LABEL=RUN[,RUN ...] [--arm ...] --out FILE`:
per-leg success of several training arms against env steps and against training
wall-clock, one curve per arm.

An arm is one or more finished runs of the same configuration (e.g. seeds 0–1 in one
run directory and seed 2 in another); its seeds are pooled. For each arm the figure
draws, in both panels:

- the greedy learning curve, where the runs recorded one (`greedy.csv`: every
  `--eval-every` chunks, a batch of greedy episodes per seed): the mean over the seeds
  of the per-leg success at each evaluation, with a band of ± one standard deviation
  over the seeds;
- the final evaluation (`eval.json`'s pooled tours over all seeds) as a marker at the
  run's trained env steps (and its training wall-clock, the mean over the arm's runs),
  with its Wilson 95 % interval.

Runs without a greedy curve (trained with `--eval-every 0`) give the marker alone, so
arms at several budgets show as points along the steps axis. The wall-clock panel
reads each run's own clock: runs that shared the machine with other work read slower.
Writes the PNG (`--out`) and prints the numbers it drew as a markdown table.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from experiments import cli


@dataclasses.dataclass(frozen=True)
class Arm:
    """What the figure draws for one arm (module docstring)."""

    label: str
    seeds: int
    # The greedy curve: env steps `[K]`, wall-clock s `[K]` (means over seeds) and
    # per-leg success `[S, K]` (NaN where a seed has no evaluation); None without one.
    curve_steps: np.ndarray | None
    curve_wall: np.ndarray | None
    curve_per_leg: np.ndarray | None
    # The final evaluation, pooled over the arm's runs.
    final_steps: float
    final_wall: float
    legs_reached: int
    legs_attempted: int
    interval: tuple[float, float]

    @property
    def final_per_leg(self) -> float:
        return self.legs_reached / self.legs_attempted


def parse_arm(text: str) -> tuple[str, list[Path]]:
    """`LABEL=RUN[,RUN ...]` -> (label, run paths)."""
    label, sep, runs = text.partition("=")
    paths = [Path(p) for p in runs.split(",") if p.strip()]
    if not sep or not label.strip() or not paths:
        raise ValueError(f"--arm takes LABEL=RUN[,RUN ...], got {text!r}")
    return label.strip(), paths


def load_arm(label: str, paths: Sequence[Path]) -> Arm:
    """The arm of the runs at `paths` (each a run directory with eval.json)."""
    from experiments.curves import align
    from experiments.run_dirs import Run
    from experiments.run_tables import greedy_columns
    from experiments.stats import wilson_interval

    runs = [Run(p) for p in paths]
    steps = {int(r.evaluation["train_env_steps"]) for r in runs}
    if len(steps) != 1:
        raise ValueError(f"--arm {label}: its runs trained different budgets {sorted(steps)}")
    xs, walls, ys = greedy_columns(runs, ("env_steps", "wall_s", "per_leg_success"))
    curve_steps = curve_wall = curve_per_leg = None
    if ys:
        curve_steps, curve_per_leg = align(xs, ys)
        curve_wall, _ = align(walls, ys)
    reached = sum(int(r.evaluation["pooled"]["legs_reached"]) for r in runs)
    attempted = sum(int(r.evaluation["pooled"]["legs_attempted"]) for r in runs)
    return Arm(
        label=label,
        seeds=sum(len(r.evaluation["seeds"]) for r in runs),
        curve_steps=curve_steps,
        curve_wall=curve_wall,
        curve_per_leg=curve_per_leg,
        final_steps=float(steps.pop()),
        final_wall=float(np.mean([float(r.evaluation["train_wall_s"]) for r in runs])),
        legs_reached=reached,
        legs_attempted=attempted,
        interval=tuple(float(v) for v in wilson_interval(reached, attempted)),
    )


def draw(arms: Sequence[Arm], out: Path, title: str | None = None) -> None:
    """The two panels (module docstring) as a PNG at `out`. An arm with a greedy curve
    is labelled by its curve, one without by its marker."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from experiments.curves import plot_band

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), sharey=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, arm in enumerate(arms):
        colour = colours[k % len(colours)]
        label = f"{arm.label} ({arm.seeds} seeds)"
        for ax, x_curve, x_final in (
            (axes[0], arm.curve_steps, arm.final_steps),
            (axes[1], arm.curve_wall, arm.final_wall),
        ):
            curve = arm.curve_per_leg is not None
            if curve:
                plot_band(ax, x_curve, arm.curve_per_leg, arm.label, colour=colour, bounds=(0, 1))
            low, high = arm.interval
            ax.errorbar(
                [x_final],
                [arm.final_per_leg],
                yerr=[[arm.final_per_leg - low], [high - arm.final_per_leg]],
                fmt="o",
                color=colour,
                capsize=3,
                label=None if curve else label,
            )
    axes[0].set_xscale("log")
    axes[0].set_xlabel("env steps per seed")
    axes[1].set_xlabel("training wall-clock of the run, s (its seeds train together)")
    axes[0].set_ylabel("per-leg success (tours)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8, loc="lower right")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def markdown(arms: Sequence[Arm]) -> str:
    lines = [
        "| arm | seeds | env steps | training wall-clock | final per leg [95 %] "
        "| greedy curve: evaluations, last mean per leg |",
        "|---|---|---|---|---|---|",
    ]
    for arm in arms:
        low, high = arm.interval
        curve = "—"
        if arm.curve_per_leg is not None:
            last = np.nanmean(arm.curve_per_leg[:, -1])
            curve = f"{arm.curve_per_leg.shape[1]}, {last:.3f}"
        lines.append(
            f"| {arm.label} | {arm.seeds} | {arm.final_steps:,.0f} | {arm.final_wall:,.0f} s | "
            f"{arm.final_per_leg:.3f} [{low:.3f}, {high:.3f}] | {curve} |"
        )
    return "\n".join(lines) + "\n"


def build_parser() -> argparse.ArgumentParser:
    p = cli.Parser(
        prog="python -m experiments.scaling_figure", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--arm", action="append", required=True, metavar="LABEL=RUN[,RUN ...]",
                   help="one arm: its label and its run directories (seeds pooled)")  # fmt: skip
    p.add_argument("--out", required=True, help="the PNG to write")
    p.add_argument("--title", default=None, help="a title over both panels")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def body(_session) -> int:
        arms = [load_arm(*parse_arm(text)) for text in args.arm]
        draw(arms, Path(args.out), args.title)
        print(markdown(arms))
        print(f"wrote {args.out}")
        return 0

    return cli.run_cli("experiments.scaling_figure", body)


if __name__ == "__main__":
    sys.exit(main())
