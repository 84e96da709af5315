"""Accelerator run: env, train and stop-rule rows on whatever device JAX sees, in a time budget.

Meant for a GPU machine (`python -m experiments.bench gpu --json gpu.json`), it runs on
any backend, CPU included, and names the device in its output. In order:

1. *env* rows: `vmap(env.step)` under random actions in one jitted scan (the rollout
   of `experiments.bench env`) for each env of `--envs` (`grid30`, and E1 in its
   `kinematic` and `dynamic` modes by default) and each N of `--num-envs`
   (1 024 ... 65 536 by default), the batch sharded over every visible device when N
   divides by their count;
2. *train* rows: NDDQN's whole jitted `train_chunk` (acting, n-step, replay, learning)
   on `--train-env`, one seed, for each N of `--train-num-envs`;
3. the *stop-rule* row: `python -m experiments.e1` in a subprocess on its defaults plus
   `--stop-args` (a periodic greedy evaluation and a stop rule on it), timed end to
   end (compilation and the final evaluation included), with the env steps it trained
   and what stopped it, read from its eval.json.

Everything shares one wall-clock budget (`--budget-s`, 480 s by default, so that the
whole run fits the 8 minutes a lent machine is asked for). A row is started only when
the time left exceeds a share of what the rows before it cost; an env stops growing N
once one of its calls took longer than `--max-call-s`. Rows not run are listed with the
reason, never dropped silently. The stop-rule row runs under a timeout of the time left.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from experiments.bench.scale import _sizes, env_row, train_row
from experiments.bench.timing import print_table

DEFAULT_ENVS = "grid30,e1:kinematic,e1:dynamic"
DEFAULT_SIZES = "1024,4096,16384,65536"
# The options the stop-rule row adds to `python -m experiments.e1`: none, since E1's
# defaults stop on their own greedy evaluations (experiments/defaults.py, E1_STOP).
DEFAULT_STOP_ARGS = ""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--envs",
        default=DEFAULT_ENVS,
        help="comma-separated envs of the env rows, NAME or NAME:MODE for the MJX scenes "
        f"(default {DEFAULT_ENVS})",
    )
    parser.add_argument("--num-envs", default=DEFAULT_SIZES, help="env counts N of the env rows")
    parser.add_argument("--steps", type=int, default=100, help="env steps per timed env call")
    parser.add_argument("--repeats", type=int, default=3, help="timed calls per row")
    parser.add_argument("--train-env", default="e1", help="env of the train rows")
    parser.add_argument(
        "--train-num-envs", default="16,256,4096", help="env counts of the train rows (empty: skip)"
    )
    parser.add_argument("--iterations", type=int, default=50, help="iterations per train chunk")
    parser.add_argument("--updates", type=int, default=4, help="gradient updates per iteration")
    parser.add_argument(
        "--stop-args",
        default=DEFAULT_STOP_ARGS,
        help="options added to `python -m experiments.e1` for the stop-rule row (default: none, "
        "E1's own stop rule; 'none': skip the row)",
    )
    parser.add_argument(
        "--budget-s", type=float, default=480.0, help="wall-clock budget of the whole run (s)"
    )
    parser.add_argument(
        "--max-call-s",
        type=float,
        default=20.0,
        help="an env stops growing N once one timed call takes longer than this (s)",
    )


def _parse_envs(text: str) -> list[tuple[str, str | None]]:
    out = []
    for item in (t.strip() for t in str(text).split(",")):
        if not item:
            continue
        name, _, mode = item.partition(":")
        if mode and mode not in ("kinematic", "dynamic"):
            raise ValueError(f"--envs: mode of {item!r} must be kinematic or dynamic")
        out.append((name, mode or None))
    return out


def device_description() -> dict:
    """The accelerator the rows ran on, as JAX names it."""
    import jax

    device = jax.devices()[0]
    return {
        "backend": jax.default_backend(),
        "device_kind": getattr(device, "device_kind", str(device)),
        "device_count": jax.device_count(),
    }


class Budget:
    """The run's wall-clock budget: what is left, and whether a row may start."""

    def __init__(self, seconds: float):
        self.seconds = seconds
        self.start = time.perf_counter()

    def left(self) -> float:
        return self.seconds - (time.perf_counter() - self.start)

    def allows(self, expected_s: float) -> bool:
        """True when the time left exceeds `expected_s` (a row's estimated cost)."""
        return self.left() > expected_s


def _env_rows(args, budget: Budget, skipped: list[dict]) -> list[dict]:
    import envs

    rows = []
    for name, mode in _parse_envs(args.envs):
        label = f"{name}:{mode}" if mode else name
        env = envs.make(name, mode=mode) if mode else envs.make(name)
        last_cost, stop_reason = 0.0, None
        for n in _sizes(args.num_envs):
            # A row costs about its first call plus `repeats` calls; a larger N costs
            # at least as much as the last one did.
            if stop_reason is None and not budget.allows(last_cost):
                stop_reason = "budget"
            if stop_reason is not None:
                skipped.append({"kind": "env", "env": label, "num_envs": n, "why": stop_reason})
                continue
            start = time.perf_counter()
            row = env_row(env, n, args.steps, args.repeats)
            last_cost = time.perf_counter() - start
            rows.append({**row, "env": label})
            if row["median_s"] > args.max_call_s:
                stop_reason = f"a call at N={n} took {row['median_s']:.1f} s > --max-call-s"
    return rows


def _train_rows(args, budget: Budget, skipped: list[dict]) -> list[dict]:
    rows, last_cost = [], 0.0
    for n in _sizes(args.train_num_envs):
        if not budget.allows(last_cost):
            skipped.append({"kind": "train", "env": args.train_env, "num_envs": n, "why": "budget"})
            continue
        start = time.perf_counter()
        row = train_row(args.train_env, n, args.iterations, args.updates, args.repeats)
        last_cost = time.perf_counter() - start
        rows.append({**row, "env": args.train_env})
    return rows


def stop_rule_row(stop_args: str, timeout_s: float) -> dict:
    """`python -m experiments.e1 <stop_args>` end to end in a fresh process: wall-clock,
    env steps trained, what stopped training, and the tour success of the final
    evaluation (from its eval.json)."""
    with tempfile.TemporaryDirectory() as out:
        cmd = [sys.executable, "-m", "experiments.e1", "--no-progress", "--out", out]
        cmd += stop_args.split()
        start = time.perf_counter()
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
        except subprocess.TimeoutExpired:
            return {"kind": "stop-rule", "command": " ".join(cmd[1:]), "timed_out": True,
                    "timeout_s": timeout_s}  # fmt: skip
        wall_s = time.perf_counter() - start
        if proc.returncode != 0:
            raise RuntimeError(
                f"experiments.e1 failed (rc {proc.returncode}):\n{proc.stderr[-2000:]}"
            )
        evaluation = json.loads((Path(out) / "eval.json").read_text())
    return {
        "kind": "stop-rule",
        "command": "python -m experiments.e1 " + stop_args,
        "timed_out": False,
        "wall_s": wall_s,
        "train_wall_s": evaluation["train_wall_s"],
        "train_env_steps": evaluation["train_env_steps"],
        "stopped_by": evaluation.get("stopped_by"),
        "tour_success": evaluation["aggregate"]["success_rate"]["mean"],
    }


def _print_rows(rows: list[dict]) -> None:
    print_table(
        ["kind", "env", "N", "devices", "first call s", "median s", "env-steps/s", "updates/s"],
        [
            [r["kind"], r["env"], r["num_envs"], r["devices"],
             r.get("first_call_s", r.get("warmup_s")), r["median_s"], r["env_steps_per_s"],
             r.get("updates_per_s", float("nan"))]
            for r in rows
        ],
    )  # fmt: skip


def run(args) -> dict:
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    budget = Budget(args.budget_s)
    device = device_description()
    kind, backend, count = device["device_kind"], device["backend"], device["device_count"]
    print(f"bench gpu on {kind} ({backend}, {count} device(s))")
    skipped: list[dict] = []
    rows = _env_rows(args, budget, skipped)
    if args.train_num_envs:
        rows += _train_rows(args, budget, skipped)
    stop = None
    if args.stop_args.strip().lower() != "none":
        if budget.left() > 30:
            stop = stop_rule_row(args.stop_args, timeout_s=budget.left())
        else:
            skipped.append({"kind": "stop-rule", "why": "budget"})
    if rows:
        print(f"env and train rows (median of {args.repeats} calls)")
        _print_rows(rows)
    if stop is not None:
        print("stop-rule row")
        if stop["timed_out"]:
            print(f"- `{stop['command']}` did not finish in the {stop['timeout_s']:.0f} s left")
        else:
            print(
                f"- `{stop['command']}`: {stop['wall_s']:.1f} s end to end, "
                f"{stop['train_env_steps']} env steps in {stop['train_wall_s']:.1f} s of "
                f"training, stopped by {stop['stopped_by']}, tour success "
                f"{stop['tour_success']:.2f}"
            )
    for s in skipped:
        print(f"skipped: {s}")
    print(f"total {args.budget_s - budget.left():.1f} s of the {args.budget_s:.0f} s budget")
    return {"device": device, "rows": rows, "stop_rule": stop, "skipped": skipped}
