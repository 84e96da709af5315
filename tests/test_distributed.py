"""Multi-process training (`jax.distributed`, gloo on CPU) equals one process.

Two processes on localhost, one CPU device each, train a tiny run, are stopped by a
SIGINT to one of them, and resume it. Their gathered parameters must agree with each
other and with one process that holds two host devices and trains without a break,
bit for bit: both compile the same SPMD program for a two-device mesh, and the seeds
never exchange data.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from nddqn_jax.logs import read_csv
from tests.test_train import CHUNK_STEPS, SMALL, _comparable

REPO = Path(__file__).resolve().parents[1]
TIMEOUT_S = 240


def _has_gloo() -> bool:
    from jax._src.lib import _jax

    return hasattr(_jax, "make_gloo_tcp_collectives")


# argv: out_dir params.npz [process_id]. With a process id it joins a 2-process run
# (coordinator $NDDQN_COORDINATOR) of 3 chunks that a SIGINT to process 1 alone stops
# after chunk 2, then resumes it; without, it trains 3 chunks on 2 host devices.
SCRIPT = """
import os
import signal
import sys
import numpy as np
from nddqn_jax import runtime
several = len(sys.argv) > 3
if several:
    runtime.init_distributed(num_processes=2, process_id=int(sys.argv[3]), timeout_s=60)
runtime.enable_compilation_cache()
import jax
import envs
from nddqn_jax import train
from nddqn_jax.agents import dqn
assert jax.device_count() == 2, jax.devices()
assert jax.local_device_count() == (1 if several else 2), jax.local_devices()
agent = dqn.make_train(dqn.preset("nddqn", **{small}), envs.make("grid10"))
def run(resume=False, on_chunk=None):
    config = train.RunConfig(total_env_steps=3 * {chunk_steps}, num_seeds=2,
                             checkpoint_every=2, success_window=10, stop_at_threshold=False)
    return train.run(agent, config, sys.argv[1], resume=resume, progress=False,
                     on_chunk=on_chunk)
def interrupt(chunk, rows):
    if chunk == 2 and jax.process_index() == 1:
        os.kill(os.getpid(), signal.SIGINT)
if several:
    try:
        run(on_chunk=interrupt)
        sys.exit("not interrupted")
    except train.TrainingInterrupted as err:
        print("interrupted:", err, flush=True)
result = run(resume=several)
leaves = jax.tree_util.tree_leaves(result.state.params)
np.savez(sys.argv[2], *[np.asarray(leaf) for leaf in leaves])
"""


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _start(tmp_path, name, devices, process_id=None, port=None):
    script = SCRIPT.format(small=repr(SMALL), chunk_steps=CHUNK_STEPS)
    env = dict(
        os.environ,
        PYTHONPATH=str(REPO),
        XLA_FLAGS=f"--xla_force_host_platform_device_count={devices}",
    )
    args = [sys.executable, "-c", script, str(tmp_path / name), str(tmp_path / f"{name}.npz")]
    if process_id is not None:
        env["NDDQN_COORDINATOR"] = f"127.0.0.1:{port}"
        args.append(str(process_id))
    with (tmp_path / f"{name}.log").open("w") as log:  # the child keeps its own handle
        return subprocess.Popen(args, env=env, stdout=log, stderr=subprocess.STDOUT)


def _wait_all(procs):
    """Wait for every process; kill them all if one fails or time runs out."""
    deadline = time.monotonic() + TIMEOUT_S
    try:
        while any(p.poll() is None for p in procs):
            if any(p.poll() not in (None, 0) for p in procs) or time.monotonic() > deadline:
                break
            time.sleep(0.1)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    return [p.returncode for p in procs]


def _params(path):
    with np.load(path) as data:
        return [data[f"arr_{i}"] for i in range(len(data.files))]


@pytest.mark.skipif(not _has_gloo(), reason="this jaxlib has no gloo CPU collectives")
@pytest.mark.slow
def test_two_processes_match_one_process_with_two_devices(tmp_path):
    port = _free_port()
    names = ["proc0", "proc1", "single"]
    procs = [
        _start(tmp_path, "proc0", 1, process_id=0, port=port),
        _start(tmp_path, "proc1", 1, process_id=1, port=port),
        _start(tmp_path, "single", 2),
    ]
    codes = _wait_all(procs)
    logs = {n: (tmp_path / f"{n}.log").read_text()[-2000:] for n in names}
    assert codes == [0, 0, 0], "\n".join(f"{n}: {logs[n]}" for n in names)
    # Process 0 stopped at the same chunk as process 1, which got the signal.
    assert "stopped by a signal to another process after chunk 2" in logs["proc0"]
    assert "stopped by SIGINT after chunk 2" in logs["proc1"]

    proc0, proc1, single = (_params(tmp_path / f"{n}.npz") for n in names)
    assert len(proc0) == len(single) == len(proc1) > 0
    for a, b, c in zip(proc0, proc1, single, strict=True):
        np.testing.assert_array_equal(a, b)  # both processes gathered the same state
        np.testing.assert_array_equal(a, c)  # ... and it is the one-process result
    # The two seeds differ, so the comparison is not trivially between equal halves.
    assert not np.array_equal(single[0][0], single[0][1])
    # Only process 0 wrote files, and its logs are the one-process logs.
    assert not (tmp_path / "proc1").exists()
    metrics = [_comparable(read_csv(tmp_path / n / "metrics.csv")) for n in ("proc0", "single")]
    assert metrics[0] == metrics[1] and len(metrics[0]) == 3 * 2  # chunks x seeds
    assert read_csv(tmp_path / "proc0" / "episodes.csv") == read_csv(
        tmp_path / "single" / "episodes.csv"
    )
    assert sorted(p.name for p in (tmp_path / "proc0" / "checkpoints").iterdir()) == sorted(
        p.name for p in (tmp_path / "single" / "checkpoints").iterdir()
    )
