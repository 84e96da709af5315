"""`python -m experiments.replay`: GIFs of a run's evaluation episodes, brax's HTML viewer.

(`tests/test_replay.py` tests the replay *buffer*; this is the episode replay CLI.)
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image
from shared_runs import quick_grid_run, shared_env

from envs.layouts import E1
from experiments import replay


def _finite_poses(run, seed_index: int, episode: int) -> int:
    with np.load(run / "eval_paths.npz") as data:
        return len(replay.episode_poses(data["poses"], seed_index, episode))


def test_gif_has_one_frame_per_pose(tmp_path_factory, tmp_path, capsys):
    run = quick_grid_run(tmp_path_factory)
    out = tmp_path / "gifs"
    assert replay.main([str(run), "--out", str(out), "--episodes", "2"]) == 0
    assert "wrote" in capsys.readouterr().out
    for episode in (1, 2):
        gif = out / f"replay_seed0_ep{episode}.gif"
        with Image.open(gif) as image:
            assert image.format == "GIF"
            assert image.n_frames == _finite_poses(run, 0, episode - 1) >= 2
    assert sorted(p.name for p in out.iterdir()) == ["replay_seed0_ep1.gif", "replay_seed0_ep2.gif"]


def test_stride_keeps_every_kth_pose_and_the_last():
    assert replay.frame_indices(11, 1) == list(range(11))
    assert replay.frame_indices(11, 3) == [0, 3, 6, 9, 10]
    assert replay.frame_indices(10, 3) == [0, 3, 6, 9]
    assert replay.frame_indices(1, 4) == [0]


def test_html_replay_of_an_mjx_scene_has_the_viewer(tmp_path, monkeypatch):
    from experiments import outputs

    # The module's E1 build, shared with tests/test_export.py (an MJX build takes a while).
    made = []
    monkeypatch.setattr(outputs, "make_eval_env", lambda run: made.append(run) or shared_env("e1"))
    # A run directory as an E1 run writes it, with a hand-made evaluation path.
    run = tmp_path / "e1run"
    run.mkdir()
    config = {"experiment": "e1", "env": "e1", "env_overrides": {},
              "eval_env_overrides": {"task": "tour"}, "algo": "nddqn",
              "run": {"seed": 0, "num_seeds": 1}}  # fmt: skip
    (run / "config.json").write_text(json.dumps(config))
    poses = np.full((1, 8, 1, 3), np.nan, np.float32)
    x0, y0 = E1.start
    poses[0, :5, 0] = [(x0 + 0.8 * t, y0, 0.0) for t in range(5)]
    np.savez(run / "eval_paths.npz", poses=poses, outcome=np.asarray([[1]], np.int8))
    assert replay.main([str(run), "--format", "html", "--out", str(tmp_path / "html")]) == 0
    page = (tmp_path / "html" / "replay_seed0_ep1.html").read_text()
    assert [r.config["eval_env_overrides"] for r in made] == [{"task": "tour"}]
    assert "<script" in page and "viewer.js" in page


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--format", "webm"], "unknown format 'webm'"),
        (["--format", "html"], "--format html is brax's viewer of the MJX scenes"),
        (["--seed", "9"], "--seed 9 is not a seed"),
        (["--episodes", "0"], "--episodes must be >= 1"),
    ],
)
def test_errors_are_one_line_and_exit_2(argv, message, tmp_path_factory, tmp_path, capsys):
    run = quick_grid_run(tmp_path_factory)
    assert replay.main([str(run), *argv, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and message in err and err.count("\n") == 1, err


def test_missing_run_or_paths_and_mp4_without_ffmpeg(
    tmp_path_factory, tmp_path, capsys, monkeypatch
):
    from matplotlib.animation import FFMpegWriter

    run = quick_grid_run(tmp_path_factory)
    bare = tmp_path / "bare"
    bare.mkdir()
    (bare / "config.json").write_text((run / "config.json").read_text())
    monkeypatch.setattr(FFMpegWriter, "isAvailable", classmethod(lambda cls: False))
    for argv, message in (
        ([str(tmp_path / "nope")], "no run directory"),
        ([str(bare)], "has no eval_paths.npz"),
        ([str(run), "--format", "mp4"], "needs ffmpeg"),
    ):
        assert replay.main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and message in err and err.count("\n") == 1, err
