"""Policies for robots: a trained network as an ONNX model or a numpy `.npz`, without JAX.

`python -m experiments.export RUN_DIR --format onnx|npz --out FILE` writes a run's
greedy policy (see docs/deployment.md); this module is what runs it. It imports
numpy and the standard library only, never JAX, so a robot's computer needs neither
JAX nor this repository's training code::

    from nddqn_jax.export import load_policy

    policy = load_policy("policy.npz")        # or "policy.onnx" (needs onnxruntime)
    obs = policy.observation(ranges_m, target_distance_m, bearing_rad, last_v, last_omega)
    action = policy.act(obs)                   # int, an index into the action table
    v, omega = policy.command(action)          # m/s, rad/s (REP-103: left turn is +)

The network is a plain MLP: `activation(x @ w + b)` for every layer but the last,
which is linear; its input is the observation exactly as the envs build it
(`envs/robot.py` `observation`, docs/observation.md): the network itself normalises
nothing, the scaling (ranges / `max_range`, distance / `distance_scale`, previous
`v / speed` and `ω / max|ω|`) is part of building the observation and is recorded in
the metadata (`metadata["observation"]`), which `Policy.observation` follows.
Outputs: the Q-values of the DQN family, or PPO's policy logits (`metadata["output"]`
says which); the greedy action is their argmax, the first index on a tie (as
`jnp.argmax`).

Files:

- `.npz`: `layer{i}_w [in, out] f32`, `layer{i}_b [out] f32` for each layer and
  `metadata`, a 0-d unicode array holding the JSON metadata (so
  `numpy.load(path, allow_pickle=False)` opens it; no pickles).
- `.onnx` (`to_onnx`, needs the `onnx` package to write, `onnxruntime` to run): input
  `obs [N, O] f32`; outputs `q_values` (or `logits`) `[N, A] f32` and `action [N] i64`
  (ArgMax); `Gemm` + activation nodes, opset 17, IR version 8 (onnxruntime >= 1.10).
  Every top-level key of the metadata is a `metadata_props` entry whose value is
  JSON (`observation`, `actions`, `network`, `source`, ...).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from nddqn_jax import scan_motion
from nddqn_jax import shield as shield_layer

FORMAT_NAME = "nddqn-jax-policy"
FORMAT_VERSION = 1
ONNX_OPSET = 17
ONNX_IR_VERSION = 8
INPUT_NAME = "obs"
ACTION_OUTPUT = "action"
# What the network's output is, by algorithm family: the ONNX output's name too.
OUTPUT_NAMES = ("q_values", "logits")


def _sigmoid(x):
    return (1.0 / (1.0 + np.exp(-x))).astype(np.float32)


_GELU_C = np.float32(math.sqrt(2.0 / math.pi))


def _gelu(x):
    # jax.nn.gelu's default (approximate=True): the tanh approximation.
    inner = _GELU_C * (x + np.float32(0.044715) * x * x * x)
    return (np.float32(0.5) * x * (np.float32(1) + np.tanh(inner))).astype(np.float32)


# The activations of `nddqn_jax.networks.ACTIVATIONS`, in numpy.
ACTIVATIONS = {
    "relu": lambda x: np.maximum(x, np.float32(0)),
    "tanh": np.tanh,
    "elu": lambda x: np.where(x > 0, x, np.expm1(np.minimum(x, 0))).astype(np.float32),
    "gelu": _gelu,
    "silu": lambda x: (x * _sigmoid(x)).astype(np.float32),
}


class PolicyError(ValueError):
    """A policy file that cannot be read or used; the message says why."""


class Policy:
    """A greedy MLP policy in numpy: `q_values(obs)`, `act(obs)`, `command(action)`.

    Args:
      layers: `(w [in, out], b [out])` per layer, float32.
      activation: a key of `ACTIVATIONS` (after every layer but the last).
      metadata: the JSON-ready metadata (observation layout, action table, source).
    """

    def __init__(
        self,
        layers: Sequence[tuple[np.ndarray, np.ndarray]],
        activation: str,
        metadata: Mapping[str, Any],
    ):
        if not layers:
            raise PolicyError("a policy needs at least one layer")
        if activation not in ACTIVATIONS:
            raise PolicyError(
                f"activation must be one of {sorted(ACTIVATIONS)}, got {activation!r}"
            )
        checked = []
        size = None
        for i, (w, b) in enumerate(layers):
            w = np.ascontiguousarray(w, dtype=np.float32)
            b = np.ascontiguousarray(b, dtype=np.float32)
            if w.ndim != 2 or b.shape != (w.shape[1],):
                raise PolicyError(
                    f"layer {i}: w must be [in, out] and b [out], got {w.shape}, {b.shape}"
                )
            if size is not None and w.shape[0] != size:
                raise PolicyError(
                    f"layer {i} takes {w.shape[0]} inputs, layer {i - 1} gives {size}"
                )
            size = w.shape[1]
            checked.append((w, b))
        self.layers: tuple[tuple[np.ndarray, np.ndarray], ...] = tuple(checked)
        self.activation = activation
        meta = json.loads(json.dumps(dict(metadata)))
        self.metadata: dict[str, Any] = {
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            **meta,
        }
        self.metadata["network"] = {**meta.get("network", {}), **self._network()}
        self._check_metadata()
        self.shield_tables = _shield_tables(self.metadata)
        self._scan_memory = None  # a tracking safety layer's previous scan (`act`)

    def _check_metadata(self) -> None:
        obs = self.metadata.get("observation", {})
        if "size" in obs and obs["size"] != self.observation_size:
            raise PolicyError(
                f"the metadata describes {obs['size']} observation entries, the network "
                f"takes {self.observation_size}"
            )
        actions = self.metadata.get("actions")
        if actions is not None and len(actions) != self.num_actions:
            raise PolicyError(
                f"the metadata lists {len(actions)} actions, the network has "
                f"{self.num_actions} outputs"
            )

    # -- the network -------------------------------------------------------------

    @property
    def observation_size(self) -> int:
        return int(self.layers[0][0].shape[0])

    @property
    def num_actions(self) -> int:
        return int(self.layers[-1][0].shape[1])

    @property
    def output_name(self) -> str:
        """The output's name: "q_values" (DQN family) or "logits" (PPO)."""
        return str(self.metadata.get("output", "q_values"))

    @property
    def hidden_sizes(self) -> tuple[int, ...]:
        return tuple(int(w.shape[1]) for w, _ in self.layers[:-1])

    @property
    def num_params(self) -> int:
        return sum(w.size + b.size for w, b in self.layers)

    def _input(self, obs) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32)
        if x.ndim < 1 or x.shape[-1] != self.observation_size:
            raise PolicyError(f"obs must have shape [..., {self.observation_size}], got {x.shape}")
        return x

    def q_values(self, obs) -> np.ndarray:
        """`obs [..., O]` -> `[..., A]` float32: Q-values, or PPO's logits."""
        x = self._input(obs)
        act = ACTIVATIONS[self.activation]
        for w, b in self.layers[:-1]:
            x = act(x @ w + b)
        w, b = self.layers[-1]
        return (x @ w + b).astype(np.float32, copy=False)

    logits = q_values

    def act(self, obs):
        """The greedy action: `obs [O]` -> int, `obs [N, O]` -> `[N]` int64. With a
        safety layer (`metadata["shield"]`, `nddqn_jax.shield`) the greedy action among
        those it allows. A tracking layer (`track`) remembers this call's scan and action
        for the next call: call `reset()` when an episode starts (a call with another
        batch shape starts afresh too)."""
        x = self._input(obs)
        q = self.q_values(x)
        tables = self.shield_tables
        if tables is None:
            action = np.argmax(q, axis=-1)
        elif tables.track:
            memory = self._scan_memory
            if memory is None or memory.action.shape != x.shape[:-1]:
                memory = scan_motion.empty_memory(x.shape[:-1], tables.num_sensors)
            action, _ = shield_layer.shielded_action(q, x, tables, np, memory)
            self._scan_memory = shield_layer.remember(x, action, tables)
        else:
            action, _ = shield_layer.shielded_action(q, x, tables)
        action = np.asarray(action).astype(np.int64)
        return int(action) if action.ndim == 0 else action

    def reset(self) -> None:
        """Forget a tracking safety layer's previous scan (a new episode starts)."""
        self._scan_memory = None

    __call__ = act

    # -- what the numbers mean --------------------------------------------------------

    @property
    def action_table(self) -> np.ndarray:
        """`[A, 2]` float32: `(v m/s, ω rad/s)` of each action index."""
        return np.asarray([(a["v"], a["omega"]) for a in self.metadata["actions"]], np.float32)

    def command(self, action) -> tuple[float, float]:
        """`(v, ω)` in m/s and rad/s of one action index (e.g. for a ROS Twist:
        `linear.x = v`, `angular.z = ω`); held for `metadata["robot"]["action_duration"]` s."""
        index = int(action)
        if not 0 <= index < self.num_actions:
            raise PolicyError(f"action must be in [0, {self.num_actions}), got {action!r}")
        entry = self.metadata["actions"][index]
        return float(entry["v"]), float(entry["omega"])

    def observation(
        self,
        ranges,
        target_distance,
        target_bearing,
        last_v: float = 0.0,
        last_omega: float = 0.0,
        previous_ranges=None,
        pose=None,
    ) -> np.ndarray:
        """The observation vector `[O]` float32, built as the envs build it.

        Args:
          ranges: `[S]` measured ranges in metres, one per sensor angle of
            `metadata["observation"]["sensor_angles_rad"]`, in that order (radians
            from the heading, counter-clockwise positive); a beam with no return
            reads `max_range` (inf and NaN are treated so). A policy trained with
            `k = metadata["observation"]["range_frames"] > 1` frames takes `[k, S]`
            (or `k S` values): the current scan first, then those of the `k - 1`
            previous steps, newest first (at an episode's start, the first scan
            repeated).
          target_distance: metres from the robot's centre to the current target.
          target_bearing: radians, the target's direction minus the heading
            (positive when the target is to the left).
          last_v, last_omega: the previous command (m/s, rad/s); 0, 0 at the start.
          previous_ranges: `[S]` metres, the scan of the previous step, needed (and
            only accepted) when `metadata["observation"]["range_rate"]` is true; at
            an episode's start pass the current scan again (the rates are then 0).
          pose: `(x, y, heading)` (metres, metres, radians) in the scene's frame, needed
            (and only accepted) when `metadata["observation"]["observe_pose"]` is true.
        """
        spec = self.metadata["observation"]
        max_range = float(spec["max_range"])
        r = np.asarray(ranges, dtype=np.float64).reshape(-1)
        frames = int(spec.get("range_frames", 1))
        count = frames * len(spec["sensor_angles_rad"])
        if r.size != count:
            per = f"{frames} frames " if frames > 1 else ""
            raise PolicyError(
                f"expected {count} ranges ({per}at {spec['sensor_angles_rad']} rad), got {r.size}"
            )
        r = np.where(np.isfinite(r), r, max_range)
        scaled = np.clip(r / max_range, 0.0, 1.0)
        rates = self._range_rates(scaled[: len(spec["sensor_angles_rad"])], previous_ranges)
        bearing = float(target_bearing)
        target = [float(target_distance) / float(spec["distance_scale"])]
        target += [math.sin(bearing), math.cos(bearing)]
        speeds = [float(last_v) / float(spec["speed_scale"])]
        speeds += [float(last_omega) / float(spec["omega_scale"])]
        obs = np.concatenate([scaled, rates, target, speeds, self._own_pose(pose)])
        return obs.astype(np.float32)

    def _wants(self, flag: str, value, given: str, missing: str) -> bool:
        """Whether the metadata's observation sets `flag`; PolicyError(`given`) when
        `value` is passed to a policy without it, PolicyError(`missing`) when not to one
        with it."""
        wants = bool(self.metadata["observation"].get(flag, False))
        if wants == (value is None):
            raise PolicyError(missing if wants else given)
        return wants

    def _own_pose(self, pose) -> np.ndarray:
        """`[4]` pose entries (module `envs.robot`'s observation layout); empty for a
        policy that observes no pose."""
        given = "pose given, but this policy does not observe its pose"
        missing = "this policy observes its own pose: pass pose=(x, y, heading)"
        if not self._wants("observe_pose", pose, given, missing):
            return np.zeros(0)
        x, y, heading = (float(v) for v in np.asarray(pose, dtype=np.float64).reshape(3))
        scale = float(self.metadata["observation"]["distance_scale"])
        return np.asarray([x / scale, y / scale, math.sin(heading), math.cos(heading)])

    def _range_rates(self, current: np.ndarray, previous_ranges) -> np.ndarray:
        """`[M]`: the current scan's scaled entries minus the previous scan's (module
        `envs.robot`'s observation layout); empty without the range rate."""
        given = "previous_ranges given, but this policy takes no range rates"
        missing = (
            "this policy takes range rates: pass previous_ranges (the last step's scan; "
            "the current one at an episode's start)"
        )
        if not self._wants("range_rate", previous_ranges, given, missing):
            return np.zeros(0)
        spec = self.metadata["observation"]
        max_range = float(spec["max_range"])
        p = np.asarray(previous_ranges, dtype=np.float64).reshape(-1)
        if p.size != current.size:
            raise PolicyError(f"expected {current.size} previous_ranges, got {p.size}")
        p = np.where(np.isfinite(p), p, max_range)
        return current - np.clip(p / max_range, 0.0, 1.0)

    # -- files ---------------------------------------------------------------------

    def save_npz(self, path: str | os.PathLike) -> Path:
        """Write the `.npz` form (module docstring); returns the path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {}
        for i, (w, b) in enumerate(self.layers):
            arrays[f"layer{i}_w"] = w
            arrays[f"layer{i}_b"] = b
        arrays["metadata"] = np.array(json.dumps(self.metadata))
        with path.open("wb") as f:
            np.savez(f, **arrays)
        return path

    def save_onnx(self, path: str | os.PathLike) -> Path:
        """Write the `.onnx` form (needs the `onnx` package); returns the path."""
        import onnx

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        onnx.save_model(to_onnx(self), str(path))
        return path

    def _network(self) -> dict[str, Any]:
        return {
            "activation": self.activation,
            "sizes": [self.observation_size, *self.hidden_sizes, self.num_actions],
            "num_params": int(self.num_params),
            "input": INPUT_NAME,
            "outputs": [self.output_name, ACTION_OUTPUT],
        }

    def __repr__(self) -> str:
        sizes = "-".join(map(str, [self.observation_size, *self.hidden_sizes, self.num_actions]))
        return f"Policy({sizes} {self.activation}, output {self.output_name})"


def to_onnx(policy: Policy):
    """The policy as an `onnx.ModelProto` (module docstring), checked by `onnx.checker`.
    PolicyError for a tracking safety layer, which needs a memory a graph lacks."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    if policy.shield_tables is not None and policy.shield_tables.track:
        raise PolicyError(
            "a tracking safety layer (shield track=1) keeps the previous scan between "
            "calls, which an ONNX graph cannot; export to .npz (numpy) instead"
        )

    nodes, inits = [], []
    x = INPUT_NAME
    count = len(policy.layers)
    out_name = policy.output_name
    for i, (w, b) in enumerate(policy.layers):
        inits.append(numpy_helper.from_array(w, f"layer{i}_w"))
        inits.append(numpy_helper.from_array(b, f"layer{i}_b"))
        last = i == count - 1
        y = out_name if last else f"dense{i}"
        nodes.append(
            helper.make_node("Gemm", [x, f"layer{i}_w", f"layer{i}_b"], [y], name=f"gemm{i}")
        )
        if not last:
            x = _onnx_activation(nodes, inits, policy.activation, y, f"hidden{i}", i)
    if policy.shield_tables is None:
        nodes.append(
            helper.make_node(
                "ArgMax", [out_name], [ACTION_OUTPUT], axis=1, keepdims=0, name="argmax"
            )
        )
    else:
        shield_nodes, shield_inits = shield_layer.onnx_nodes(
            policy.shield_tables, INPUT_NAME, out_name, ACTION_OUTPUT
        )
        nodes += shield_nodes
        inits += shield_inits
    obs_size, num_actions = policy.observation_size, policy.num_actions
    graph = helper.make_graph(
        nodes,
        "nddqn_policy",
        [helper.make_tensor_value_info(INPUT_NAME, TensorProto.FLOAT, ["N", obs_size])],
        [
            helper.make_tensor_value_info(out_name, TensorProto.FLOAT, ["N", num_actions]),
            helper.make_tensor_value_info(ACTION_OUTPUT, TensorProto.INT64, ["N"]),
        ],
        initializer=inits,
    )
    model = helper.make_model(
        graph,
        producer_name="nddqn-jax",
        opset_imports=[helper.make_opsetid("", ONNX_OPSET)],
        doc_string=(
            f"Greedy {policy.metadata.get('source', {}).get('label', 'nddqn-jax')} policy: "
            f"obs [N, {obs_size}] f32 -> {out_name} [N, {num_actions}] f32, action [N] i64 "
            "(argmax). The observation layout and the action table are JSON in "
            "metadata_props 'observation' and 'actions'."
        ),
    )
    model.ir_version = ONNX_IR_VERSION
    helper.set_model_props(
        model, {key: json.dumps(value) for key, value in policy.metadata.items()}
    )
    onnx.checker.check_model(model)
    return model


def _shield_tables(metadata: Mapping[str, Any]):
    """The safety layer's tables of a policy whose metadata has a "shield" entry (the
    `ShieldConfig` fields), else None."""
    spec = metadata.get("shield")
    if spec is None:
        return None
    try:
        config = shield_layer.ShieldConfig(**spec)
        robot = shield_layer.description_from_metadata(dict(metadata))
    except (KeyError, TypeError, ValueError) as err:
        raise PolicyError(f"the metadata's shield entry is not usable: {err}") from err
    return shield_layer.make_tables(robot, config)


def _onnx_activation(nodes, inits, activation: str, x: str, y: str, i: int) -> str:
    from onnx import helper, numpy_helper

    if activation == "relu":
        nodes.append(helper.make_node("Relu", [x], [y], name=f"relu{i}"))
    elif activation == "tanh":
        nodes.append(helper.make_node("Tanh", [x], [y], name=f"tanh{i}"))
    elif activation == "elu":
        nodes.append(helper.make_node("Elu", [x], [y], alpha=1.0, name=f"elu{i}"))
    elif activation == "silu":
        nodes.append(helper.make_node("Sigmoid", [x], [f"{y}_sig"], name=f"sigmoid{i}"))
        nodes.append(helper.make_node("Mul", [x, f"{y}_sig"], [y], name=f"silu{i}"))
    elif activation == "gelu":
        # 0.5 x (1 + tanh(sqrt(2/pi) (x + 0.044715 x^3))): Gelu(approximate="tanh") is
        # opset 20, newer than many robots' onnxruntime.
        consts = {"c": float(_GELU_C), "k": 0.044715, "half": 0.5, "one": 1.0}
        for name, value in consts.items():
            inits.append(numpy_helper.from_array(np.asarray(value, np.float32), f"gelu{i}_{name}"))
        p = f"gelu{i}_"
        nodes += [
            helper.make_node("Mul", [x, x], [p + "x2"]),
            helper.make_node("Mul", [p + "x2", x], [p + "x3"]),
            helper.make_node("Mul", [p + "x3", p + "k"], [p + "kx3"]),
            helper.make_node("Add", [x, p + "kx3"], [p + "sum"]),
            helper.make_node("Mul", [p + "sum", p + "c"], [p + "inner"]),
            helper.make_node("Tanh", [p + "inner"], [p + "tanh"]),
            helper.make_node("Add", [p + "tanh", p + "one"], [p + "onep"]),
            helper.make_node("Mul", [x, p + "onep"], [p + "xt"]),
            helper.make_node("Mul", [p + "xt", p + "half"], [y]),
        ]
    else:  # pragma: no cover (Policy validates the name)
        raise PolicyError(f"no ONNX form for activation {activation!r}")
    return y


class OnnxPolicy(Policy):
    """A `.onnx` policy run by onnxruntime; the same interface as `Policy`.

    `q_values` and `act` call the ONNX session (the weights are not read into numpy);
    `observation` and `command` read the model's metadata.
    """

    def __init__(self, path: str | os.PathLike):
        try:
            import onnxruntime
        except ImportError as err:
            raise PolicyError(
                f"{path}: running an ONNX policy needs onnxruntime (pip install onnxruntime), "
                "or export the npz form for numpy"
            ) from err
        self.path = Path(path)
        self.session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        props = self.session.get_modelmeta().custom_metadata_map
        self.metadata = {key: json.loads(value) for key, value in props.items()}
        network = self.metadata.get("network", {})
        if not network.get("sizes"):
            raise PolicyError(f"{path} is not an nddqn-jax policy (no 'network' metadata)")
        self.activation = network.get("activation", "relu")
        self._sizes = [int(n) for n in network["sizes"]]
        self.layers = ()
        inputs = self.session.get_inputs()
        self._input_name = inputs[0].name
        self._output_names = [o.name for o in self.session.get_outputs()]
        self._check_metadata()
        self.shield_tables = _shield_tables(self.metadata)  # applied inside the graph

    @property
    def observation_size(self) -> int:
        return self._sizes[0]

    @property
    def num_actions(self) -> int:
        return self._sizes[-1]

    @property
    def hidden_sizes(self) -> tuple[int, ...]:
        return tuple(self._sizes[1:-1])

    @property
    def num_params(self) -> int:
        return int(self.metadata["network"].get("num_params", 0))

    def _run(self, obs):
        x = self._input(obs)
        flat = x.reshape(-1, self.observation_size)
        values, action = self.session.run(self._output_names, {self._input_name: flat})
        return values.reshape(*x.shape[:-1], -1), action.reshape(x.shape[:-1])

    def q_values(self, obs) -> np.ndarray:
        return self._run(obs)[0]

    logits = q_values

    def act(self, obs):
        action = self._run(obs)[1].astype(np.int64)
        return int(action) if action.ndim == 0 else action

    __call__ = act

    def save_onnx(self, path: str | os.PathLike) -> Path:
        """A copy of the model file."""
        import shutil

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(self.path, path)
        return path

    def save_npz(self, path):
        raise PolicyError("an ONNX policy holds no numpy weights; export the npz form from the run")


def load_npz(path: str | os.PathLike) -> Policy:
    """A `Policy` from a `.npz` written by `Policy.save_npz`."""
    path = Path(path)
    if not path.is_file():
        raise PolicyError(f"no policy file at {path}")
    try:
        with np.load(path, allow_pickle=False) as data:
            files = set(data.files)
            if "metadata" not in files:
                raise PolicyError(f"{path} is not an nddqn-jax policy (no metadata entry)")
            metadata = json.loads(str(data["metadata"]))
            layers = []
            while f"layer{len(layers)}_w" in files:
                i = len(layers)
                layers.append((data[f"layer{i}_w"], data[f"layer{i}_b"]))
    except PolicyError:
        raise
    except (OSError, ValueError, KeyError) as err:
        raise PolicyError(f"{path} is not a readable policy file: {err}") from err
    if metadata.get("format") != FORMAT_NAME:
        raise PolicyError(f"{path} is not an nddqn-jax policy (format {metadata.get('format')!r})")
    if int(metadata.get("format_version", 0)) > FORMAT_VERSION:
        raise PolicyError(
            f"{path}: policy format version {metadata['format_version']} is newer than this "
            f"reader ({FORMAT_VERSION})"
        )
    activation = metadata.get("network", {}).get("activation", "relu")
    return Policy(layers, activation, metadata)


def load_policy(path: str | os.PathLike) -> Policy:
    """`.npz` -> numpy `Policy`; `.onnx` -> `OnnxPolicy` (onnxruntime)."""
    path = Path(path)
    if path.suffix == ".onnx":
        if not path.is_file():
            raise PolicyError(f"no policy file at {path}")
        return OnnxPolicy(path)
    return load_npz(path)
