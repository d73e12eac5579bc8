"""Agents from the command line: ``FILE.py:NAME``, ``MODULE:NAME`` from the current folder, ``--agent-arg``,
and saved Stable-Baselines3 models (``sb3:ALGO:MODEL.zip``) checked against the envs' spaces."""

from __future__ import annotations

import sys
import textwrap

import gymnasium as gym
import numpy as np
import pytest

import compenv
from compenv.cli import main
from compenv.eval.adapters import AgentSpecError
from compenv.eval.spaces import SpaceMismatchError, compmw_settings_for, spaces_match

STATE = {"obs_mode": "state"}  # no rendering: what these tests check is how agents are found and built

AGENT_FILE = """
import numpy as np
from helper_{stem} import ZERO  # a file beside the agent's: its folder is importable

class MyAgent:
    def __init__(self, push: float = 0.0, hold: bool = False):
        self.push, self.hold = push, hold
    def act(self, obs, info):
        return ZERO + (0.0 if self.hold else self.push)

def make(push=0.25):
    return MyAgent(push=push)

def policy(obs):
    return ZERO + 0.5

instance = MyAgent(push=-0.5)
LIMIT = 3
"""


@pytest.fixture
def agent_file(tmp_path, request):
    """An agent module in a folder of its own (with a helper module beside it); forgotten after the test."""
    stem = f"byo_{request.node.name.split('[')[0]}"[:60]
    folder = tmp_path / "agents"
    folder.mkdir()
    (folder / f"helper_{stem}.py").write_text("import numpy as np\nZERO = np.zeros(4)\n")
    path = folder / f"{stem}.py"
    path.write_text(textwrap.dedent(AGENT_FILE.replace("{stem}", stem)))
    before = list(sys.path)
    yield path
    for name in (stem, f"helper_{stem}"):
        sys.modules.pop(name, None)
    sys.path[:] = before


def test_a_file_agent_is_a_class_factory_function_or_instance(agent_file, tiny_split):
    run = dict(split=tiny_split, episodes=1, progress=False, **STATE)
    pushed = compenv.evaluate(f"{agent_file}:MyAgent", agent_args={"push": 0.25}, **run)
    assert pushed.stamp["agent"].endswith(".MyAgent")
    made = compenv.evaluate(f"{agent_file}:make", **run)  # the factory's default: push 0.25, the same agent
    assert made.episodes[0].episode_return == pytest.approx(pushed.episodes[0].episode_return, rel=1e-6)
    held = compenv.evaluate(f"{agent_file}:MyAgent", agent_args={"push": 0.25, "hold": True}, **run)
    still = compenv.evaluate(f"{agent_file}:MyAgent", **run)
    assert held.episodes[0].episode_return == pytest.approx(still.episodes[0].episode_return, rel=1e-6)
    assert held.episodes[0].episode_return != pytest.approx(pushed.episodes[0].episode_return, rel=1e-3)
    function = compenv.evaluate(f"{agent_file}:policy", **run)  # fn(obs): an agent, not called as a factory
    instance = compenv.evaluate(f"{agent_file}:instance", **run)
    returns = {r.episodes[0].episode_return for r in (function, instance, still)}
    assert len(returns) == 3  # three different actions, three different episodes


def test_module_agents_are_found_from_the_current_folder(agent_file, tiny_split, monkeypatch, capsys, tmp_path):
    monkeypatch.chdir(agent_file.parent)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(agent_file.parent))])
    out = tmp_path / "r.json"
    code = main(
        ["eval", "--agent", f"{agent_file.stem}:make", "--agent-arg", "push=0.1", "--split", str(tiny_split),
         "--episodes", "1", "--env", "obs_mode=state", "--out", str(out), "--name", "pusher"]
    )  # fmt: skip
    assert code == 0, capsys.readouterr().err
    report = compenv.Report.from_json(out)
    assert report.stamp["agent_name"] == "pusher" and report.stamp["agent"].endswith(".MyAgent")


@pytest.mark.parametrize(
    ("spec", "args", "message"),
    [
        ("{path}:MyAgnt", {}, r"has no 'MyAgnt' \(did you mean 'MyAgent'\?\) \(its callables: MyAgent, .*make"),
        ("{path}:LIMIT", {}, "names a int, which is not an agent: give a class, a function returning an agent"),
        ("{path}:MyAgent", {"pull": 1}, "the class MyAgent takes no argument 'pull' .*; it takes: hold, push"),
        ("{path}:make", {"pull": 1}, "the factory make takes no argument 'pull' .*; it takes: push"),
        ("{path}:instance", {"push": 1}, "names an agent instance .*--agent-arg is for a class or a factory"),
        ("{folder}/missing.py:MyAgent", {}, "the file '.*missing.py' does not exist"),
        ("{folder}:MyAgent", {}, "cannot import module"),
        ("expert", {"push": 1}, "'expert' takes no --agent-arg"),
    ],
)
def test_bad_agent_specs_name_the_value_and_what_is_allowed(agent_file, tiny_split, spec, args, message):
    spec = spec.format(path=agent_file, folder=agent_file.parent)
    with pytest.raises(AgentSpecError, match=message):
        compenv.evaluate(spec, tiny_split, episodes=1, progress=False, agent_args=args, **STATE)


def test_agent_args_are_parsed_as_yaml_scalars_and_named_when_bad(agent_file, tiny_split, capsys):
    from compenv.cli import parse_agent_args

    assert parse_agent_args(["push=0.5", "hold=true", "label=abc", "n=3"]) == {
        "push": 0.5, "hold": True, "label": "abc", "n": 3
    }  # fmt: skip
    for bad in ("push", "=1", "two words=1"):
        with pytest.raises(ValueError, match=f"--agent-arg expects KEY=VALUE.*got '{bad}'"):
            parse_agent_args([bad])
    with pytest.raises(ValueError, match="--agent-arg push is given twice"):
        parse_agent_args(["push=1", "push=2"])
    with pytest.raises(SystemExit) as stop:
        main(
            ["eval", "--agent", f"{agent_file}:MyAgent", "--agent-arg", "pull=1", "--split", str(tiny_split),
             "--episodes", "1", "--env", "obs_mode=state"]
        )  # fmt: skip
    assert stop.value.code == 2 and "compenv eval: error: " in capsys.readouterr().err


# --- Stable-Baselines3 models -------------------------------------------------------------------


@pytest.fixture(scope="module")
def ppo_zip(tmp_path_factory):
    from stable_baselines3 import PPO

    env = compenv.make("door-open", obs_mode="state")
    model = PPO("MlpPolicy", env, n_steps=64, seed=0, device="cpu")  # untrained: its actions are what is compared
    env.close()
    path = tmp_path_factory.mktemp("sb3") / "ppo.zip"
    model.save(path)
    return path, model


def test_a_saved_sb3_model_evaluates_as_the_model_itself(ppo_zip, tiny_split):
    path, model = ppo_zip
    loaded = compenv.evaluate(f"sb3:PPO:{path}", tiny_split, episodes=1, progress=False, **STATE)
    direct = compenv.evaluate(model, tiny_split, episodes=1, progress=False, **STATE)
    assert loaded.stamp["agent"] == "sb3:PPO"
    assert loaded.episodes[0].episode_return == pytest.approx(direct.episodes[0].episode_return, rel=1e-5)
    bare = f"sb3:ppo:{path.with_suffix('')}"  # lower case, and the name SB3's save() was given
    without_suffix = compenv.evaluate(bare, tiny_split, episodes=1, progress=False, **STATE)
    assert without_suffix.episodes[0].episode_return == pytest.approx(loaded.episodes[0].episode_return, rel=1e-6)


def test_a_model_on_other_spaces_is_refused_before_any_episode_naming_the_env_setting(ppo_zip, tiny_split, capsys):
    path, _ = ppo_zip
    with pytest.raises(SpaceMismatchError, match=r"expects observations Box\(39,\) float64; the envs give "
                       r"Box\(64, 64, 3\) uint8; evaluate it with --env obs_mode=state"):  # fmt: skip
        compenv.evaluate(f"sb3:PPO:{path}", tiny_split, episodes=1, progress=False)
    with pytest.raises(SystemExit) as stop:
        main(["eval", "--agent", f"sb3:PPO:{path}", "--split", str(tiny_split), "--episodes", "1"])
    err = capsys.readouterr().err
    assert stop.value.code == 2 and "--env obs_mode=state" in err and "episodes" not in err.split("error:")[0]


class _DiscreteEnv(gym.Env):
    """A state-shaped env with discrete actions: a DQN trained on it cannot act in CompMW."""

    observation_space = gym.spaces.Box(-1, 1, (39,), dtype=np.float64)
    action_space = gym.spaces.Discrete(3)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(39), {}

    def step(self, action):
        return np.zeros(39), 0.0, False, True, {}


def test_sb3_algorithms_and_files_are_checked(ppo_zip, tiny_split, tmp_path):
    from stable_baselines3 import DQN

    path, _ = ppo_zip
    dqn = tmp_path / "dqn.zip"
    DQN("MlpPolicy", _DiscreteEnv(), learning_starts=0, buffer_size=100, device="cpu").save(dqn)
    run = dict(split=tiny_split, episodes=1, progress=False, **STATE)
    with pytest.raises(SpaceMismatchError, match=r"sb3:DQN acts in Discrete\(3\), the envs' actions are Box\(4,\)"):
        compenv.evaluate(f"sb3:DQN:{dqn}", **run)
    with pytest.raises(AgentSpecError, match=r"SB3 algorithm 'PPQ' \(did you mean 'PPO'\?\) \(allowed: PPO, SAC"):
        compenv.evaluate(f"sb3:PPQ:{path}", **run)
    with pytest.raises(AgentSpecError, match="the model file '.*nope.zip' does not exist"):
        compenv.evaluate(f"sb3:PPO:{tmp_path}/nope.zip", **run)
    with pytest.raises(AgentSpecError, match=r"give sb3:ALGO:MODEL.zip"):
        compenv.evaluate("sb3:PPO", **run)
    with pytest.raises(AgentSpecError, match=r"SAC.load\(.*\) failed .*is it a SAC model"):
        compenv.evaluate(f"sb3:SAC:{path}", **run)


def test_compmw_settings_are_read_back_from_a_model_space():
    pixels = gym.spaces.Box(0, 255, (3, 48, 48), dtype=np.uint8)  # as SB3 stores images: channel first
    assert compmw_settings_for(pixels) == {"obs_mode": "pixels", "size": 48, "include_tokens": False}
    assert spaces_match(pixels, gym.spaces.Box(0, 255, (48, 48, 3), dtype=np.uint8))
    assert not spaces_match(pixels, gym.spaces.Box(0, 255, (64, 64, 3), dtype=np.uint8))
    both = gym.spaces.Dict(
        {"pixels": gym.spaces.Box(0, 255, (64, 80, 3), dtype=np.uint8), "state": gym.spaces.Box(-1, 1, (39,)),
         "tokens": gym.spaces.MultiDiscrete([4, 5])}
    )  # fmt: skip
    assert compmw_settings_for(both) == {"obs_mode": "pixels+state", "size": [64, 80], "include_tokens": True}
    assert compmw_settings_for(gym.spaces.Box(-1, 1, (7,))) is None
