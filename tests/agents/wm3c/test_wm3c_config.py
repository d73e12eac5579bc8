"""WM3C's config by sections: presets, flat and dotted overrides, errors, and the migration of saved
configs of the older layouts.

``data/wm3c-control-s1/`` holds what an older version (the flat config, before the sections) wrote
and stamped: ``config.yaml`` of the run ``wm3c train --split synthetic --preset control --steps 36000
--seed 1 --set eval_every=6000`` (runs/control/wm3c-s1), and ``stamp.txt``, the agent stamp
(``describe()``) of ``compenv eval --agent wm3c:RUN --split synthetic --phase test`` on that run.
"""

from __future__ import annotations

import dataclasses

import pytest
import torch
import yaml
from project_paths import DATA as TEST_DATA

import compenv
from agents.common import CheckpointError, ConfigError, RunDir, RunDirError, config_to_dict
from agents.wm3c.config import (
    ADDED_KEYS,
    FLAT_KEYS,
    PRESETS_FILE,
    SECTIONS,
    WM3CConfig,
    load_wm3c_config,
    nest_keys,
    wm3c_config_from_dict,
)
from agents.wm3c.migrate import upgrade_config

DATA = TEST_DATA / "wm3c-control-s1"


def test_a_flat_config_of_an_older_run_loads_into_the_sections():
    flat = yaml.safe_load((DATA / "config.yaml").read_text())
    assert "model" not in flat and flat["deter"] == 32  # the old layout: every key at the top
    cfg = wm3c_config_from_dict(upgrade_config(flat))
    # the run was made with: --preset control --steps 36000 --seed 1 --set eval_every=6000, when the
    # masks' gate keys did not exist: the config lacks them and loads their older behaviour
    legacy = ["gate_init=1.0", "gate_lr=null"]
    assert cfg == load_wm3c_config("control", ["steps=36000", "seed=1", "eval_every=6000", *legacy])
    assert (cfg.sparsity.gate_init, cfg.sparsity.gate_lr) == (1.0, None)
    assert (cfg.model.deter, cfg.model.stoch, cfg.model.classes, cfg.model.encoder) == (32, 4, 8, "mlp")
    assert (cfg.run.steps, cfg.run.seed, cfg.run.eval_every, cfg.run.prefill) == (36000, 1, 6000, 2400)
    assert (cfg.behavior.actor_units, cfg.behavior.imag_starts, cfg.mine.mine_hidden) == (64, 256, 32)
    # every value, in the old order; keys added since (offline.process_seed, ...) take their defaults
    new = {
        "process_seed": 0,
        "eval_seed": 0,
        "gate_init": 1.0,
        "gate_lr": None,
        "mine_max_input": "features",
        "snapshot_every": 0,
        "process_config": {},
        "actor_grad": "reinforce",
        "initial_state": "zeros",
        "action_bound": "clamp",
        "actor_detach_input": False,
        "critic_replay": 0.0,
        "return_norm": "shared",
        "behavior_eps": None,
        "behavior_grad_clip": None,
        "eval_policy": "mode",
        # the MAE's keys (encoder mae): at their defaults
        **{k: v for k, v in ADDED_KEYS.items() if k.startswith(("mae_", "vit_")) or k == "adapt_vit"},
        "advantage_norm": "none",
    }
    assert len(new) == 42  # 16 keys before the MAE, 25 of it (22, then 3 more), advantage_norm
    assert {k: v for k, v in cfg.flat().items() if k not in new} == flat
    assert [k for k in cfg.flat() if k not in new] == list(flat)
    assert {k: cfg.flat()[k] for k in new} == new
    assert wm3c_config_from_dict(config_to_dict(cfg)) == cfg  # and the sectioned dict round-trips


def test_the_agent_stamp_is_the_one_older_versions_wrote():
    """Report.merge compares stamps: evaluations of old and new versions of one run must merge."""
    from agents.wm3c.agent import WM3CAgent
    from agents.wm3c.loop import build_agent_parts

    cfg = wm3c_config_from_dict(upgrade_config(yaml.safe_load((DATA / "config.yaml").read_text())))
    tasks = [t.name for t in compenv.load_split("synthetic").tasks("train")]
    env = compenv.make(tasks[0], process_seed=2, process_config={"action_strength": 2.0})
    try:
        model, behavior = build_agent_parts(cfg, env.observation_space, env.action_space, len(tasks), "synthetic")
    finally:
        env.close()
    agent = WM3CAgent(model, behavior, cfg, tasks, "synthetic")
    assert agent.describe() == (DATA / "stamp.txt").read_text().strip()


def test_flat_and_dotted_overrides_agree_and_the_public_flags_work():
    flat = load_wm3c_config("tiny", ["factorized=false", "eval_every=6000", "baseline_tokens=true", "lr=3e-4"])
    dotted = load_wm3c_config(
        "tiny", ["model.factorized=false", "run.eval_every=6000", "model.baseline_tokens=true", "optim.lr=3e-4"]
    )
    mapping = load_wm3c_config(
        "tiny", {"factorized": False, "run.eval_every": 6000, "model": {"baseline_tokens": True}, "lr": 3e-4}
    )
    assert flat == dotted == mapping
    assert (flat.model.factorized, flat.run.eval_every, flat.optim.lr, flat.variant) == (
        False,
        6000,
        3e-4,
        "dreamerv3+tokens",
    )
    assert load_wm3c_config("tiny").run.eval_every == 100000  # paper's, which tiny inherits


def test_a_base_preset_is_merged_section_by_section():
    paper, small = load_wm3c_config("paper"), load_wm3c_config("small")
    assert (small.model.deter, small.model.cnn_depth) == (256, 24)  # small's own model keys
    assert (small.model.layers, small.model.encoder, small.model.image_size) == (2, "auto", 64)  # paper's
    assert small.mine.mine_optimize_after == paper.mine.mine_optimize_after == 0
    assert (small.behavior.actor_units, small.behavior.horizon) == (256, 15)


#: DreamerV3's recipe keys that the ``state`` preset sets (docs/wm3c.md, "The agent"); every other
#: preset leaves them at the config's defaults
STATE_RECIPE = {
    "actor_grad": "auto",
    "action_bound": "rescale",
    "actor_detach_input": True,
    "actor_entropy": 3e-3,
    "behavior_eps": 1e-5,
    "behavior_grad_clip": 100.0,
    "initial_state": "learned",
}


def test_only_the_state_preset_departs_from_the_recipe_keys_defaults_and_as_documented():
    defaults = WM3CConfig().flat()
    presets = yaml.safe_load(PRESETS_FILE.read_text())
    assert "state" in presets and len(presets) > 1
    for name in presets:
        flat = load_wm3c_config(name).flat()
        got = {key: flat[key] for key in STATE_RECIPE}
        expected = STATE_RECIPE if name == "state" else {key: defaults[key] for key in STATE_RECIPE}
        assert got == expected, name
    assert all(defaults[key] != value for key, value in STATE_RECIPE.items())  # each is a departure


def test_config_key_errors_name_the_key_and_what_is_allowed():
    with pytest.raises(ConfigError, match=r"unknown WM3C config key 'dter' \(did you mean 'deter'\?\).*model: "):
        load_wm3c_config("tiny", ["dter=1"])
    with pytest.raises(ConfigError, match=r"model\.mine_lr; mine_lr is a key of mine \(mine\.mine_lr\)"):
        load_wm3c_config("tiny", ["model.mine_lr=1"])
    with pytest.raises(ConfigError, match=r"model\.dter \(did you mean 'deter'\?\); section model has: factorized"):
        load_wm3c_config("tiny", ["model.dter=1"])
    with pytest.raises(ConfigError, match=r"'model' is a section; give its keys as model\.KEY=VALUE.*got '3'"):
        load_wm3c_config("tiny", ["model=3"])
    with pytest.raises(ConfigError, match=r"model\.deter is given twice"):
        load_wm3c_config("tiny", ["deter=1", "model.deter=2"])
    with pytest.raises(ConfigError, match=r"sparsity\.sparsity_rate must be in \[0, 1\), got 1\.5"):
        load_wm3c_config("tiny", ["sparsity_rate=1.5"])
    with pytest.raises(ConfigError, match=r"behavior\.discount must be in \[0, 1\], got 2\.0"):
        load_wm3c_config("tiny", ["behavior.discount=2"])


def test_a_key_in_two_sections_must_be_dotted():
    @dataclasses.dataclass
    class Net:
        width: int = 1
        lr: float = 0.1

    @dataclasses.dataclass
    class Critic:
        lr: float = 0.2

    sections = {"net": Net, "critic": Critic}
    assert nest_keys({"width": 3, "critic": {"lr": 1.0}}, sections) == {"net": {"width": 3}, "critic": {"lr": 1.0}}
    with pytest.raises(
        ConfigError, match=r"'lr' is ambiguous \(in sections net, critic\): write net\.lr or critic\.lr"
    ):
        nest_keys({"lr": 1.0}, sections)


def test_every_key_is_in_one_section_and_listed_once_in_flat_keys():
    """What keeps keys by themselves (``--set deter=64``) and the flat layout's migration working: no key in two
    sections."""
    keys = [f.name for cls in SECTIONS.values() for f in dataclasses.fields(cls)]
    assert len(keys) == len(set(keys)) == len(FLAT_KEYS) and set(FLAT_KEYS) == set(keys)
    assert not set(SECTIONS) & set(keys)  # a section's name is never a key's
    assert [f.name for f in dataclasses.fields(WM3CConfig)] == list(SECTIONS)


def test_replace_takes_keys_by_themselves_or_dotted_and_checks_them():
    cfg = load_wm3c_config("tiny")
    other = cfg.replace({"run.device": "meta"}, sparsity_rate=0.35)
    assert (other.run.device, other.sparsity.sparsity_rate, cfg.run.device, cfg.sparsity.sparsity_rate) == (
        "meta",
        0.35,
        "cpu",
        0.25,
    )
    with pytest.raises(ConfigError, match="sparsity_rate"):
        cfg.replace(sparsity_rate=1.5)


def _as_older_version_wrote(run: RunDir) -> None:
    """Make ``run`` look as an older version wrote it: run.json without a format, flat config.yaml and a
    checkpoint of format 2 with the flat config."""
    import json

    flat = wm3c_config_from_dict(run.config()).flat()
    run.config_path.write_text(yaml.safe_dump(flat, sort_keys=False))
    info = run.info()
    del info["format"]
    run.info_path.write_text(json.dumps(info))
    payload = torch.load(run.checkpoint_path, weights_only=True)
    payload["config"], payload["format"] = flat, 2
    torch.save(payload, run.checkpoint_path)


def _sequences(e=6, t=10):
    from agents.wm3c.fit import Sequences

    g = torch.Generator().manual_seed(3)
    return Sequences(
        obs=torch.randn(e, t, 6, generator=g),
        prev_action=torch.nn.functional.one_hot(torch.randint(0, 3, (e, t), generator=g), 3).float(),
        reward=torch.randn(e, t, generator=g),
        cont=torch.ones(e, t),
        task=torch.randint(0, 5, (e,), generator=g),
        tokens=torch.randint(0, 3, (e, 3), generator=g),
    )


def test_a_run_folder_of_the_flat_layout_is_refused_until_migrated_then_resumes_as_if_never_stopped(tmp_path):
    from agents.wm3c.cli import main as wm3c
    from agents.wm3c.fit import RESUMABLE_KEYS, create_run, fit, load_model
    from agents.wm3c.world_model import WorldModel

    def model(*overrides):
        cfg = load_wm3c_config("tiny", ["encoder=mlp", *overrides])
        torch.manual_seed(0)
        return WorldModel(cfg, (6,), 3, 5, [3, 3, 3]), cfg

    data = _sequences()
    straight, cfg20 = model("steps=20")
    fit(straight, data, cfg20, create_run(tmp_path / "a", cfg20, False, RESUMABLE_KEYS), progress=False)
    first, cfg10 = model("steps=10")
    run = create_run(tmp_path / "r", cfg10, False, RESUMABLE_KEYS)
    fit(first, data, cfg10, run, progress=False)
    _as_older_version_wrote(run)
    resumed, _ = model("steps=20")
    with pytest.raises(RunDirError, match=r"run folder of format 1.*run `wm3c migrate .*r` to bring it"):
        create_run(tmp_path / "r", cfg20, True, RESUMABLE_KEYS)
    with pytest.raises(CheckpointError, match=r"has checkpoint format 2.*run `wm3c migrate .*checkpoint\.pt`"):
        load_model(run.checkpoint_path, resumed, cfg20)
    assert "model" not in run.config()  # refused: the old folder is as it was
    assert wm3c(["migrate", str(run.path)]) == 0
    assert run.config() == config_to_dict(cfg10)  # by sections now
    other, cfg_other = model("steps=20", "deter=8")
    with pytest.raises(
        RunDirError,
        match=r"mismatched keys: model\.deter \(model\.deter: the run's 16, now 8\).*--set model\.deter=16\)",
    ):
        create_run(tmp_path / "r", cfg_other, True, RESUMABLE_KEYS)
    with pytest.raises(CheckpointError, match=r"mismatched keys: model\.deter$"):
        load_model(run.checkpoint_path, other, cfg_other)
    assert load_model(run.checkpoint_path, resumed, cfg20) == 10
    again = create_run(tmp_path / "r", cfg20, True, RESUMABLE_KEYS)
    fit(resumed, data, cfg20, again, resume=True, progress=False)
    assert int(resumed.step) == 20
    for (name, a), (_, b) in zip(straight.state_dict().items(), resumed.state_dict().items(), strict=True):
        assert torch.equal(a, b), name  # resumed from the migrated checkpoint as if never stopped


def test_the_migration_fills_each_added_key_at_the_value_the_run_had():
    from agents.wm3c.migrate import upgrade_config

    current = config_to_dict(load_wm3c_config("tiny"))
    saved = config_to_dict(load_wm3c_config("tiny"))
    del saved["behavior"]["actor_grad"], saved["mine"]["mine_max_input"]  # as written before these keys
    kept = {name: dict(values) for name, values in saved.items()}
    assert upgrade_config(saved) == current and upgrade_config(current) == current
    assert saved == kept  # the saved config is not filled in place
    assert upgrade_config(load_wm3c_config("tiny", ["actor_grad=dynamics"]).flat())["behavior"]["actor_grad"] == (
        "dynamics"  # a key that is there keeps its value
    )


def test_a_run_folder_written_before_a_key_existed_resumes_after_migration_and_a_changed_key_is_refused(tmp_path):
    import json

    from agents.common import RunDir, RunDirError, config_to_dict
    from agents.wm3c.cli import main as wm3c
    from agents.wm3c.fit import create_run

    cfg = load_wm3c_config("tiny")
    old = config_to_dict(cfg)
    del old["behavior"]["actor_grad"]  # the run's config.yaml, as written before the key existed
    run = RunDir.create(tmp_path / "run", agent="wm3c", config=old)
    run.info_path.write_text(json.dumps({k: v for k, v in run.info().items() if k != "format"}))
    with pytest.raises(RunDirError, match="wm3c migrate"):
        create_run(tmp_path / "run", cfg, True, ())
    assert wm3c(["migrate", str(run.path)]) == 0
    with pytest.raises(RunDirError, match="actor_grad"):
        create_run(tmp_path / "run", load_wm3c_config("tiny", ["actor_grad=dynamics"]), True, ())
    run = create_run(tmp_path / "run", cfg, True, ())
    assert run.config()["behavior"]["actor_grad"] == "reinforce"  # the behaviour it had


def test_the_command_lines_help_and_usage_errors_do_not_import_torch():
    import subprocess
    import sys

    # a fresh interpreter: the package's names are imported on first use, so `wm3c --help` and a
    # usage error answer without the seconds that importing torch takes
    code = (
        "import sys\n"
        "import agents.wm3c.cli as cli\n"
        "for argv in (['--help'], ['train', '--help'], ['train', '--steps', 'x']):\n"
        "    try:\n"
        "        cli.main(argv)\n"
        "    except SystemExit:\n"
        "        pass\n"
        "print('torch' in sys.modules)\n"
        "import agents.wm3c\n"
        "print(agents.wm3c.WorldModel.__name__, 'torch' in sys.modules)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines()[-2:] == ["False", "WorldModel True"], done.stdout[-500:]
    import agents.wm3c

    with pytest.raises(AttributeError, match="no attribute 'NoSuchName'"):
        agents.wm3c.NoSuchName  # noqa: B018
