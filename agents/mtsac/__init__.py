"""MT-SAC: the paper's visual multi-task SAC baseline, on Stable-Baselines3.

SB3's ``SAC`` on ``{"pixels", "tokens"}`` observations (the task given by its verb and object
tokens, never an index), a pixel encoder trained by the critic loss with random-shift
augmentation, one entropy temperature per task, and a task-balanced replay that stores each
frame once. ``mtsac train|adapt|adapt-all`` (see :mod:`agents.mtsac.cli`); ``compenv eval --agent
mtsac:runs/NAME`` evaluates a run through the ``compenv.agents`` entry point.
"""

from agents.mtsac.config import PRESETS_FILE, EncoderConfig, MTSACConfig

__all__ = ["PRESETS_FILE", "EncoderConfig", "MTSACConfig", "load_agent", "train"]


def __getattr__(name: str):
    # torch and SB3 load only when training or an agent is asked for
    if name == "train":
        from agents.mtsac.train import train

        return train
    if name == "load_agent":
        from agents.mtsac.agent import load_agent

        return load_agent
    raise AttributeError(f"module 'agents.mtsac' has no attribute {name!r}")
