"""`fleet_paths.npz`: the recorded robot paths of a fleet evaluation (`experiments.fleet`).

The fleet's counterpart of a single-robot run's `eval_paths.npz`. It holds the first
`RECORDED` fleet episodes of every seed of one policy (the fleet-trained one; in a run
that only evaluates a baseline, the baseline), as `experiments.fleet_eval` drove them:

- `poses [S, T+1, E, K, 3]` f32: row 0 the starts, row t each robot's pose (x, y,
  heading) after step t of its first episode, NaN after that episode's end;
- `outcome [S, E, K]` i8: each robot's first episode's `envs.outcomes.Outcome`;
- `end_step [S, E, K]` i32: the step it ended at (0: unfinished);
- `robot_collision [S, E, K]` bool: ended by touching another robot (not the scene);
- `seeds [S]` i32: the policy's seeds;
- `policy`, `env`, `env_overrides` (strings): the policy's name, the fleet env and its
  overrides (JSON), which rebuild the evaluation's fleet.

T + 1 is the longest recorded episode's length (rows after every robot's end are
dropped). `experiments.fleet_figures` draws the paths (`fleet_paths.png`) and
`python -m experiments.replay` animates them.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

FILE = "fleet_paths.npz"
FIGURE = "fleet_paths.png"
RECORDED = 4  # fleet episodes recorded per seed (the first ones)
KEYS = ("poses", "outcome", "end_step", "robot_collision", "seeds")


def trim(poses: np.ndarray) -> np.ndarray:
    """`poses [S, T+1, E, K, 3]` without the trailing time rows that are NaN for every
    seed, episode and robot (the start row always stays)."""
    poses = np.asarray(poses, np.float32)
    finite = np.any(np.isfinite(poses), axis=(0, 2, 3, 4))
    last = int(np.flatnonzero(finite)[-1]) if finite.any() else 0
    return poses[:, : last + 1]


def write(
    out: Path,
    episodes: list[dict[str, np.ndarray]],
    seeds: list[int],
    policy: str,
    env: str,
    env_overrides: dict[str, Any],
) -> Path:
    """Write `out / FILE` from each seed's recorded `FleetEpisodes` fields (`poses
    [T+1, E, K, 3]`, and `outcome`, `end_step`, `robot_collision` `[N, K]`, of which the
    first E fleet episodes are kept); returns the file."""
    if not episodes or any(ep.get("poses") is None for ep in episodes):
        raise ValueError("fleet paths: every seed's episodes need their recorded poses")
    count = np.asarray(episodes[0]["poses"]).shape[1]
    poses = trim(np.stack([np.asarray(ep["poses"]) for ep in episodes]))

    def field(name, dtype):
        return np.stack([np.asarray(ep[name])[:count] for ep in episodes]).astype(dtype)

    path = Path(out) / FILE
    np.savez_compressed(
        path,
        poses=poses,
        outcome=field("outcome", np.int8),
        end_step=field("end_step", np.int32),
        robot_collision=field("robot_collision", bool),
        seeds=np.asarray(seeds, np.int32),
        policy=np.asarray(policy),
        env=np.asarray(env),
        env_overrides=np.asarray(json.dumps(env_overrides, sort_keys=True)),
    )
    return path


def read(path: Path) -> dict[str, Any]:
    """`FILE` (or the file at `path`) as a dict: the arrays of the module docstring,
    `policy` and `env` as str, `env_overrides` as a dict. FileNotFoundError or a
    one-line ValueError when it is missing or not a fleet paths file."""
    path = Path(path)
    if path.is_dir():
        path = path / FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing (python -m experiments.fleet writes it)")
    with np.load(path) as data:
        missing = [k for k in (*KEYS, "policy", "env", "env_overrides") if k not in data]
        if missing:
            raise ValueError(f"{path} is not a fleet paths file (it lacks {', '.join(missing)})")
        paths: dict[str, Any] = {k: np.asarray(data[k]) for k in KEYS}
        paths["policy"], paths["env"] = str(data["policy"]), str(data["env"])
        paths["env_overrides"] = json.loads(str(data["env_overrides"]))
    return paths


def make_env(paths: dict[str, Any]):
    """The fleet env the recorded episodes were driven in (`read`'s `env`, overrides)."""
    import envs

    return envs.make(paths["env"], **paths["env_overrides"])


def robot_track(poses: np.ndarray, robot: int) -> np.ndarray:
    """`[T'+1, 3]` poses of one robot of one episode (`poses [T+1, K, 3]`): its start,
    then after each step of its first episode (the NaN rows after its end dropped)."""
    track = np.asarray(poses[:, robot], dtype=float)
    return track[np.all(np.isfinite(track), axis=1)]
