"""TensorBoard event files of a run's per-chunk metrics (`--tensorboard`), and a reader.

`ChunkScalars(run_dir)` is an `on_chunk(chunk, rows)` callback for
`nddqn_jax.train.run`: after each chunk it writes every row's numeric fields (the
`metrics.csv` columns of `nddqn_jax.train.METRIC_FIELDS` but `chunk`, `seed` and
`env_steps`) as scalars, one event-file directory per seed,
`<run_dir>/tensorboard/seed_<k>/`, with the env steps as the step; its `greedy`
method is the `on_greedy` callback, writing the greedy.csv rates as `greedy/<name>`.
TensorBoard shows the seeds as runs overlaid on one chart per metric::

    tensorboard --logdir <run_dir>/tensorboard

Scalars are float32 (the event format's `simple_value`); `metrics.csv` stays the
record at full precision. A resumed run starts its writers with `purge_step` at its
first new chunk, so the steps written after the checkpoint by the interrupted run
are hidden, as the CSV rows are cut. Uses `tensorboardX` (the optional extra
`pip install 'nddqn-jax[tensorboard]'`), imported only when a logger is made;
without it `require()` raises `TensorBoardUnavailable`, a one-line ValueError.

`read_scalars(path)` reads event files back (the protobuf records directly, with
their CRCs checked) without TensorBoard itself.
"""

from __future__ import annotations

import contextlib
import math
import os
import struct
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

# The metrics.csv columns that are not scalars of their own: the chunk index, the seed
# (a directory each) and env_steps (the step).
NOT_SCALARS = ("chunk", "seed", "env_steps")
SUBDIR = "tensorboard"
INSTALL_HINT = "pip install 'nddqn-jax[tensorboard]' (or pip install tensorboardX)"


class TensorBoardUnavailable(ValueError):
    """`--tensorboard` without tensorboardX installed."""


def require():
    """The `tensorboardX` module; TensorBoardUnavailable (one line) if it is missing."""
    try:
        import tensorboardX
    except ImportError:
        raise TensorBoardUnavailable(
            f"--tensorboard needs the tensorboardX package: {INSTALL_HINT}"
        ) from None
    return tensorboardX


def scalar_fields() -> tuple[str, ...]:
    from nddqn_jax.train import METRIC_FIELDS

    return tuple(f for f in METRIC_FIELDS if f not in NOT_SCALARS)


def seed_dir(run_dir: str | os.PathLike, seed: int) -> Path:
    return Path(run_dir) / SUBDIR / f"seed_{seed}"


class ChunkScalars:
    """`on_chunk(chunk, rows)` callback writing the rows' scalars (module docstring).

    Use as a context manager, or call `close()`: writers flush after every chunk, so
    an interrupted run loses nothing, but their files stay open until closed.
    """

    def __init__(self, run_dir: str | os.PathLike, fields: Sequence[str] | None = None):
        self._tbx = require()
        self.run_dir = Path(run_dir)
        self.fields = tuple(fields) if fields is not None else scalar_fields()
        self._writers: dict[int, Any] = {}

    def _writer(self, seed: int, first_step: int):
        writer = self._writers.get(seed)
        if writer is None:
            path = seed_dir(self.run_dir, seed)
            path.mkdir(parents=True, exist_ok=True)
            # purge_step: events of an earlier, interrupted process at or after this
            # step are hidden (a resumed run writes those chunks again).
            # The nanosecond suffix: tensorboardX names files by the second and opens
            # them "wb", so a writer started within the same second as an earlier one
            # (a quick resume) would overwrite its file; names also sort in time order.
            writer = self._tbx.SummaryWriter(
                logdir=str(path),
                purge_step=int(first_step),
                flush_secs=30,
                filename_suffix=f".{time.time_ns()}",
            )
            self._writers[seed] = writer
        return writer

    def __call__(self, chunk: int, rows: Sequence[Mapping[str, Any]]) -> None:
        for row in rows:
            step = int(row["env_steps"])
            writer = self._writer(int(row["seed"]), step)
            for field in self.fields:
                value = row.get(field)
                if value is None:
                    continue
                writer.add_scalar(field, float(value), global_step=step)
        for writer in self._writers.values():
            writer.flush()

    def greedy(self, chunk: int, rows: Sequence[Mapping[str, Any]]) -> None:
        """`on_greedy(chunk, rows)` of `train.run`: each greedy.csv row's rates as
        `greedy/<name>` scalars, in the seed's directory, env steps as the step."""
        from nddqn_jax.greedy import GOALS_RATE_FIELDS, RATE_FIELDS

        for row in rows:
            step = int(row["env_steps"])
            writer = self._writer(int(row["seed"]), step)
            for field in RATE_FIELDS + tuple(f for f in GOALS_RATE_FIELDS if f in row):
                writer.add_scalar(f"greedy/{field}", float(row[field]), global_step=step)
        for writer in self._writers.values():
            writer.flush()

    def close(self) -> None:
        for writer in self._writers.values():
            writer.close()
        self._writers.clear()

    def __enter__(self) -> ChunkScalars:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@contextlib.contextmanager
def chunk_logger(run_dir: str | os.PathLike, enabled: bool = True) -> Iterator[ChunkScalars | None]:
    """`with chunk_logger(out, args.tensorboard) as on_chunk: train.run(..., on_chunk=on_chunk)`.

    Yields None when not `enabled` (then nothing is imported or written).
    """
    if not enabled:
        yield None
        return
    with ChunkScalars(run_dir) as logger:
        yield logger


# -- reading --------------------------------------------------------------------------


def _records(path: Path) -> Iterator[bytes]:
    """The records of one TFRecord file (event file), CRC-checked."""
    from tensorboardX.crc32c import crc32c

    def masked(data: bytes) -> int:
        crc = crc32c(data)
        return (((crc >> 15) | (crc << 17)) + 0xA282EAD8) & 0xFFFFFFFF

    data = path.read_bytes()
    offset = 0
    while offset + 12 <= len(data):
        header = data[offset : offset + 8]
        (length,) = struct.unpack("<Q", header)
        (length_crc,) = struct.unpack("<I", data[offset + 8 : offset + 12])
        if masked(header) != length_crc:
            raise ValueError(f"{path}: bad record length CRC at byte {offset}")
        start = offset + 12
        end = start + length
        if end + 4 > len(data):
            break  # a record still being written
        body = data[start:end]
        (body_crc,) = struct.unpack("<I", data[end : end + 4])
        if masked(body) != body_crc:
            raise ValueError(f"{path}: bad record CRC at byte {offset}")
        yield body
        offset = end + 4


def read_scalars(path: str | os.PathLike) -> dict[str, list[tuple[int, float]]]:
    """`tag -> [(step, value), ...]` of the event files in `path` (a directory, or one
    file), in file order then write order, with TensorBoard's purge rule applied: a
    session start at step s drops the earlier points at steps >= s."""
    from tensorboardX.proto import event_pb2

    path = Path(path)
    files = [path] if path.is_file() else sorted(path.glob("events.out.tfevents.*"))
    out: dict[str, list[tuple[int, float]]] = {}
    for file in files:
        for record in _records(file):
            event = event_pb2.Event.FromString(record)
            if event.HasField("session_log") and event.session_log.status == 1:  # START
                for tag, points in out.items():
                    out[tag] = [p for p in points if p[0] < event.step]
            if not event.HasField("summary"):
                continue
            for value in event.summary.value:
                if value.HasField("simple_value"):
                    number = float(value.simple_value)
                elif value.HasField("tensor") and value.tensor.float_val:
                    number = float(value.tensor.float_val[0])
                elif value.HasField("tensor") and value.tensor.double_val:
                    number = float(value.tensor.double_val[0])
                else:
                    continue
                out.setdefault(value.tag, []).append((int(event.step), number))
    return out


def read_run(run_dir: str | os.PathLike) -> dict[int, dict[str, list[tuple[int, float]]]]:
    """`seed -> read_scalars(<run_dir>/tensorboard/seed_<seed>)` for every seed written."""
    base = Path(run_dir) / SUBDIR
    found = {}
    for child in sorted(base.glob("seed_*")):
        suffix = child.name.removeprefix("seed_")
        if child.is_dir() and suffix.isdigit():
            found[int(suffix)] = read_scalars(child)
    return found


def same_value(a: float, b: float) -> bool:
    """`a == b` with NaN equal to NaN (for comparing scalars with metrics.csv)."""
    return (math.isnan(a) and math.isnan(b)) or a == b
