"""Loose inputs outside the evaluation get a clear error naming the value and what is allowed."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import compenv
from compenv.cli import main as compenv_main


def _exit_status(main, argv):
    try:
        return main(argv)
    except SystemExit as stop:
        return stop.code


@pytest.mark.parametrize("task", ["synth-000", "reach"])
@pytest.mark.parametrize("bad", ["maybe", "false", 1])
def test_include_tokens_must_be_a_bool(task, bad):
    with pytest.raises(ValueError, match=rf"include_tokens must be True or False, got {bad!r}"):
        compenv.make(task, include_tokens=bad, **({"obs_mode": "state"} if task == "reach" else {}))
    env = compenv.make("synth-000", include_tokens=np.bool_(True))  # NumPy's bool is a bool
    assert isinstance(env.observation_space, gym.spaces.Dict)
    env.close()


def test_process_config_must_be_a_mapping(capsys):
    with pytest.raises(ValueError, match=r"process_config must be a mapping of SynthConfig keys .* got 'abc'"):
        compenv.make("synth-000", process_config="abc")
    argv = ["eval", "--agent", "random", "--split", "synthetic", "--episodes", "1", "--env", "process_config=abc"]
    assert _exit_status(compenv_main, argv) == 2
    assert "process_config must be a mapping" in capsys.readouterr().err


@pytest.mark.parametrize(("task", "options"), [("synth-000", {}), ("reach", {"obs_mode": "state"})])
def test_a_closed_env_refuses_to_step_and_reset(task, options):
    env = compenv.make(task, **options)
    env.reset(seed=0)
    env.close()
    with pytest.raises(gym.error.ClosedEnvironmentError, match="was closed; make a new env to step"):
        env.step(env.action_space.sample())
    with pytest.raises(gym.error.ClosedEnvironmentError, match="was closed; make a new env to reset"):
        env.reset(seed=0)


@pytest.mark.parametrize(
    ("task", "options", "horizon"),
    [("reach", {"obs_mode": "state"}, 250), ("reach", {"obs_mode": "state", "action_repeat": 1}, 500),
     ("synth-000", {}, 50), ("synth-000", {"length": 7}, 7)],
)  # fmt: skip
def test_the_spec_says_the_horizon_and_a_longer_time_limit_is_refused(task, options, horizon):
    env = compenv.make(task, **options)
    assert env.spec.max_episode_steps == horizon == env.unwrapped.max_episode_steps
    assert gym.make(env.spec.id, **options).spec.max_episode_steps == horizon  # gym.make too
    env.close()
    with pytest.raises(ValueError, match=rf"max_episode_steps must be an int of at most {horizon} .*got {horizon + 1}"):
        compenv.make(task, max_episode_steps=horizon + 1, **options)
    short = compenv.make(task, max_episode_steps=3, **options)  # a shorter limit is honoured
    short.reset(seed=0)
    ends = [short.step(short.action_space.sample())[3] for _ in range(3)]
    assert ends == [False, False, True] and short.spec.max_episode_steps == 3
    short.close()


def test_the_metaworld_horizon_message_says_why():
    with pytest.raises(ValueError, match=r"Meta-World's 500-step episode / action_repeat 2\), or -1"):
        compenv.make("reach", obs_mode="state", max_episode_steps=1000)


def test_cli_numbers_out_of_range_are_refused_by_the_parser(capsys):
    from agents.wm3c.cli import main as wm3c_main

    for value in ("-1", "0", "nan"):
        assert _exit_status(compenv_main, ["report", "r.json", "--out", "x", "--target-halfwidth", value]) == 2
        assert f"argument --target-halfwidth: must be a number > 0, got '{value}'" in capsys.readouterr().err
    for value in ("0", "-2", "two"):
        assert _exit_status(wm3c_main, ["train", "--out", "x", "--threads", value]) == 2
        assert f"argument --threads: must be an int >= 1 or 'all', got '{value}'" in capsys.readouterr().err


def test_process_seed_must_be_a_non_negative_int():
    for bad in (-1, 1.5, "3"):
        with pytest.raises(ValueError, match=rf"process_seed must be a non-negative int, got {bad!r}"):
            compenv.make("synth-000", process_seed=bad)


def test_cli_names_unknown_tasks_files_and_missing_arguments(tmp_path, capsys):
    cases = [
        (["render"], "give either TASK --video OUT.mp4, or --grid OUT.png"),
        (["show", "no-such-task"], "unknown task 'no-such-task'. Known: assembly"),
        (["experiment", "nosuch", "--out", str(tmp_path / "e")], "no experiment file 'nosuch': give a YAML file"),
        (["report", str(tmp_path / "nosuch.json"), "--out", str(tmp_path / "r")], "nosuch.json' does not exist"),
    ]
    (tmp_path / "junk.json").write_text("junk")
    cases.append((["report", str(tmp_path / "junk.json"), "--out", str(tmp_path / "r")], "junk.json: not valid JSON"))
    for argv, message in cases:
        assert _exit_status(compenv_main, argv) == 2, argv
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err, err
    assert not (tmp_path / "r").exists() and not (tmp_path / "e").exists()


@pytest.mark.parametrize("bad", ["maybe", "yes", 1])
def test_evaluate_privileged_must_be_a_bool(bad, capsys):
    with pytest.raises(ValueError, match=rf"privileged must be True or False, got {bad!r}"):
        compenv.evaluate("random", "synthetic", phase="test", tasks=["synth-012"], episodes=1, privileged=bad)
    args = ["eval", "--agent", "random", "--split", "synthetic", "--phase", "test", "--tasks", "synth-012"]
    cli_value = {"yes": "maybe"}.get(bad, bad)  # YAML reads --env privileged=yes as true
    assert _exit_status(compenv_main, [*args, "--episodes", "1", "--env", f"privileged={cli_value}"]) == 2
    assert "privileged must be True or False" in capsys.readouterr().err


def test_privileged_is_checked_before_the_agent_loads(tmp_path):
    missing = f"mtsac:{tmp_path / 'no-such-run'}"  # loading it would fail with another error
    with pytest.raises(ValueError, match="privileged must be True or False, got 'maybe'"):
        compenv.evaluate(missing, "synthetic", phase="test", tasks=["synth-012"], episodes=1, privileged="maybe")
