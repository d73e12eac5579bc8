"""WM3C as an agent: behaviour in imagination, replay, online training, resume, acting, adaptation."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from cli_in_process import run_main

import compenv
from agents.common import CheckpointError, ConfigError
from agents.wm3c.acting import PolicyState
from agents.wm3c.behavior import Behavior
from agents.wm3c.cli import main as wm3c_main
from agents.wm3c.config import load_wm3c_config
from agents.wm3c.loop import build_agent_parts
from agents.wm3c.replay import Episode, EpisodeReplay
from agents.wm3c.returns import ReturnNormalizer, lambda_returns
from agents.wm3c.world_model import State

FIELDS = ("deter", "stoch", "logits")

TINY = ["encoder=mlp", "eval_every=0", "log_every=50", "checkpoint_every=100"]
TWO = "synth-000,synth-111"


def _parts(overrides=(), n_tasks=2, task="synth-000", **env_kwargs):
    cfg = load_wm3c_config("tiny", [*TINY, *overrides])
    env = compenv.make(task, **env_kwargs)
    try:
        return cfg, *build_agent_parts(cfg, env.observation_space, env.action_space, n_tasks, env.unwrapped.task.family)
    finally:
        env.close()


def _wm3c(*args: str) -> subprocess.CompletedProcess:
    """``wm3c ARGS`` in this process (tests/cli_in_process.py), reported as by ``subprocess.run``."""
    return run_main(wm3c_main, args)


def _tiny_args(out, steps: int, *overrides: str) -> list[str]:
    """``wm3c train`` arguments of a tiny CompSynth run on two tasks."""
    sets = sum((["--set", o] for o in [*TINY, *overrides]), [])
    return ["train", "--split", "synthetic", "--tasks", TWO, "--preset", "tiny", "--steps", str(steps), *sets,
            "--out", str(out), "--no-progress"]  # fmt: skip


# ---------------------------------------------------------------------------------- returns
def test_lambda_returns_match_a_hand_computed_example():
    reward = torch.tensor([9.0, 1.0, 2.0])  # index 0 is never read
    value = torch.tensor([0.5, 1.0, 3.0])
    cont = torch.tensor([9.0, 1.0, 0.5])
    # R1 = r2 + g c2 v2 = 2 + 0.9 * 0.5 * 3 = 3.35;  R0 = r1 + g c1 ((1 - l) v1 + l R1) = 1 + 0.9 (0.2 + 2.68)
    out = lambda_returns(reward, value, cont, discount=0.9, lam=0.8)
    assert torch.allclose(out, torch.tensor([3.592, 3.35]))


def test_lambda_one_is_the_discounted_sum_and_lambda_zero_is_one_step_td():
    reward, value, cont = torch.tensor([0.0, 1.0, 1.0, 1.0]), torch.tensor([0.0, 2.0, 4.0, 8.0]), torch.ones(4)
    mc = lambda_returns(reward, value, cont, discount=0.5, lam=1.0)
    assert torch.allclose(mc[0], torch.tensor(1 + 0.5 + 0.25 + 0.125 * 8))
    td = lambda_returns(reward, value, cont, discount=0.5, lam=0.0)
    assert torch.allclose(td, reward[1:] + 0.5 * value[1:])


def test_return_normalizer_tracks_the_5_95_percentile_range_with_a_floor_of_one():
    norm = ReturnNormalizer(decay=0.5)
    assert float(norm.update(torch.arange(101.0))) == pytest.approx(90.0)  # q95 - q5 of 0..100
    assert float(norm.update(torch.arange(101.0) * 0.0)) == pytest.approx(45.0)  # halfway to 0
    small = ReturnNormalizer()
    assert float(small.update(torch.linspace(0, 0.1, 50))) == 1.0  # small returns are not blown up


# ---------------------------------------------------------------------------------- replay
def _episode(task: int, ep: int, length: int = 11, frame=(4, 4, 3)) -> Episode:
    obs = np.zeros((length, *frame), np.uint8)
    obs[..., 0] = ep
    obs[:, 0, 0, 1] = np.arange(length)
    return Episode(
        obs,
        np.zeros((length, 2), np.float32),
        np.zeros(length, np.float32),
        np.ones(length, np.uint8),
        task,
        np.array([task, 0]),
    )


def test_replay_windows_stay_inside_one_episode_and_tasks_are_balanced():
    replay = EpisodeReplay(10_000)
    for ep in range(20):
        replay.add(_episode(0, ep))
    replay.add(_episode(1, 100))  # one episode of task 1 against twenty of task 0
    batch = replay.sample(400, 5, np.random.default_rng(0))
    obs = batch["obs"].numpy()
    assert (obs[:, :, 0, 0, 0] == obs[:, :1, 0, 0, 0]).all()  # one episode per window
    assert (np.diff(obs[:, :, 0, 0, 1].astype(int), axis=1) == 1).all()  # consecutive steps
    assert batch["is_first"][:, 0].eq(1).all() and batch["is_first"][:, 1:].eq(0).all()
    share = float((batch["task"] == 1).float().mean())
    assert 0.4 < share < 0.6
    assert batch["obs"].dtype == torch.uint8


def test_replay_stores_each_frame_once_and_drops_the_oldest_episode():
    replay = EpisodeReplay(30)
    for ep in range(4):
        replay.add(_episode(ep % 2, ep, frame=(16, 16, 3)))
    assert replay.steps == 22 and len(replay) == 2  # 44 steps do not fit in 30: two episodes left
    frame = 16 * 16 * 3
    assert frame < replay.bytes_per_step() <= 1.1 * frame + 16  # one uint8 frame plus scalars


def test_replay_reloads_what_was_written_and_drops_files_after_the_checkpoint(tmp_path):
    replay = EpisodeReplay(1000, tmp_path)
    for ep in range(5):
        replay.add(_episode(0, ep))
    again = EpisodeReplay(1000, tmp_path)
    again.load(3)
    assert again.added == 3 and len(list(tmp_path.glob("*.npz"))) == 3
    assert [int(e.obs[0, 0, 0, 0]) for e in again.episodes[0]] == [0, 1, 2]


# ---------------------------------------------------------------------------------- shapes
def test_imagination_and_acting_shapes_discrete_and_continuous():
    cfg, model, behavior = _parts()
    n = 6
    start = model.initial(n)
    task, tokens = torch.zeros(n, dtype=torch.long), torch.zeros(n, 3, dtype=torch.long)
    feats, actions, reward, cont = behavior.imagine(model, start, task, tokens)
    assert feats.shape == (cfg.behavior.horizon + 1, n, behavior.feat_dim)
    assert actions.shape == (cfg.behavior.horizon, n) and reward.shape == cont.shape == (cfg.behavior.horizon + 1, n)
    policy = PolicyState(model, behavior, n)
    act = policy.act(np.zeros((n, 6), np.float32), np.zeros(n, int), np.zeros((n, 3), int))
    assert act.shape == (n,) and set(act.tolist()) <= {0, 1, 2}
    cfg, model, behavior = _parts(n_tasks=1, task="button-press", obs_mode="state")
    policy = PolicyState(model, behavior, n)
    act = policy.act(np.zeros((n, 39), np.float32), np.zeros(n, int), np.zeros((n, 2), int))
    assert act.shape == (n, 4) and np.abs(act).max() <= 1.0


def _behaviour_batch(model, b=3, t=4, seed=0):
    """Posterior-like start states ``(b, t, ...)`` and the batch fields a behaviour update reads."""
    gen = torch.Generator().manual_seed(seed)
    state = model.initial(b * t)
    state.deter.copy_(torch.randn(state.deter.shape, generator=gen))
    idx = torch.randint(state.stoch.shape[-1], state.stoch.shape[:-1], generator=gen)
    state.stoch.copy_(torch.nn.functional.one_hot(idx, state.stoch.shape[-1]).float())
    post = State(*(getattr(state, f).reshape(b, t, *getattr(state, f).shape[1:]) for f in FIELDS))
    batch = {
        "task": torch.tensor([0, 0, 0][:b]),
        "tokens": torch.zeros(b, 2, dtype=torch.long),
        "cont": torch.ones(b, t),
    }
    return post, batch


def test_dynamics_actor_gradient_is_the_imagined_return_backpropagated_and_nothing_else_moves():
    overrides = ["actor_grad=dynamics", "actor_entropy=0", "imag_starts=0"]
    cfg, model, behavior = _parts(overrides, n_tasks=1, task="button-press", obs_mode="state")
    post, batch = _behaviour_batch(model)
    with torch.no_grad():  # the heads' output layers start at zero: give the return a slope
        for p in [*model.reward_head.parameters(), *behavior.critic.parameters()]:
            p.add_(0.3 * torch.randn(p.shape, generator=torch.Generator().manual_seed(p.numel())))
    opts = behavior.make_optimizers()
    frozen = {k: v.clone() for k, v in model.state_dict().items()}
    actor0 = [p.detach().clone() for p in behavior.actor.parameters()]
    # the reference gradient, from the model's own steps: imagine with reparameterized actions
    # under the same random numbers, then d(-mean(weight * R) / scale) / d(actor)
    flat = State(*(getattr(post, f).flatten(0, 1) for f in FIELDS))
    task, tokens = batch["task"].repeat_interleave(4), batch["tokens"].repeat_interleave(4, 0)
    torch.manual_seed(7)
    ctx, z = model.context(tokens, 12), model.task_vector(task, tokens)
    state, feats, conts = flat, [], []
    for step in range(cfg.behavior.horizon + 1):
        heads, _ = model.features(state, task, tokens, heads=("reward", "cont"), z=z, penalties=False)
        feats.append(heads["reward"])
        conts.append(heads["cont"])
        if step < cfg.behavior.horizon:
            action = behavior.actor.dist(feats[-1]).rsample().clamp(-1, 1)
            state = model.img_step(state, action, ctx)
    feat = torch.stack(feats)
    reward = model.reward_head.mean(model.reward_head(feat))
    cont = torch.sigmoid(model.cont_head(torch.stack(conts))).detach()
    cont[0] = 1.0
    value = behavior.critic.mean(behavior.critic(feat))
    ret = lambda_returns(reward, value, cont, cfg.behavior.discount, cfg.behavior.return_lambda)
    weight = torch.cumprod(torch.cat([torch.ones_like(cont[:1]), cfg.behavior.discount * cont[1:-1]]), 0)
    scale = float(torch.quantile(ret.detach().flatten(), torch.tensor([0.05, 0.95])).diff().clamp(min=1.0))
    expected = torch.autograd.grad(-(weight * ret).mean() / scale, list(behavior.actor.parameters()))
    assert sum(float(g.abs().sum()) for g in expected) > 0  # the return depends on the actions
    torch.manual_seed(7)
    behavior.update(model, post, batch, opts)
    got = [p.grad for p in behavior.actor.parameters()]
    for e, g in zip(expected, got, strict=True):
        torch.testing.assert_close(g, e, rtol=1e-4, atol=1e-6)
    assert all(p.grad is None for p in model.parameters())  # the world model is not pushed by the actor
    assert all(torch.equal(frozen[k], v) for k, v in model.state_dict().items())
    assert any(not torch.equal(a, p) for a, p in zip(actor0, behavior.actor.parameters(), strict=True))


def test_reinforce_actor_gradient_does_not_reach_through_the_model_and_dynamics_needs_box_actions():
    cfg, model, behavior = _parts(["actor_entropy=0"], n_tasks=1, task="button-press", obs_mode="state")
    post, batch = _behaviour_batch(model)
    behavior.update(model, post, batch, behavior.make_optimizers())
    assert all(p.grad is None for p in model.parameters())
    with pytest.raises(ConfigError, match="actor_grad='dynamics' needs continuous"):
        _parts(["actor_grad=dynamics"])  # CompSynth: Discrete(3)


def test_actor_and_critic_read_only_the_reward_masked_deterministic_units():
    _, model, behavior = _parts()
    closed = torch.zeros(model.groups * model.deter_dim, dtype=torch.bool)
    closed[::2] = True
    with torch.no_grad():
        model.masks["reward"].b_gate[closed] = -1e6  # these gates never open
    state = model.initial(3)
    state.deter.normal_()
    task, tokens = torch.zeros(3, dtype=torch.long), torch.zeros(3, 3, dtype=torch.long)
    base = Behavior.policy_features(model, state, task, tokens)
    poked = model.initial(3)
    poked.deter.copy_(state.deter)
    poked.deter.reshape(3, -1)[:, closed] += 5.0
    assert torch.equal(base, Behavior.policy_features(model, poked, task, tokens))  # closed units unseen
    poked.deter.reshape(3, -1)[:, ~closed] += 5.0
    assert not torch.equal(base, Behavior.policy_features(model, poked, task, tokens))


def test_zero_shot_task_embedding_map_mean_and_new_row():
    _, model, _ = _parts()
    tokens = torch.tensor([[0, 1, 2]])
    z = model.task_vector(torch.tensor([-1]), tokens)
    assert torch.allclose(z, model.task_from_tokens(tokens))
    model.zero_shot = "mean"
    assert torch.allclose(model.task_vector(torch.tensor([-1]), tokens), model.task_embedding.weight.mean(0))
    model.zero_shot = "map"
    row = model.add_task(tokens[0])
    assert row == 2 and model.task_embedding.num_embeddings == 3
    assert torch.allclose(model.task_vector(torch.tensor([row])), z)


def test_unfactorized_baselines_with_and_without_token_conditioning():
    _, plain, _ = _parts(["factorized=false"])
    _, tokens, _ = _parts(["factorized=false", "baseline_tokens=true"])
    assert plain.cfg.variant == "dreamerv3" and tokens.cfg.variant == "dreamerv3+tokens"
    assert not hasattr(plain, "token_embedding") and not hasattr(plain, "task_embedding")
    assert hasattr(tokens, "token_embedding") and hasattr(tokens, "task_embedding") and not hasattr(tokens, "mine")
    assert tokens.groups == plain.groups == 1


# ---------------------------------------------------------------------------------- runs
@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("wm3c") / "run"
    done = _wm3c(*_tiny_args(out, 300, "eval_every=150", "seed=4"))
    assert done.returncode == 0, done.stderr
    return out


def test_tiny_run_writes_checkpoint_logs_and_evaluation_reports(tiny_run):
    rows = [json.loads(line) for line in (tiny_run / "metrics.jsonl").read_text().splitlines()]
    losses = [r["loss/total"] for r in rows if "loss/total" in r]
    assert losses and np.isfinite(losses).all()
    assert any("behavior/actor_loss" in r for r in rows)
    evals = sorted((tiny_run / "evals").glob("*-train.json"))
    assert [p.name for p in evals] == ["step000000150-train.json", "step000000300-train.json"]
    report = json.loads(evals[-1].read_text())
    assert {e["task"] for e in report["episodes"]} == set(TWO.split(","))
    # the protocol's evaluation seed 0 for every training seed (paired episodes), the run named by its seed
    assert {(e["seed"], e["run"]) for e in report["episodes"]} == {(0, "seed4")}
    payload = torch.load(tiny_run / "checkpoint.pt", weights_only=False)
    assert payload["step"] == 300 and payload["extra"]["replay_added"] == len(list((tiny_run / "replay").glob("*.npz")))


def _tensors(tree, prefix=""):
    if isinstance(tree, dict):
        return {k: v for key, sub in tree.items() for k, v in _tensors(sub, f"{prefix}/{key}").items()}
    return {prefix: tree} if isinstance(tree, torch.Tensor) else {}


def test_a_run_is_repeated_by_its_seed_whatever_drew_random_numbers_before(tiny_run, tmp_path):
    """The same command gives the same checkpoint: parameters, optimizer and every generator's state."""
    import random

    random.seed(99), np.random.seed(99), torch.manual_seed(99)  # what an earlier caller may have left
    again = tmp_path / "again"
    done = _wm3c(*_tiny_args(again, 300, "eval_every=150", "seed=4"))
    assert done.returncode == 0, done.stderr
    first, second = (torch.load(r / "checkpoint.pt", weights_only=True) for r in (tiny_run, again))
    a, b = _tensors(first), _tensors(second)
    assert a.keys() == b.keys() and len(a) > 100
    assert [k for k in a if not torch.equal(a[k], b[k])] == []
    assert first["rng"]["python"] == second["rng"]["python"]


def test_plot_draws_the_evaluated_returns_of_runs_grouped_by_label(tiny_run, tmp_path):
    from agents.wm3c.curves import load_curves, plot_runs

    rows = [json.loads(line) for line in (tiny_run / "metrics.jsonl").read_text().splitlines()]
    evals = {r["step"]: r["eval/train_return"] for r in rows if "eval/train_return" in r}
    curves = load_curves([f"a={tiny_run}", f"a={tiny_run}"], "return")
    assert curves["a"]["train"] == {s: [pytest.approx(v)] * 2 for s, v in evals.items()}  # from evals/*.json
    assert set(curves["a"]) >= {"train", "test", "task/synth-000"}
    written = plot_runs([str(tiny_run)], tmp_path / "c.png")  # auto: return on CompSynth
    assert [p.name for p in written] == ["c.png", "c-tasks.png"]
    assert all(p.read_bytes()[:4] == b"\x89PNG" for p in written)


def test_compenv_eval_loads_a_wm3c_run(tiny_run, tmp_path):
    from compenv.cli import main

    out = tmp_path / "report.json"
    assert (
        main(
            [
                "eval",
                "--agent",
                f"wm3c:{tiny_run}",
                "--split",
                "synthetic",
                "--phase",
                "test",
                "--episodes",
                "1",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    report = compenv.Report.from_json(out)
    assert len(report.tasks) == 3 and "wm3c(" in report.stamp["agent"]
    assert "zero_shot=map" in report.stamp["agent"]


def test_score_heldout_writes_each_tasks_score_between_random_and_the_planner(tiny_run, tmp_path, capsys):
    """scripts/score_heldout.py: each row is (agent - random) / (planner - random), per task, from the reports."""
    import csv

    from project_paths import load_script

    from compenv.eval.references import evaluate_references, write_references

    refs, out, reports = tmp_path / "refs", tmp_path / "rows.csv", tmp_path / "reports"
    tasks = ["synth-000", "synth-012"]  # a train task and an unseen recombination
    write_references(evaluate_references("synthetic", 2, 3, tasks=tasks, progress=False, process_seed=0), refs)
    args = ["--refs", str(refs), "--run", str(tiny_run), "--seed", "4", "--draw", "0", "--constant",
            "--policy", "actor=", "--policy", "plan=?policy=plan&plan_horizon=1",
            "--reports", str(reports), "--out", str(out)]  # fmt: skip
    script = load_script("scripts/score_heldout.py")
    assert script.main(args) == 0
    before = {p.name: p.read_bytes() for p in (out, *reports.iterdir())}
    for changed, message in [
        ([], "exists"),  # --out, and --reports' files, are not written over without --force
        (["--out", str(tmp_path / "new.csv")], "--reports"),
        (["--out", str(tmp_path / "new.csv"), "--reports", str(tmp_path / "r2"), "--draw", "5"], "not --draw 5"),
        (["--out", str(tmp_path / "new.csv"), "--reports", str(tmp_path / "r2"), "--policy", "actor=?stochastic"],
         "each must be given once"),
    ]:  # fmt: skip
        assert script.main(args + changed) == 2
        assert message in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in (out, *reports.iterdir())} == before
    assert not (tmp_path / "new.csv").exists() and not (tmp_path / "r2").exists()

    def mean_return(path, task):
        episodes = [e for e in json.loads(path.read_text())["episodes"] if e["task"] == task]
        assert len(episodes) == 2 and {e["seed"] for e in episodes} == {3}
        return np.mean([e["episode_return"] for e in episodes])

    rows = {(r["policy"], r["phase"], r["task"]): float(r["score"]) for r in csv.DictReader(out.open())}
    cells = (("test", tasks[1]), ("train", tasks[0]))
    assert sorted(rows) == [(p, phase, t) for p in ("actor", "constant", "plan") for phase, t in cells]
    for (policy, phase, task), score in rows.items():
        agent = refs / f"constant-per-task-{phase}.json" if policy == "constant" else reports / f"{policy}-{phase}.json"
        low, high = (mean_return(refs / f"{name}-{phase}.json", task) for name in ("random", "planner"))
        assert score == pytest.approx((mean_return(agent, task) - low) / (high - low), abs=1e-5)
    assert rows["actor", "train", tasks[0]] != rows["plan", "train", tasks[0]]  # the two policies were both run


def test_an_evaluation_gives_the_same_episodes_whatever_drew_random_numbers_before(tiny_run):
    """The agent samples its latents (and, stochastic, its actions) from a stream of its own, seeded
    by the run's seed, the task and the episode's number: two evaluations give the same records
    although torch's global generator is in another state each time, and acting leaves it as it was."""
    from agents.wm3c.agent import load_agent

    def records(agent, global_seed, batched):
        torch.manual_seed(global_seed)
        before = torch.get_rng_state()
        report = compenv.evaluate(
            agent, "synthetic", phase="train", tasks=TWO.split(","), episodes=2, seed=3, progress=False, batched=batched
        )
        assert torch.equal(torch.get_rng_state(), before)  # the caller's stream is untouched
        return [(e.task, e.episode, e.episode_return) for e in report.episodes]

    for arg in (str(tiny_run), f"{tiny_run}?stochastic", f"{tiny_run}?policy=plan&plan_horizon=2"):
        for batched in (True, False):
            first = records(load_agent(arg), 0, batched)
            assert records(load_agent(arg), 12345, batched) == first
            assert len({r for _, _, r in first}) == 4  # four episodes, four returns


def test_a_checkpoint_that_would_run_code_is_refused_on_load_and_resume(tiny_run, tmp_path, crafted_checkpoint):
    import shutil

    from agents.wm3c.agent import load_agent

    hostile, marker = tmp_path / "run", tmp_path / "written-by-the-checkpoint"
    shutil.copytree(tiny_run, hostile)
    crafted_checkpoint(hostile / "checkpoint.pt", marker, fmt=1, agent="wm3c")
    with pytest.raises(CheckpointError, match=r"was not loaded: .*\(io\.open\).*could run code"):
        load_agent(hostile)
    done = _wm3c(*_tiny_args(hostile, 400, "eval_every=150", "seed=4"), "--resume")
    assert done.returncode == 2 and "was not loaded" in done.stderr and "Traceback" not in done.stderr, done.stderr
    assert not marker.exists()


def test_a_run_written_with_the_flat_config_of_older_versions_loads_after_migration(tiny_run, tmp_path):
    """Runs saved before the config had sections (flat config.yaml and checkpoint config) are refused
    naming ``wm3c migrate``; migrated, they load, act, stamp and plot as the run itself."""
    import json
    import shutil

    import yaml

    from agents.wm3c.agent import load_agent
    from agents.wm3c.cli import main as wm3c
    from agents.wm3c.curves import load_curves

    new = load_agent(tiny_run)
    old_run = tmp_path / "old"
    shutil.copytree(tiny_run, old_run)
    flat = new.cfg.flat()
    assert "deter" in flat and "model" not in flat
    payload = torch.load(old_run / "checkpoint.pt", weights_only=True)
    payload["config"], payload["format"] = flat, 2
    torch.save(payload, old_run / "checkpoint.pt")
    (old_run / "config.yaml").write_text(yaml.safe_dump(flat, sort_keys=False))
    info = json.loads((old_run / "run.json").read_text())
    del info["format"]
    (old_run / "run.json").write_text(json.dumps(info))
    with pytest.raises(CheckpointError, match="wm3c migrate"):
        load_agent(old_run)
    assert wm3c(["migrate", str(old_run)]) == 0
    old = load_agent(old_run)
    assert old.cfg == new.cfg and old.describe() == new.describe()
    env = compenv.make("synth-000")
    obs, _ = env.reset(seed=0)
    env.close()
    for agent in (new, old):
        agent.reset("synth-000")
    assert old.act(obs) == new.act(obs)
    assert set(load_curves([str(old_run)], "return")) == {"wm3c"}  # the label: the variant, from config.yaml


def test_adaptation_trains_only_the_dynamics_part(tiny_run):
    from agents.wm3c.agent import load_agent

    agent = load_agent(tiny_run)
    before = {k: v.clone() for k, v in agent.model.state_dict().items()}
    env = compenv.make("synth-012")
    env.reset(seed=0)
    agent.adapt("synth-012", env, 120)
    after = agent.model.state_dict()
    adaptation = agent._adapt
    # synth-012's tokens: l1=0 and l2=1 appear in synth-000/synth-111, l3=2 in neither -> one novel row
    assert adaptation.novel_rows == [int(agent.model.token_offsets[2]) + 2]
    for name in adaptation.frozen:
        assert torch.equal(before[name], after[name]), name
    moved = [n for n in adaptation.trained if n in before and not torch.equal(before[n], after[n])]
    assert any(n.startswith("post_") for n in moved) and any(n.startswith("gru_") for n in moved)
    assert any(n.startswith("img_") for n in moved)
    rows = (before["token_embedding.weight"] != after["token_embedding.weight"]).any(1).nonzero().flatten().tolist()
    assert rows == adaptation.novel_rows
    assert after["task_embedding.weight"].shape[0] == 3 and agent.tasks[-1] == "synth-012"
    assert agent.task_id("synth-012") == 2 and agent.adapted_steps == 120
    assert adaptation.cfg.sparsity.sparsity_rate == 0.35 and adaptation.cfg.mine.mine_maximize_after == 0


def test_an_adaptation_repeats_whatever_the_callers_torch_state(tiny_run):
    from agents.wm3c.agent import load_agent

    adapted = []
    for caller_seed in (1, 2):  # the caller's global stream differs; the adaptation must not
        agent = load_agent(tiny_run)
        env = compenv.make("synth-012")
        env.reset(seed=0)
        torch.manual_seed(caller_seed)
        caller_state = torch.get_rng_state()
        agent.adapt("synth-012", env, 120)
        assert torch.equal(torch.get_rng_state(), caller_state)  # and leaves it as it was
        adapted.append(agent.model.state_dict())
    for name, value in adapted[0].items():
        assert torch.equal(value, adapted[1][name]), name


def test_full_adaptation_trains_the_encoder_and_decoders_too(tiny_run):
    from agents.wm3c.agent import load_agent

    agent = load_agent(f"{tiny_run}?full")
    before = agent.model.encoder.state_dict()
    env = compenv.make("synth-012")
    env.reset(seed=0)
    agent.adapt("synth-012", env, 120)
    assert agent._adapt.frozen == []
    assert any(not torch.equal(before[k], v) for k, v in agent.model.encoder.state_dict().items())


def test_agent_errors_name_the_value_and_what_is_allowed(tiny_run):
    from agents.wm3c.agent import load_agent

    agent = load_agent(tiny_run)
    agent.reset("synth-000")
    with pytest.raises(ValueError, match=r"shape \(6,\), got \(39,\)"):
        agent.act(np.zeros(39, np.float32))
    with pytest.raises(ValueError, match="family"):
        agent.reset("button-press")
    with pytest.raises(ValueError, match="unknown wm3c agent option 'fast'"):
        load_agent(f"{tiny_run}?fast")
    with pytest.raises(ValueError, match="plan_ options in .* need policy=plan"):
        load_agent(f"{tiny_run}?plan_horizon=2")
    with pytest.raises(ValueError, match="plan_horizon=9 with 3 actions searches 19683 sequences"):
        load_agent(f"{tiny_run}?policy=plan&plan_horizon=9")
    planner = load_agent(f"{tiny_run}?policy=plan&plan_horizon=2&plan_value=false")
    assert planner.describe().endswith(", policy=plan(horizon=2, value=false, tasks=all))")
    assert planner.clone().plan == planner.plan
    cfg = load_wm3c_config("tiny", ["encoder=cnn"])
    env = compenv.make("synth-000")
    with pytest.raises(ValueError, match="need encoder mlp"):
        build_agent_parts(cfg, env.observation_space, env.action_space, 1, "synthetic")


@pytest.mark.slow
def test_a_killed_training_resumes_from_its_checkpoint(tmp_path):
    out = tmp_path / "run"
    args = _tiny_args(out, 800)
    proc = subprocess.Popen(
        [sys.executable, "-m", "agents.wm3c.cli", *args],
        env={**os.environ, "OMP_NUM_THREADS": "1"},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    ckpt = out / "checkpoint.pt"
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        if ckpt.exists() and torch.load(ckpt, weights_only=False)["step"] >= 200:
            break
        time.sleep(0.5)
    assert proc.poll() is None, "training ended before it could be killed"
    time.sleep(1.0)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    killed_at = torch.load(ckpt, weights_only=False)["step"]
    assert 200 <= killed_at < 800
    done = _wm3c(*args, "--resume")
    assert done.returncode == 0, done.stderr
    payload = torch.load(ckpt, weights_only=False)
    assert payload["step"] == 800
    files = sorted(int(p.stem) for p in (out / "replay").glob("*.npz"))
    assert files == list(range(payload["extra"]["replay_added"]))  # no gap, no file from after the kill
    assert payload["extra"]["episodes"] >= 12  # 50-step episodes on two tasks: 16 without the kill
    steps = [json.loads(line)["step"] for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert steps == sorted(steps) and len(steps) == len(set(steps)) and steps[-1] == 800


@pytest.mark.slow
def test_intervene_on_a_trained_pixel_run(tmp_path):
    out = tmp_path / "pix"
    done = _wm3c(
        "train",
        "--split",
        "wm3c",
        "--tasks",
        "button-press,door-close",
        "--preset",
        "tiny",
        "--steps",
        "120",
        "--env",
        "size=16",
        "--set",
        "eval_every=0",
        "--set",
        "prefill=40",
        "--out",
        str(out),
        "--no-progress",
    )
    assert done.returncode == 0, done.stderr
    payload = torch.load(out / "checkpoint.pt", weights_only=False)
    assert payload["extra"]["meta"]["env_kwargs"] == {"size": 16}
    from agents.wm3c.intervene import intervene

    result = intervene(str(out), "button-press", "door-close", str(tmp_path / "grid.png"))
    change = result["mean_abs_pixel_change"]
    assert change["original"] == 0.0 and change["object swapped"] > 0 and change["verb swapped"] > 0
    assert set(result["gap_left"]) == {"object swapped", "verb swapped"}
    assert (tmp_path / "grid.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_gap_left_measures_how_far_a_swap_moved_toward_the_other_task():
    from agents.wm3c.intervene import gap_left

    rng = np.random.default_rng(0)
    original = rng.uniform(0, 1, (2, 4, 4, 3))
    assert gap_left(original, original) == {"column 0": 1.0, "column 1": 1.0}  # nothing moved
    assert gap_left(original[::-1], original) == {"column 0": 0.0, "column 1": 0.0}  # each drew the other
    half = np.stack([(original[0] + original[1]) / 2, original[1]])  # column 0 halfway, column 1 unmoved
    assert gap_left(half, original) == pytest.approx({"column 0": 0.5, "column 1": 1.0})


def test_plot_draws_the_reference_agents_as_lines_checked_against_the_runs_episodes(tiny_run, tmp_path, monkeypatch):
    import agents.wm3c.curves as curves
    from compenv.cli import main
    from compenv.eval.report import Report

    test_tasks = sorted(
        {e["task"] for e in json.loads(next((tiny_run / "evals").glob("*-test.json")).read_text())["episodes"]}
    )
    refs = tmp_path / "refs"
    common = ["references", "--split", "synthetic", "--episodes", "2", "--tasks", ",".join([TWO, *test_tasks])]
    assert main([*common, "--out", str(refs)]) == 0
    lines = curves.load_reference_lines(refs, [str(tiny_run)])
    planner = Report.from_json(refs / "planner-train.json")
    by_task = {t: np.mean([e.episode_return for e in planner.episodes if e.task == t]) for t in TWO.split(",")}
    assert lines["train"]["planner"] == pytest.approx(np.mean(list(by_task.values())), rel=1e-6)
    assert lines["task/synth-000"]["planner"] == pytest.approx(by_task["synth-000"], rel=1e-6)
    assert set(lines["test"]) == {"random", "constant:single", "constant:per-task", "planner"}
    figures = []
    monkeypatch.setattr(curves, "write_png", lambda fig, path: figures.append(fig) or Path(path))
    curves.plot_runs([str(tiny_run)], tmp_path / "c.png", references=refs)
    labels = [line.get_label() for line in figures[0].axes[0].get_lines()]
    assert {"random", "best constant action", "each task's best constant action", "planner"} <= set(labels)
    # references of another process are refused, naming the settings
    other = tmp_path / "other"
    assert main([*common, "--env", "process_seed=5", "--out", str(other)]) == 0
    with pytest.raises(ValueError, match="other environment settings"):
        curves.load_reference_lines(other, [str(tiny_run)])
