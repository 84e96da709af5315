"""The pages' code and stated shapes hold for the policy the default experiment makes.

docs/deployment.md's ```python blocks run, as written, on a policy file with the
observation layout of `python -m experiments.e1` (its robot options filled in as the
CLI fills them; the weights are random: nothing is trained), and every `obs [N, O]`
that README.md, docs/usage.md and docs/deployment.md state is that policy's size. So a
default that changes (more rays, another range frame) cannot leave a page stale.
docs/usage.md's ```python blocks (moved there from the README, whose blocks CI runs)
run too.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from experiments import common, config, robot_options
from experiments import export as export_cli
from experiments.defaults import E1
from nddqn_jax.export import Policy

REPO = Path(__file__).resolve().parents[1]
PAGES = ("README.md", "docs/usage.md", "docs/deployment.md")
RUN = Path("runs/e1/demo")  # where docs/deployment.md's commands write the policy


def default_policy() -> Policy:
    """A random policy with the observation and actions of e1's default run."""
    args = config.from_args(E1, common.build_parser(E1, "").parse_args([]))
    overrides = robot_options.env_overrides(args, args.env)
    robot = export_cli.run_robot({"env": args.env, "env_overrides": overrides})
    meta = export_cli.policy_metadata(robot, algo=args.algo)
    rng = np.random.default_rng(0)
    sizes = (meta["observation"]["size"], 32, len(meta["actions"]))
    layers = [
        (rng.normal(size=(n_in, n_out)).astype(np.float32), np.zeros(n_out, np.float32))
        for n_in, n_out in zip(sizes[:-1], sizes[1:], strict=True)
    ]
    return Policy(layers, "relu", meta)


@pytest.fixture(scope="module")
def policy() -> Policy:
    return default_policy()


def python_blocks(page: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", (REPO / page).read_text(), flags=re.S)


def test_the_default_policy_has_17_rays(policy):
    # What the pages say; if the default changes, change the pages with it.
    assert len(policy.metadata["observation"]["sensor_angles_rad"]) == 17
    assert policy.observation_size == 22


@pytest.mark.parametrize("page", PAGES)
def test_the_stated_input_shape_is_the_default_policys(page, policy):
    text = " ".join((REPO / page).read_text().split())
    stated = re.findall(r"obs \[N, (\d+)\]", text)
    assert stated, f"{page} states no `obs [N, O]`"
    assert {int(size) for size in stated} == {policy.observation_size}


def test_deployment_code_runs_on_the_default_policy(policy, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    RUN.mkdir(parents=True)
    policy.save_npz(RUN / "policy.npz")
    blocks = python_blocks("docs/deployment.md")
    assert len(blocks) >= 2
    ran = 0
    for block in blocks:
        if "rclpy" in block:  # the ROS 2 node: needs ROS
            continue
        if "onnxruntime" in block:
            pytest.importorskip("onnx")
            pytest.importorskip("onnxruntime")
            policy.save_onnx(RUN / "policy.onnx")
        namespace: dict = {}
        exec(compile(block, "docs/deployment.md", "exec"), namespace)
        assert 0 <= int(np.asarray(namespace["action"]).reshape(-1)[0]) < policy.num_actions
        ran += 1
    assert ran == 2  # the numpy reader and onnxruntime alone


@pytest.mark.parametrize("index", range(len(python_blocks("docs/usage.md"))))
def test_usage_code_runs(index, tmp_path, monkeypatch):
    block = python_blocks("docs/usage.md")[index]
    if "envs.gym" in block:
        pytest.importorskip("gymnasium")
    monkeypatch.chdir(tmp_path)
    exec(compile(block, "docs/usage.md", "exec"), {})
