"""``compenv eval --video N``: the first N episodes of each task as mp4 beside the report, from the run's camera,
upright, listed in the report JSON. Rendering: small frames, one short evaluation per test."""

from __future__ import annotations

import json

import numpy as np
import pytest

import compenv
from compenv.cli import main
from compenv.eval.loop import episode_seed


def read_frames(path) -> np.ndarray:
    import imageio.v3 as iio

    return np.asarray(iio.imread(path))


def eval_args(split, out, *extra) -> list[str]:
    return ["eval", "--agent", "expert", "--split", str(split), "--episodes", "2", "--env", "render_size=64",
            "--out", str(out), *extra]  # fmt: skip


@pytest.mark.parametrize("obs_mode", ["state", "pixels"])
def test_videos_of_the_first_episodes_are_written_beside_the_report(tiny_split, tmp_path, capsys, obs_mode):
    out = tmp_path / "r.json"
    assert main([*eval_args(tiny_split, out, "--video", "1", "--env", f"obs_mode={obs_mode}", "--env", "size=16")]) == 0
    data = json.loads(out.read_text())
    assert data["videos"] == {"door-open": ["r.videos/door-open-0.mp4"]}  # relative to the report's folder
    assert sorted(p.name for p in (tmp_path / "r.videos").iterdir()) == ["door-open-0.mp4"]  # episode 1 not filmed
    frames = read_frames(tmp_path / data["videos"]["door-open"][0])
    record = next(e for e in data["episodes"] if e["episode"] == 0)
    assert frames.shape == (record["length"] + 1, 64, 64, 3)  # the reset frame and one per step
    # the first frame is the run's camera after the episode's own reset, upright (mp4 is lossy: a loose match)
    env = compenv.make("door-open", obs_mode="state", render_mode="rgb_array", render_size=64)
    env.reset(seed=episode_seed(data["split"]["digest"], "door-open", 0, 0))
    truth = env.render().astype(float)
    env.close()
    error = np.abs(frames[0].astype(float) - truth).mean()
    assert error < 8, error
    assert np.abs(frames[0].astype(float) - truth[::-1]).mean() > 2 * error  # upside down is far off
    assert compenv.Report.from_json(out).videos == data["videos"]


def test_videos_overwrite_nothing_and_need_a_camera_and_a_report(tiny_split, tmp_path, capsys):
    out = tmp_path / "r.json"
    (tmp_path / "r.videos").mkdir()
    (tmp_path / "r.videos" / "mine.txt").write_text("not the command's")
    with pytest.raises(SystemExit):
        main([*eval_args(tiny_split, out, "--video", "1")])
    assert "compenv eval: error: --video" in capsys.readouterr().err and not out.exists()
    assert main(["eval", "--agent", "random", "--split", str(tiny_split), "--video", "1"]) == 2
    assert "give --out FILE.json" in capsys.readouterr().err
    with pytest.raises(ValueError, match="family 'synthetic', which has no camera"):
        compenv.evaluate("random", "synthetic", episodes=1, progress=False, video=1, video_dir=tmp_path / "v")
    with pytest.raises(ValueError, match="video=1 needs video_dir"):
        compenv.evaluate("random", tiny_split, episodes=1, progress=False, video=1, obs_mode="state")
