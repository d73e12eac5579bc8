"""Offline datasets (compenv.datasets, `compenv dataset`, `wm3c pretrain --dataset`): Minari's files with
compenv's infos, pixels bit-exact, output guards, summaries, and WM3C training from one."""

from __future__ import annotations

import json
import os
import re

import numpy as np
import pytest

import compenv
import compenv.datasets as datasets
from compenv.cli import main
from compenv.eval.loop import episode_seed
from compenv.io import OutputError


@pytest.fixture(autouse=True)
def _no_home_writes(tmp_path, monkeypatch):
    """Minari's default folder is ~/.minari: a test that makes it fails (HOME is a fresh folder)."""
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.delenv("MINARI_DATASETS_PATH", raising=False)
    yield
    assert not (home / ".minari").exists(), "a dataset command wrote into ~/.minari"
    assert "MINARI_DATASETS_PATH" not in os.environ


def _expert_frames(split, task, seed, steps, size, obs_mode="pixels"):
    """What the env itself shows the expert for the dataset's first episode of ``task``."""
    env = compenv.make(task, obs_mode=obs_mode, size=size, privileged=True, max_episode_steps=steps)
    expert = compenv.ExpertAgent()
    expert.reset(task)
    try:
        obs, info = env.reset(seed=episode_seed(split.digest, f"dataset|{task}", 0, seed))
        frames, actions, successes = [obs], [], []
        for _ in range(steps):
            action = expert.act(obs, info)
            obs, _, _, _, info = env.step(action)
            frames.append(obs)
            actions.append(action)
            successes.append(info["success"])
    finally:
        env.close()
    return np.stack(frames), np.stack(actions), np.asarray(successes)


def test_pixels_round_trip_bit_exact_with_tokens_task_and_success(tiny_split, tmp_path):
    out = tmp_path / "pix"
    # 32 x 32: the smallest frames Minari treats as images (minari_storage.is_image_space), which it would JPEG-encode
    datasets.record(
        "expert", str(tiny_split), out=out, episodes=1, max_steps=4, seed=3, size=32, obs_mode="pixels", progress=False
    )
    ds = datasets.load(out)
    assert ds.storage.metadata["jpeg_encoding"] is False
    split = compenv.load_split(tiny_split)
    eps = list(datasets.episodes(ds))
    assert [e.task for e in eps] == ["door-close", "window-open"] and [e.task_id for e in eps] == [0, 1]
    for ep in eps:
        spec = compenv.get_task(ep.task)
        frames, actions, successes = _expert_frames(split, ep.task, 3, 4, 32)
        assert ep.observations.dtype == np.uint8 and ep.observations.shape == (5, 32, 32, 3)
        assert np.array_equal(ep.observations, frames), f"{ep.task}: frames differ from the env's own"
        np.testing.assert_array_equal(ep.actions, actions)  # float32 both: the same bits
        assert (ep.verb, ep.object) == (spec.verb, spec.object)
        assert ep.token_ids.tolist() == list(spec.token_ids)
        assert ep.success.tolist() == successes.tolist() and len(ep) == 4
        assert ep.seed == episode_seed(split.digest, f"dataset|{ep.task}", 0, 3)
    meta = datasets.metadata(ds)
    assert meta["tasks"] == ["door-close", "window-open"] and meta["privileged"] is True
    assert meta["env_kwargs"] == {"size": 32} and meta["split_digest"] == split.digest
    # Minari's own reader of the same folder sees the same dataset
    assert ds.total_episodes == 2 and ds.total_steps == 8


def test_state_episodes_and_success_flags_are_the_envs(tiny_split, tmp_path):
    """The expert solves both tasks within 60 steps: the success flags, step by step, are the env's."""
    out = tmp_path / "state"
    kwargs = dict(episodes=1, max_steps=60, obs_mode="state", progress=False)
    datasets.record("expert", str(tiny_split), out=out, tasks=["window-open", "door-close"], **kwargs)
    ds = datasets.load(out)
    assert [e.task for e in datasets.episodes(ds)] == ["door-close", "window-open"]  # the split's order
    split = compenv.load_split(tiny_split)
    for ep in datasets.episodes(ds):
        states, actions, successes = _expert_frames(split, ep.task, 0, 60, 64, obs_mode="state")
        assert successes.any() and not successes.all()
        np.testing.assert_array_equal(ep.observations, states)  # float64 copies of the same simulation
        np.testing.assert_array_equal(ep.actions, actions)
        assert ep.success.tolist() == successes.tolist() and ep.solved
    info = datasets.summary(ds)
    assert info["success_rate"] == 1.0 and info["tasks"]["window-open"]["solved"] == 1


def test_cli_record_and_load_state_with_the_random_agent(tiny_split, tmp_path, capsys):
    out = tmp_path / "state"
    args = ["dataset", "record", "--agent", "random", "--split", str(tiny_split), "--phase", "test", "--episodes", "2"]
    args += ["--tasks", "door-open"]
    assert main([*args, "--obs-mode", "state", "--max-steps", "3", "--out", str(out), "--no-progress"]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    assert main(["dataset", "load", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert (info["episodes"], info["steps"]) == (2, 6)
    assert info["tasks"] == {"door-open": {"episodes": 2, "steps": 6, "solved": 0, "success_rate": 0.0}}
    assert (info["phase"], info["agent"], info["obs_mode"]) == ("test", "random", "state")
    assert info["bytes"] == sum(f.stat().st_size for f in (out / "data").iterdir()) > 0
    assert info["bytes_per_step"] == pytest.approx(info["bytes"] / 6)
    ds = datasets.load(out / "data")  # the data folder itself loads too
    eps = list(datasets.episodes(ds))
    assert eps[0].observations.shape == (4, 39) and eps[0].observations.dtype == np.float64
    # reset seeds of the dataset's own: never an evaluation episode's
    split = compenv.load_split(tiny_split)
    seeds = {e.seed for e in eps}
    assert len(seeds) == 2 and not seeds & {episode_seed(split.digest, "door-open", i, 0) for i in range(2)}
    # the random agent is seeded: the same command records the same actions
    again = tmp_path / "again"
    assert main([*args, "--obs-mode", "state", "--max-steps", "3", "--out", str(again), "--no-progress"]) == 0
    for a, b in zip(eps, datasets.episodes(datasets.load(again)), strict=True):
        np.testing.assert_array_equal(a.actions, b.actions)
    assert main(["dataset", "load", str(out)]) == 0
    text = capsys.readouterr().out
    assert "2 episodes, 6 steps, success rate 0.000" in text and "raw arrays (lossless)" in text


def test_out_folder_guards(tiny_split, tmp_path):
    kwargs = dict(episodes=1, max_steps=1, obs_mode="state", progress=False)
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(OutputError, match="notes.txt"):
        datasets.record("random", str(tiny_split), out=foreign, force=True, **kwargs)
    assert (foreign / "notes.txt").read_text() == "mine"
    out = tmp_path / "ds"
    datasets.record("random", str(tiny_split), out=out, **kwargs)
    with pytest.raises(OutputError, match="holds a dataset; pass --force"):
        datasets.record("random", str(tiny_split), out=out, **kwargs)
    datasets.record("random", str(tiny_split), out=out, force=True, seed=1, **kwargs)
    assert datasets.metadata(datasets.load(out))["seed"] == 1
    # a bad agent fails before any env is made, and leaves no temporary folder behind
    with pytest.raises(ValueError, match="no-such-agent"):
        datasets.record("no-such-agent", str(tiny_split), out=tmp_path / "bad", **kwargs)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds", "foreign", "home", "tiny.yaml"]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"phase": "all"}, "unknown phase 'all'; allowed: train, test"),
        ({"obs_mode": "pixels+state"}, "unknown obs_mode 'pixels+state'; allowed: pixels, state"),
        ({"episodes": 0}, "episodes"),
        ({"max_steps": 0}, "max_steps"),
        ({"action_repeat": 2, "max_episode_steps": 3}, "max_episode_steps are set by the recording itself"),
        ({"split": "synthetic"}, "family 'synthetic'"),
        ({"tasks": ["door-open"]}, "tasks door-open are not train tasks of split 'wm3c'; its train tasks: "),
    ],
)
def test_bad_arguments_are_refused_naming_the_value(tmp_path, kwargs, message):
    kwargs = {"split": "wm3c", **kwargs}
    with pytest.raises(ValueError, match=re.escape(message)):
        datasets.record("random", out=tmp_path / "x", progress=False, **kwargs)
    assert not (tmp_path / "x").exists()


def test_load_refuses_what_is_not_a_compenv_dataset(tiny_split, tmp_path):
    with pytest.raises(datasets.DatasetError, match="does not exist"):
        datasets.load(tmp_path / "missing")
    with pytest.raises(datasets.DatasetError, match="holds metadata.json"):
        datasets.load(tmp_path)
    out = tmp_path / "ds"
    datasets.record("random", str(tiny_split), out=out, episodes=1, max_steps=1, obs_mode="state", progress=False)
    meta_file = out / "data" / "metadata.json"
    meta = json.loads(meta_file.read_text())
    meta["compenv"]["format_version"] = datasets.FORMAT_VERSION + 1
    meta_file.write_text(json.dumps(meta))
    with pytest.raises(datasets.DatasetError, match="upgrade compenv"):
        datasets.metadata(datasets.load(out))
    del meta["compenv"]
    meta_file.write_text(json.dumps(meta))
    with pytest.raises(datasets.DatasetError, match="not one of compenv"):
        list(datasets.episodes(datasets.load(out)))


def test_wm3c_pretrains_from_a_dataset_and_refuses_a_mismatched_one(tiny_split, tmp_path, capsys):
    from agents.wm3c.cli import main as wm3c

    pixels = tmp_path / "pix16"
    record = ["dataset", "record", "--agent", "expert", "--split", str(tiny_split), "--episodes", "1", "--no-progress"]
    assert main([*record, "--max-steps", "10", "--env", "size=16", "--out", str(pixels)]) == 0
    run = tmp_path / "run"
    pretrain = ["pretrain", "--preset", "tiny", "--split", str(tiny_split), "--no-progress"]
    assert wm3c([*pretrain, "--dataset", str(pixels), "--set", "steps=3", "--out", str(run)]) == 0
    assert "trained on 2 episodes" in capsys.readouterr().out
    meta = json.loads((run / "split.json").read_text())
    assert meta["dataset"] == str(pixels.absolute()) and not (run / "episodes.npz").exists()
    assert len((run / "metrics.jsonl").read_text().splitlines()) >= 1
    # observations the preset's encoder does not take: refused before a run folder is made
    state = tmp_path / "state"
    assert main([*record, "--max-steps", "2", "--obs-mode", "state", "--out", str(state)]) == 0
    assert wm3c([*pretrain, "--dataset", str(state), "--out", str(tmp_path / "r2")]) == 2
    err = capsys.readouterr().err
    assert "Box(" in err and "(16, 16, 3)" in err and "--obs-mode pixels --env size=16" in err
    assert not (tmp_path / "r2").exists()
    # tasks outside the split's train tasks
    other = ["pretrain", "--preset", "tiny", "--split", "wm3c", "--dataset", str(pixels), "--out", str(tmp_path / "r3")]
    assert wm3c(other) == 2
    assert "window-open" in capsys.readouterr().err


def test_tokens_from_the_dataset_reach_the_model(tiny_split, tmp_path):
    """The sequences carry the dataset's token ids, not the catalog's (changed here to tell them apart)."""
    from agents.wm3c.pretrain import to_sequences

    data = {
        "obs": np.zeros((2, 3, 16, 16, 3), np.uint8),
        "actions": np.zeros((2, 2, 4), np.float32),
        "rewards": np.zeros((2, 2), np.float32),
        "tasks": np.asarray(["door-close", "window-open"]),
        "tokens": np.asarray([[5, 6], [7, 8]]),
    }
    seq = to_sequences(data, {"door-close": 0, "window-open": 1})
    assert seq.tokens.tolist() == [[5, 6], [7, 8]] and seq.task.tolist() == [0, 1]
