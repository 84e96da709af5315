"""Learner at the ceiling: NDDQN's gradient updates/s beside the matmul rate XLA reaches.

One run, one worker subprocess per XLA flag setting (`--flags`; XLA reads its flags when
JAX starts), each reporting three rows measured in interleaved rounds (ceiling, learner,
train_chunk, ceiling, ...) so that a changing load hits them alike:

- *ceiling*: the FLOP/s of the update's largest layer matmul (`[B, i] x [i, o]`, read
  from the agent's params: `[64, 256] x [256, 256]` for the paper network) in a
  dependent loop (each output is the next input, inside one jitted `lax.fori_loop`, so
  nothing can be hoisted; a square weight is orthogonal and a non-square layer runs as
  the pair `x @ W @ W.T`, so the values neither grow nor shrink), divided by the FLOPs
  of one update (`flops_per_update`): the updates/s the learner would reach if every
  FLOP of it ran at that matmul's rate;
- *learner*: the agent's own gradient updates (`Agent.learn_only`: replay sample, TD
  targets, loss, gradient, Adam, priority write-back, soft target update; no acting),
  `--updates` K of them in one jitted scan, from a state whose prioritised replay is
  past `learning_starts` (filled by `train_chunk` warm-up calls);
- *train_chunk*: the whole jitted `train_chunk` at one update per env step (1 env, 1
  update per iteration, K iterations), updates counted from the state;
- with `--baseline` (the default), *learner, default copies* and *train_chunk, default
  copies*: the same two on a second, identical agent compiled without the training
  programs' copy-insertion option (`nddqn_jax.train.CPU_COMPILER_OPTIONS`), i.e. with
  XLA's default copies of the loop-carried buffers: the before and after of that
  option, side by side (where it is in use: the CPU backend).

Every row but those compiles as training does (`nddqn_jax.train.compiler_options()`).

Each row has updates/s (median over `--repeats` rounds), wall and CPU ms per update
(CPU: the process's CPU time, all threads), the FLOP rate that means, measured /
ceiling (the row's updates/s over the ceiling's, same process) and the same ratio in
CPU time (less sensitive to other load on the machine).

`--profile` (on by default) adds where the learner's time goes
(`experiments.bench.learner_profile`): one K-update call under `jax.profiler.trace` in
one more subprocess (flags: the first setting plus
`--xla_cpu_enable_xprof_traceme=true`), each XLA thunk's self time attributed to a piece
of the update by the compiled HLO's metadata (the innermost source line and whether
it is inside the gradient's `jvp`/`transpose`): replay sample (sum-tree descent) and
gather, the forward on s, the backward, the two forwards on s', Adam, the priority
write-back, the target update, loop-carried copies. Shares, not absolute times: the
profiler slows every thunk down.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import subprocess
import sys
import time

from experiments.bench import learner_profile
from experiments.bench.timing import print_table, wall_and_cpu

DEFAULT_FLAGS = "default;--xla_cpu_multi_thread_eigen=false"
TRACEME_FLAG = "--xla_cpu_enable_xprof_traceme=true"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--env", default="grid30", help="registered env name")
    parser.add_argument("--batch-size", type=int, default=64, help="replay batch B")
    parser.add_argument(
        "--updates", type=int, default=300, help="K: updates per timed call (learner scan "
        "length, train_chunk iterations)"
    )  # fmt: skip
    parser.add_argument("--repeats", type=int, default=5, help="timed rounds per flag setting")
    parser.add_argument(
        "--flags",
        default=DEFAULT_FLAGS,
        help="';'-separated XLA flag settings, one subprocess each; 'default' adds none "
        f"(default {DEFAULT_FLAGS!r})",
    )
    parser.add_argument(
        "--hidden-sizes",
        default="",
        help="comma-separated hidden widths (default: the experiments' agent, 256,256,128)",
    )
    parser.add_argument(
        "--profile",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="profile the learner's pieces (one more subprocess)",
    )
    parser.add_argument(
        "--baseline",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="also time the learner compiled with XLA's default copy insertion (without "
        "the training programs' option), in the same rounds",
    )
    parser.add_argument("--worker", default="", help=argparse.SUPPRESS)


# ---------------------------------------------------------------------------------------
# FLOPs and the ceiling


def layer_shapes(params) -> list[tuple[int, int]]:
    """(in, out) of every Dense layer of an MLP's params, input layer first."""
    return [tuple(int(n) for n in layer.w.shape) for layer in params]


def flops_per_update(shapes, batch_size: int, double: bool = True) -> dict[str, int]:
    """Matmul FLOPs of one gradient update (2 per multiply-add), counted from the layers.

    Counted: the forward passes the update does, each `2 B sum(i o)` over the layers:
    the online net on s (differentiated), the target net on s' and, for Double DQN, the
    online net on s'; and the backward of the online pass on s: the weight gradient
    `x^T dy` of every layer (`2 B i o` each) and the input gradient `dy W^T` of every
    layer but the first (the observations need none), i.e. 2x the forward less the
    first layer's input gradient. Not counted: biases, ReLUs, the loss, Adam, the
    soft target update, the replay gather and sum tree (elementwise or memory work,
    O(B width) or O(params) per update against O(B params) for the matmuls).
    """
    forward = sum(2 * batch_size * i * o for i, o in shapes)
    first_input_grad = 2 * batch_size * shapes[0][0] * shapes[0][1]
    backward = 2 * forward - first_input_grad
    passes = 3 if double else 2
    return {
        "forward": forward,
        "forwards": passes * forward,
        "backward": backward,
        "total": passes * forward + backward,
    }


def largest_layer(shapes) -> tuple[int, int]:
    """The (in, out) with the most multiply-adds (the first of equals)."""
    return max(shapes, key=lambda s: s[0] * s[1])


def ceiling_loop(batch_size: int, shape: tuple[int, int], iterations: int):
    """(call, FLOPs per call): `iterations` dependent `[B, i] x [i, o]` matmuls in one
    jitted fori_loop; `call()` blocks until done. A square weight is orthogonal; an
    [i, o] one runs as `x @ W @ Wt` with Wt = W^T passed as its own array (2 matmuls per
    iteration, same shape class), W with orthonormal columns or rows, so that the values
    stay bounded (no overflow, no denormals) over any number of iterations."""
    import jax
    import jax.numpy as jnp

    i, o = shape
    n = max(i, o)
    q, _ = jnp.linalg.qr(jax.random.normal(jax.random.key(0), (n, n), jnp.float32))
    w = q[:i, :o]
    x = jax.random.normal(jax.random.key(1), (batch_size, i), jnp.float32)
    if i == o:
        step, args, per_iter = (lambda x, w, wt: x @ w), (x, w, w), 2 * batch_size * i * o
    else:
        wt = jnp.array(w.T)  # its own buffer: nothing for XLA to fold into the dot
        step, args, per_iter = (lambda x, w, wt: (x @ w) @ wt), (x, w, wt), 4 * batch_size * i * o

    @jax.jit
    def loop(x, w, wt):
        return jax.lax.fori_loop(0, iterations, lambda _, x: step(x, w, wt), x)

    compiled = loop.lower(*args).compile()

    def call():
        jax.block_until_ready(compiled(*args))

    return call, per_iter * iterations


# ---------------------------------------------------------------------------------------
# The worker: rows of one flag setting, measured in this process


def _hidden(text: str) -> tuple[int, ...] | None:
    return tuple(int(n) for n in text.split(",") if n.strip()) or None


def make_agent(env_name: str, batch_size: int, iterations: int, hidden=None):
    """The experiments' NDDQN agent on `env_name` at one update per env step: 1 env, 1
    update per iteration, `iterations` per chunk, batch `batch_size`, replay learning
    from 256 transitions (as `bench scale`)."""
    import envs
    from experiments.common import ExperimentDefaults, agent_config
    from nddqn_jax.agents import dqn

    defaults = ExperimentDefaults(name="bench", env=env_name, total_steps=1_000_000)
    base = agent_config(defaults, "nddqn", 1_000_000, 1)
    fields = dict(
        num_envs=1,
        updates_per_iteration=1,
        iterations_per_chunk=iterations,
        batch_size=batch_size,
        learning_starts=max(batch_size, min(256, base.capacity)),
    )
    if hidden:
        fields["hidden_sizes"] = tuple(hidden)
    return dqn.make_train(dataclasses.replace(base, **fields), envs.make(env_name))


def _compiled_learn(agent, state, num_updates: int, options: dict):
    """`learn_only` over `num_updates` (state donated), compiled with `options`."""
    import jax

    learn = jax.jit(agent.learn_only, static_argnums=1, donate_argnums=0)
    return learn.lower(state, num_updates).compile(options)


def _plain_copy_calls(args, box, options: dict) -> dict:
    """The learner and train_chunk calls compiled without the training programs' copy
    insertion option (XLA's default copy insertion), on the same state: the before and
    after of `nddqn_jax.train.CPU_COMPILER_OPTIONS`. {} where no option is set."""
    import jax

    if not options:
        return {}
    plain = {name: False for name in options if "copy_insertion" in name}
    agent = make_agent(args.env, args.batch_size, args.updates, _hidden(args.hidden_sizes))
    without = {**options, **plain}
    learn = _compiled_learn(agent, box[0], args.updates, without)
    chunk = jax.jit(agent.train_chunk, donate_argnums=0).lower(box[0]).compile(without)

    def learner():
        box[0], stats = learn(box[0])
        jax.block_until_ready(stats)

    def train_chunk():
        box[0], metrics, _ = chunk(box[0])
        jax.block_until_ready(metrics)

    return {"learner, default copies": learner, "train_chunk, default copies": train_chunk}


def _filled_state(agent):
    """A state past learning_starts: compile train_chunk, run it until replay is full
    enough that every later chunk does all its updates. -> (state, jitted chunk)."""
    import jax

    from nddqn_jax import train

    chunk = jax.jit(agent.train_chunk, donate_argnums=0, compiler_options=train.compiler_options())
    state = jax.jit(agent.init)(train.seed_keys(0, 1)[0])
    config = agent.config
    for _ in range(1 + -(-config.learning_starts // config.steps_per_chunk)):
        state, metrics, _ = chunk(state)
    jax.block_until_ready(metrics)
    return state, chunk


def measure_rows(args) -> dict:
    """The ceiling, learner and train_chunk rows of this process's XLA flags."""
    import jax

    from nddqn_jax import train

    K = args.updates
    load_before = os.getloadavg()[0]
    agent = make_agent(args.env, args.batch_size, K, _hidden(args.hidden_sizes))
    start = time.perf_counter()
    state, chunk = _filled_state(agent)
    shapes = layer_shapes(state.params)
    flops = flops_per_update(shapes, args.batch_size, agent.config.double)
    shape = largest_layer(shapes)
    per_iter = 2 * args.batch_size * shape[0] * shape[1] * (1 if shape[0] == shape[1] else 2)
    # The ceiling call does about the FLOPs of K updates, so all three calls are alike long.
    iterations = max(1, round(K * flops["total"] / per_iter))
    ceiling, ceiling_flops = ceiling_loop(args.batch_size, shape, iterations)
    learn = _compiled_learn(agent, state, K, train.compiler_options())
    box = [state, None]

    def learner():
        box[0], stats = learn(box[0])
        jax.block_until_ready(stats)

    def train_chunk():
        box[0], metrics, _ = chunk(box[0])
        jax.block_until_ready(metrics)

    calls = {"ceiling": ceiling, "learner": learner, "train_chunk": train_chunk}
    if args.baseline:
        calls.update(_plain_copy_calls(args, box, train.compiler_options()))

    for fn in calls.values():  # compile and warm every call
        fn()
    setup_s = time.perf_counter() - start
    samples = {name: [] for name in calls}
    counts = {name: [] for name in calls if name != "ceiling"}
    for _ in range(args.repeats):
        for name, fn in calls.items():
            before = int(box[0].num_updates)
            samples[name].append(wall_and_cpu(fn))
            if name != "ceiling":
                counts[name].append(int(box[0].num_updates) - before)
    ceiling_wall = statistics.median(w for w, _ in samples["ceiling"])
    ceiling_cpu = statistics.median(c for _, c in samples["ceiling"])
    flop_rate = ceiling_flops / ceiling_wall
    ceiling_ups = flop_rate / flops["total"]
    rows = [
        {
            "row": "ceiling",
            "updates_per_s": ceiling_ups,
            "ms_per_update": 1e3 / ceiling_ups,
            "cpu_ms_per_update": 1e3 * ceiling_cpu * flops["total"] / ceiling_flops,
            "gflop_per_s": flop_rate / 1e9,
            "ratio": 1.0,
            "cpu_ratio": 1.0,
            "median_s": ceiling_wall,
            "matmul": f"[{args.batch_size}, {shape[0]}] x [{shape[0]}, {shape[1]}]",
            "iterations": iterations,
        }
    ]
    for name in counts:
        wall = statistics.median(w for w, _ in samples[name])
        cpu = statistics.median(c for _, c in samples[name])
        done = statistics.median(counts[name])  # counted, not assumed from K
        ups = done / wall
        rows.append(
            {
                "row": name,
                "updates_per_s": ups,
                "ms_per_update": 1e3 / ups,
                "cpu_ms_per_update": 1e3 * cpu / done,
                "gflop_per_s": ups * flops["total"] / 1e9,
                "ratio": ups / ceiling_ups,
                # The same ratio in CPU time, less sensitive to a shared machine's load.
                "cpu_ratio": ceiling_cpu * flops["total"] / ceiling_flops / (cpu / done),
                "median_s": wall,
                "updates_per_call": done,
            }
        )
    return {
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "layer_shapes": shapes,
        "flops": flops,
        "setup_s": setup_s,
        "load_average": [load_before, os.getloadavg()[0]],
        "rows": rows,
    }


def profile_pieces(args) -> dict:
    """One K-update learner call under the profiler, thunk self times by piece
    (`experiments.bench.learner_profile`)."""
    import jax

    from nddqn_jax import train

    K = args.updates
    agent = make_agent(args.env, args.batch_size, K, _hidden(args.hidden_sizes))
    state, _ = _filled_state(agent)
    compiled = jax.jit(agent.learn_only, static_argnums=1).lower(state, K)
    compiled = compiled.compile(train.compiler_options())
    return learner_profile.profile_call(compiled, state, K)


# ---------------------------------------------------------------------------------------
# The parent: one subprocess per flag setting


def flag_settings(text: str) -> list[str]:
    """';'-separated settings; 'default' (or empty) is no extra flag."""
    return ["" if s.strip() in ("", "default") else s.strip() for s in str(text).split(";")]


def xla_flags(base: str, setting: str) -> str:
    """`base` XLA_FLAGS with `setting`'s flags on top (a flag given in both: setting's)."""
    names = {f.split("=", 1)[0] for f in setting.split()}
    kept = [f for f in base.split() if f.split("=", 1)[0] not in names]
    return " ".join([*kept, *setting.split()])


def _subprocess(args, worker: str, setting: str) -> dict:
    env = dict(os.environ)
    env["XLA_FLAGS"] = xla_flags(env.get("XLA_FLAGS", ""), setting)
    cmd = [
        sys.executable, "-m", "experiments.bench", "learner", "--worker", worker,
        "--env", args.env, "--batch-size", str(args.batch_size), "--updates", str(args.updates),
        "--repeats", str(args.repeats), "--hidden-sizes", args.hidden_sizes,
        "--baseline" if args.baseline else "--no-baseline",
    ]  # fmt: skip
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"learner worker {worker!r} failed:\n{proc.stderr[-2000:]}")
    return json.loads(lines[-1][len("RESULT ") :])


WORKERS = {
    "rows": measure_rows,
    "profile": profile_pieces,
    "echo": lambda args: {"xla_flags": os.environ.get("XLA_FLAGS", "")},
}


def run(args) -> dict:
    if args.worker:
        result = WORKERS[args.worker](args)
        print("RESULT " + json.dumps(result))
        return result
    settings = flag_settings(args.flags)
    runs = []
    for setting in settings:
        try:
            result = _subprocess(args, "rows", setting)
        except RuntimeError as error:  # e.g. a flag this XLA does not know
            result = {"error": str(error).strip().splitlines()[-1], "rows": []}
        runs.append({"setting": setting or "default", **result})
    profile = None
    if args.profile:
        setting = xla_flags(settings[0] if settings else "", TRACEME_FLAG)
        profile = {"setting": setting, **_subprocess(args, "profile", setting)}
    first = next((r for r in runs if r["rows"]), None)
    if first is None:
        raise RuntimeError("every flag setting failed: " + "; ".join(r["error"] for r in runs))
    flops = first["flops"]
    print(
        f"learner on {args.env}: batch {args.batch_size}, layers {first['layer_shapes']}, "
        f"{flops['total'] / 1e6:.2f} MFLOP per update ({flops['forwards'] / 1e6:.2f} in the "
        f"forwards, {flops['backward'] / 1e6:.2f} in the backward); K = {args.updates} "
        f"updates per call, median of {args.repeats} interleaved rounds"
    )
    print_table(
        ["XLA flags", "row", "updates/s", "ms / update", "CPU ms / update", "GFLOP/s",
         "measured / ceiling", "CPU: measured / ceiling"],
        [
            [r["setting"], row["row"], row["updates_per_s"], row["ms_per_update"],
             row["cpu_ms_per_update"], row["gflop_per_s"], row["ratio"], row["cpu_ratio"]]
            for r in runs for row in r["rows"]
        ],
    )  # fmt: skip
    for r in runs:
        if "error" in r:
            print(f"setting {r['setting']!r} failed: {r['error']}")
    print("load average (1 min) before / after each setting: " + ", ".join(
        f"{r['setting']}: {r['load_average'][0]:.1f} / {r['load_average'][1]:.1f}"
        for r in runs if "load_average" in r
    ))  # fmt: skip
    if profile is not None and "pieces" in profile:
        print(
            f"where the learner's time goes ({profile['setting']}): XLA thunk self time by "
            f"piece; {profile['ms_per_update_profiled']:.3f} ms/update under the profiler, "
            f"{profile['ms_per_update_unprofiled']:.3f} without"
        )
        print_table(
            ["piece", "ms / update (profiled)", "share"],
            [[p["piece"], p["ms_per_update"], f"{100 * p['share']:.1f} %"]
             for p in profile["pieces"]],
        )  # fmt: skip
        print_table(
            ["top XLA thunks", "shape", "piece", "ms / update (profiled)"],
            [[t["thunk"], t["shape"], t["piece"], t["ms_per_update"]]
             for t in profile["top_thunks"]],
        )  # fmt: skip
    elif profile is not None:
        print(f"profile skipped: {profile.get('skipped')}")
    return {
        "env": args.env,
        "batch_size": args.batch_size,
        "updates_per_call": args.updates,
        "repeats": args.repeats,
        "runs": runs,
        "profile": profile,
    }
