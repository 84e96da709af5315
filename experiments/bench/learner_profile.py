"""`bench learner --profile`: where the learner's time goes, each XLA thunk's self time by piece.

One compiled K-update learner call runs once more under `jax.profiler.trace` (the
worker's XLA flags must include `--xla_cpu_enable_xprof_traceme=true`, which
`experiments.bench.learner` adds); each thunk's self time (its children's excluded)
is attributed to a piece of the update by the compiled HLO's metadata: the innermost
source file and function of the instruction and whether it is inside the gradient's
`jvp`/`transpose` (`piece_of`). Shares, not absolute times: the profiler slows every
thunk down.
"""

from __future__ import annotations

import collections
import glob
import os
import re
import tempfile

from experiments.bench.timing import wall_and_cpu


def _hlo_sources(hlo_text: str) -> dict[str, tuple[str, str, str]]:
    """{instruction name: (op_name, innermost source file, function)} of compiled HLO
    text (its FileNames / FunctionNames / FileLocations / StackFrames tables)."""
    tables: dict[str, dict[int, str]] = {}
    section = None
    for line in hlo_text.splitlines():
        if line in ("FileNames", "FunctionNames", "FileLocations", "StackFrames"):
            section = line
            tables[section] = {}
            continue
        if section:
            if not line.strip():
                section = None
                continue
            index, _, rest = line.partition(" ")
            tables[section][int(index)] = rest.strip().strip('"')
    files, functions = tables.get("FileNames", {}), tables.get("FunctionNames", {})
    locations = {}
    for index, text in tables.get("FileLocations", {}).items():
        fields = dict(re.findall(r"(\w+)=(\d+)", text))
        locations[index] = (
            files.get(int(fields.get("file_name_id", 0)), ""),
            functions.get(int(fields.get("function_name_id", 0)), ""),
        )
    frames = {}
    for index, text in tables.get("StackFrames", {}).items():
        fields = dict(re.findall(r"(\w+)=(\d+)", text))
        frames[index] = locations.get(int(fields.get("file_location_id", 0)), ("", ""))
    sources = {}
    for line in hlo_text.splitlines():
        m = re.match(r"\s*(?:ROOT )?%?([\w.\-]+) = (.*)", line)
        if not m:
            continue
        op = re.search(r'op_name="([^"]*)"', m.group(2))
        frame = re.search(r"stack_frame_id=(\d+)", m.group(2))
        file, function = frames.get(int(frame.group(1)), ("", "")) if frame else ("", "")
        sources[m.group(1)] = (op.group(1) if op else "", file, function)
    return sources


def piece_of(name: str, source: tuple[str, str, str] | None) -> str:
    """The piece of the update an XLA thunk belongs to, from its HLO metadata."""
    op, file, function = source or ("", "", "")
    base = file.rsplit("/", 1)[-1]
    if not file:
        return "copies (loop-carried buffers)" if name.startswith("copy") else "other"
    if base == "networks.py":
        if "transpose(" in op:
            return "backward (online net, s)"
        if "jvp(" in op:
            return "forward (online net, s)"
        return "forwards on s' (online + target)"
    if base == "sum_tree.py":
        if function.split(".")[0] in ("update", "_last_occurrence", "_parent"):
            return "priority write-back (sum-tree update)"
        return "replay sample (sum-tree descent)"
    if base == "replay.py":
        if function == "sample.<locals>.<lambda>":
            return "replay gather"
        if function == "update_priorities":
            return "priority write-back (sum-tree update)"
        return "replay sample (IS weights)"
    if base == "losses.py":
        return "TD targets + loss"
    if "optax" in file:
        if function.startswith("incremental_update"):
            return "target update (soft)"
        return "Adam + apply_updates"
    return "other"


def _self_times(profile) -> collections.Counter:
    """Self time (ns, children excluded) of every XLA thunk event, summed by name."""
    totals: collections.Counter = collections.Counter()
    for plane in profile.planes:
        if plane.name != "/host:CPU":
            continue
        for line in plane.lines:
            if line.name == "python":
                continue
            events = sorted(
                {(e.start_ns, e.end_ns, e.name) for e in line.events if e.duration_ns > 0}
            )
            open_: list[list] = []  # [end, name, child time, duration]
            for start, end, name in [*events, (float("inf"), float("inf"), None)]:
                while open_ and open_[-1][0] <= start:  # close what ended before `start`
                    _, done, child, duration = open_.pop()
                    totals[done] += duration - child
                    if open_:
                        open_[-1][2] += duration
                if name is not None:
                    open_.append([end, name, 0.0, end - start])
    return totals


def profile_call(compiled, state, num_updates: int) -> dict:
    """`compiled(state)` (a K = `num_updates` update learner call) under the profiler:
    its thunk self times by piece, per update, and the top thunks."""
    import jax
    from jax.profiler import ProfileData

    K = num_updates
    hlo = compiled.as_text()
    sources = _hlo_sources(hlo)
    shapes = dict(re.findall(r"^\s*(?:ROOT )?%?([\w.\-]+) = (\S+) ", hlo, flags=re.M))
    jax.block_until_ready(compiled(state))
    unprofiled_s, _ = wall_and_cpu(lambda: jax.block_until_ready(compiled(state)))
    with tempfile.TemporaryDirectory() as log_dir:
        with jax.profiler.trace(log_dir):
            profiled_s, _ = wall_and_cpu(lambda: jax.block_until_ready(compiled(state)))
        paths = glob.glob(os.path.join(log_dir, "**", "*.xplane.pb"), recursive=True)
        if not paths:
            return {"skipped": "the profiler wrote no trace"}
        profile = ProfileData.from_file(paths[0])
        thunks = _self_times(profile)
    pieces: collections.Counter = collections.Counter()
    for name, ns in thunks.items():
        if name.startswith(("ThunkExecutor", "ThreadpoolListener", "end:")):
            continue  # the executor's own spans (waits) and end markers
        pieces[piece_of(name, sources.get(name))] += ns
    total = sum(pieces.values())
    if not total:
        return {"skipped": "no XLA thunk events in the trace (traceme flag not read?)"}
    return {
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "ms_per_update_unprofiled": 1e3 * unprofiled_s / K,
        "ms_per_update_profiled": 1e3 * profiled_s / K,
        "pieces": [
            {"piece": piece, "ms_per_update": ns / 1e6 / K, "share": ns / total}
            for piece, ns in pieces.most_common()
        ],
        "top_thunks": [
            {
                "thunk": name,
                "shape": shapes.get(name, ""),
                "ms_per_update": ns / 1e6 / K,
                "piece": piece_of(name, sources.get(name)),
            }
            for name, ns in thunks.most_common(14)
            if not name.startswith(("ThunkExecutor", "ThreadpoolListener"))
        ][:10],
    }
