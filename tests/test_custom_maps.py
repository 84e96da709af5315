"""envs/map_files.py: user maps from text and PNG files, their validation, env grid-file."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import envs  # noqa: E402
from envs import map_files, maps  # noqa: E402

GRID10 = maps.MAPS_DIR / "grid10.txt"

# A small open room, drawn as the file reads: top row first.
ROOM = """\
XXXXXXX
X....TX
X.....X
X..X..X
X.....X
XS....X
XXXXXXX
"""


def write(tmp_path, text: str, name: str = "map.txt"):
    path = tmp_path / name
    path.write_text(text)
    return path


def room_image() -> np.ndarray:
    """``[7, 7, 3]`` RGB of ROOM: black walls, white floor, red start, green target."""
    rows = ROOM.splitlines()
    image = np.ones((len(rows), len(rows[0]), 3))
    colours = {"X": (0.0, 0.0, 0.0), ".": (1.0, 1.0, 1.0), "S": (1, 0, 0), "T": (0, 1, 0)}
    for r, line in enumerate(rows):
        for c, char in enumerate(line):
            image[r, c] = colours[char]
    return image


def steps(env, num: int = 5):
    state = jax.jit(env.reset)(jax.random.key(0))
    step = jax.jit(env.step)
    for _ in range(num):
        state = step(state, jnp.int32(0))
    return state


# ---------------------------------------------------------------------------
# Valid maps


def test_text_map_equals_committed_grid10(tmp_path):
    path = write(tmp_path, GRID10.read_text(), "copy.txt")
    occupancy, start, target = map_files.read_cells(path)
    committed = maps.load_layout("grid10")
    np.testing.assert_array_equal(occupancy, committed.occupancy)
    # The committed convention: start lower-left interior cell, target upper-right.
    assert start == (1, 1) and target == (8, 8)


def test_text_map_loads_certifies_and_steps(tmp_path):
    path = write(tmp_path, GRID10.read_text(), "copy.txt")
    env = envs.make("grid-file", map_path=str(path))
    reference = envs.make("grid10")
    np.testing.assert_array_equal(env.occupancy, reference.occupancy)
    np.testing.assert_allclose(env.start_pose, reference.start_pose)
    np.testing.assert_allclose(env.target, reference.target)
    # Same search, same robot motion: the committed certificate is found again.
    committed = maps.load_layout("grid10")
    assert env.fewest_steps == committed.fewest_steps
    assert env.shortest_length == pytest.approx(committed.shortest_length)
    state = steps(env)
    assert state.obs.shape == (env.observation_size,)
    assert bool(jnp.all(jnp.isfinite(state.obs)))


def test_png_map_loads_and_steps(tmp_path):
    path = tmp_path / "room.png"
    plt.imsave(path, room_image())
    env = envs.make("grid-file", map_path=str(path))
    expected = np.asarray([[c == "X" for c in row] for row in reversed(ROOM.splitlines())])
    np.testing.assert_array_equal(env.occupancy, expected)
    np.testing.assert_allclose(env.start_pose[:2], [1.5, 1.5])
    np.testing.assert_allclose(env.target, [5.5, 5.5])
    np.testing.assert_allclose(env.start_pose[2], np.pi / 4, atol=1e-6)
    state = steps(env)
    assert bool(jnp.all(jnp.isfinite(state.obs)))


def test_png_grey_with_start_target_arguments(tmp_path):
    # Grey levels around the threshold, no colour marks: start/target by argument.
    image = np.full((6, 8), 0.9)
    image[0, :] = image[-1, :] = image[:, 0] = image[:, -1] = 0.1
    image[2, 3] = 0.49  # just dark enough to be an obstacle
    image[3, 3] = 0.51  # just light enough to be free
    path = tmp_path / "grey.png"
    plt.imsave(path, image, cmap="gray", vmin=0.0, vmax=1.0)
    occupancy, start, target = map_files.read_cells(path, start=(1, 1), target=(6, 4))
    assert occupancy.shape == (6, 8)
    assert occupancy[6 - 1 - 2, 3] and not occupancy[6 - 1 - 3, 3]
    assert (start, target) == ((1, 1), (6, 4))
    env = envs.make("grid-file", map_path=str(path), map_start=(1, 1), map_target=(6, 4))
    np.testing.assert_allclose(env.target, [6.5, 4.5])


# ---------------------------------------------------------------------------
# Invalid maps: one-line ValueError naming the reason


INVALID_TEXT = {
    "unknown character 'o' at row 4, column 4": ROOM.replace("X..X..X", "X..o..X"),
    "row 2 (line 2) has 6 cells but row 1 has 7": ROOM.replace("X....TX", "X...TX"),
    "has no start cell": ROOM.replace("S", "."),
    "has 2 start cells": ROOM.replace("X.....X\nX..X", "X.S...X\nX..X"),
    "has no target cell": ROOM.replace("T", "."),
    "has 2 target cells": ROOM.replace("X.....X\nX..X", "X...T.X\nX..X"),
    "is unreachable from start": ROOM.replace("X.....X\nX..X..X", "XXXXXXX\nX..X..X"),
    "map is 2x7 cells": "XXXXXXX\nXS...TX\n",
    "map is 3x101 cells": "X" * 101 + "\nXS" + "." * 97 + "TX\n" + "X" * 101 + "\n",
    "has no map rows": "# only a comment\n\n",
}


@pytest.mark.parametrize("reason", list(INVALID_TEXT))
def test_invalid_text_maps(tmp_path, reason):
    path = write(tmp_path, INVALID_TEXT[reason])
    with pytest.raises(ValueError) as err:
        map_files.load_map(path)
    message = str(err.value)
    assert reason in message and str(path) in message and "\n" not in message


def test_start_or_target_on_an_obstacle(tmp_path):
    path = write(tmp_path, ROOM)
    with pytest.raises(ValueError, match=r"start cell \(i, j\) = \(3, 3\) is an obstacle"):
        map_files.load_map(path, start=(3, 3))
    with pytest.raises(ValueError, match=r"target cell \(i, j\) = \(0, 6\) is an obstacle"):
        map_files.load_map(path, target=(0, 6))
    with pytest.raises(ValueError, match=r"start cell \(i, j\) = \(9, 1\) is outside"):
        map_files.load_map(path, start=(9, 1))
    with pytest.raises(ValueError, match="start and target are the same cell"):
        map_files.load_map(path, start=(5, 5))


def test_missing_file_and_corrupt_png(tmp_path):
    with pytest.raises(ValueError, match="nosuch.txt: not found"):
        map_files.load_map(tmp_path / "nosuch.txt")
    with pytest.raises(ValueError, match="is not a regular file"):
        map_files.load_map(tmp_path)
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n" + b"garbage" * 10)
    with pytest.raises(ValueError, match="is not a readable PNG image") as err:
        map_files.load_map(bad)
    assert "\n" not in str(err.value)
    binary = tmp_path / "binary.txt"
    binary.write_bytes(b"\xff\xfe\x00X")
    with pytest.raises(ValueError, match="is not a UTF-8 text map"):
        map_files.load_map(binary)


def test_png_without_marks_or_with_two(tmp_path):
    image = room_image()
    image[5, 1] = 1.0  # remove the red start
    path = tmp_path / "nostart.png"
    plt.imsave(path, image)
    with pytest.raises(ValueError, match="has no start cell; mark one with a red pixel"):
        map_files.load_map(path)
    image = room_image()
    image[2, 2] = (0.0, 1.0, 0.0)
    path = tmp_path / "twotargets.png"
    plt.imsave(path, image)
    with pytest.raises(ValueError, match="has 2 target cells"):
        map_files.load_map(path)


def test_config_validation_of_map_fields(tmp_path):
    with pytest.raises(ValueError, match="grid-file needs map_path"):
        envs.make("grid-file")
    with pytest.raises(ValueError, match="cannot be combined"):
        envs.make("grid10-random", map_path="x.txt")
    with pytest.raises(ValueError, match="map_start must be None or a pair of ints"):
        envs.make("grid-file", map_path="x.txt", map_start=(1, 2, 3))
    with pytest.raises(ValueError, match="map_start needs map_path"):
        envs.make("grid10", map_start=(1, 1))
    with pytest.raises(ValueError, match="x.txt: not found"):
        envs.make("grid-file", map_path=str(tmp_path / "x.txt"))


def test_experiment_cli_trains_on_the_map_file(tmp_path, monkeypatch):
    # Training is replaced by a stub; the envs the CLI builds are recorded.
    from experiments import grid as grid_experiment
    from nddqn_jax import train

    class Stop(Exception):
        pass

    def fake_run(*args, **kwargs):
        raise Stop

    path = write(tmp_path, GRID10.read_text(), "copy.txt")
    monkeypatch.setattr(train, "run", fake_run)
    captured = {}
    real_make = envs.make

    def recording_make(name, *args, **kwargs):
        env = real_make(name, *args, **kwargs)
        captured.setdefault("envs", []).append((name, env))
        return env

    monkeypatch.setattr(envs, "make", recording_make)
    argv = ["--map", str(path), "--quick", "--no-progress", "--out", str(tmp_path / "run")]
    with pytest.raises(Stop):
        grid_experiment.cli(["--devices", str(jax.local_device_count()), *argv])
    # Train and eval envs are the same here, so the pipeline builds it once.
    assert [name for name, _ in captured["envs"]] == ["grid-file"]
    for _, env in captured["envs"]:
        assert env.config.map_path == str(path)
        np.testing.assert_array_equal(env.occupancy, maps.load_layout("grid10").occupancy)
    config = (tmp_path / "run" / "config.json").read_text()
    assert str(path) in config  # the run records which map it trained on
