"""``model.encoder: auto``: the encoder (and image size) follows the observation space.

``wm3c train --split synthetic --preset tiny`` and pixel runs need no ``--set encoder=...``; a run's
config names the resolved encoder, so runs that named ``cnn`` / ``mlp`` resume unchanged.
"""

from __future__ import annotations

import subprocess

import pytest
import yaml
from cli_in_process import run_main

import compenv
from agents.common import ConfigError
from agents.wm3c.cli import main as wm3c_main
from agents.wm3c.config import load_wm3c_config, resolve_encoder
from agents.wm3c.loop import build_agent_parts


def _wm3c(*args: str) -> subprocess.CompletedProcess:
    """``wm3c ARGS`` in this process (tests/cli_in_process.py), reported as by ``subprocess.run``."""
    return run_main(wm3c_main, args)


def test_auto_resolves_to_cnn_at_the_images_size_and_mlp_for_vectors():
    cfg = load_wm3c_config("tiny")
    assert cfg.model.encoder == "auto"
    image = resolve_encoder(cfg, (32, 32, 3))
    assert (image.model.encoder, image.model.image_size) == ("cnn", 32)
    vector = resolve_encoder(cfg, (6,))
    assert (vector.model.encoder, vector.model.image_size) == ("mlp", cfg.model.image_size)
    named = load_wm3c_config("tiny", ["encoder=cnn"])
    assert resolve_encoder(named, (6,)) is named  # a named encoder stays as it is (checked elsewhere)
    with pytest.raises(ConfigError, match=r"shape \(32, 16, 3\)"):
        resolve_encoder(cfg, (32, 16, 3))
    with pytest.raises(ConfigError, match="power of two >= 16 for the CNN, got 12"):
        resolve_encoder(cfg, (12, 12, 3))


@pytest.mark.parametrize("preset", ["paper", "small", "tiny", "synthetic", "control", "state"])
def test_every_preset_builds_on_every_family_it_can_or_says_why_not(preset):
    cfg = load_wm3c_config(preset)
    for task, kwargs in (("synth-000", {}), ("button-press", {"size": 64})):
        env = compenv.make(task, **kwargs)
        try:
            family = env.unwrapped.task.family
            if cfg.model.encoder == "mlp" and family == "metaworld":
                with pytest.raises(ValueError, match=r"image observations of shape \(64, 64, 3\).*encoder=auto"):
                    build_agent_parts(cfg, env.observation_space, env.action_space, 1, family)
                continue
            model, _ = build_agent_parts(cfg, env.observation_space, env.action_space, 1, family)
        finally:
            env.close()
        want = "cnn" if family == "metaworld" else "mlp"
        assert model.cfg.model.encoder == want and type(model.encoder).__name__.startswith(("Image", "Vector"))


def test_train_on_synthetic_and_on_pixels_without_naming_the_encoder(tmp_path):
    synth = tmp_path / "synth"
    sets = ["--set", "eval_every=0", "--set", "log_every=50"]
    proc = _wm3c("train", "--split", "synthetic", "--tasks", "synth-000", "--preset", "tiny", "--steps", "40",
                 *sets, "--out", str(synth), "--no-progress")  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert yaml.safe_load((synth / "config.yaml").read_text())["model"]["encoder"] == "mlp"
    pixels = tmp_path / "pixels"
    args = ["train", "--tasks", "button-press", "--preset", "tiny", "--env", "size=32", *sets, "--no-progress"]
    proc = _wm3c(*args, "--steps", "40", "--out", str(pixels))
    assert proc.returncode == 0, proc.stderr
    model = yaml.safe_load((pixels / "config.yaml").read_text())["model"]
    assert (model["encoder"], model["image_size"]) == ("cnn", 32)  # the image size from the space
    # the run's config names cnn: it resumes under the auto default and under encoder=cnn alike
    proc = _wm3c(*args, "--steps", "80", "--out", str(pixels), "--resume")
    assert proc.returncode == 0, proc.stderr
    proc = _wm3c(*args, "--set", "encoder=mlp", "--steps", "80", "--out", str(tmp_path / "bad"))
    assert proc.returncode == 2 and "need encoder cnn or mae" in proc.stderr and "encoder 'mlp'" in proc.stderr


def test_a_run_that_named_its_encoder_resumes_under_the_auto_default(tmp_path):
    out = tmp_path / "named"
    sets = ["--set", "eval_every=0", "--set", "log_every=50"]
    base = ["train", "--split", "synthetic", "--tasks", "synth-000", "--preset", "tiny", *sets, "--no-progress"]
    assert _wm3c(*base, "--set", "encoder=mlp", "--steps", "40", "--out", str(out)).returncode == 0
    proc = _wm3c(*base, "--steps", "80", "--out", str(out), "--resume")
    assert proc.returncode == 0, proc.stderr
    assert "80 env steps" in proc.stdout
