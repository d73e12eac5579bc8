"""Whether a trained model's observation and action spaces are an environment's, and which ``--env`` makes them so.

A Stable-Baselines3 model stores the spaces it was trained on; evaluating it on envs of other
spaces would fail at the first step, or worse, run on the wrong inputs. :func:`check_model_spaces`
refuses the mismatch before any episode and, for CompMW, names the environment settings
(``obs_mode``, ``size``, ``include_tokens``) under which the env's spaces are the model's.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["SpaceMismatchError", "check_model_spaces", "compmw_settings_for", "spaces_match"]


class SpaceMismatchError(ValueError):
    """A model trained on other observation or action spaces than the evaluated env's."""


def _image_like(space: gym.Space) -> bool:
    return isinstance(space, gym.spaces.Box) and space.dtype == np.uint8 and len(space.shape) == 3


def _channel_last(space: gym.spaces.Box) -> tuple[int, ...]:
    """An image space's shape as (H, W, C): SB3 stores images channel-first once it has transposed them."""
    shape = tuple(space.shape)
    return (shape[1], shape[2], shape[0]) if shape[0] in (1, 3, 4) and shape[-1] not in (1, 3, 4) else shape


def spaces_match(model_space: gym.Space, env_space: gym.Space) -> bool:
    """Whether the env's observations fit the model: same kind, shape and dtype (images channel-first or
    last, as SB3 transposes them itself), and the same keys for Dict spaces."""
    if isinstance(model_space, gym.spaces.Dict) or isinstance(env_space, gym.spaces.Dict):
        if not (isinstance(model_space, gym.spaces.Dict) and isinstance(env_space, gym.spaces.Dict)):
            return False
        if set(model_space.spaces) != set(env_space.spaces):
            return False
        return all(spaces_match(model_space[k], env_space[k]) for k in model_space.spaces)
    if type(model_space) is not type(env_space):
        return False
    if isinstance(model_space, gym.spaces.Discrete):
        return model_space.n == env_space.n
    if isinstance(model_space, gym.spaces.MultiDiscrete):
        return np.array_equal(model_space.nvec, env_space.nvec)
    if _image_like(model_space) and _image_like(env_space):
        return _channel_last(model_space) == _channel_last(env_space)
    return tuple(model_space.shape) == tuple(env_space.shape)


def compmw_settings_for(space: gym.Space) -> dict[str, Any] | None:
    """The CompMW settings whose observation space is ``space`` (``None``: no CompMW setting gives it)."""
    parts = dict(space.spaces) if isinstance(space, gym.spaces.Dict) else None
    if parts is None:
        if _image_like(space):
            parts = {"pixels": space}
        elif isinstance(space, gym.spaces.Box) and tuple(space.shape) == (39,):
            parts = {"state": space}
        else:
            return None
    if not set(parts) <= {"pixels", "state", "tokens"} or not set(parts) & {"pixels", "state"}:
        return None
    out: dict[str, Any] = {"obs_mode": "+".join(k for k in ("pixels", "state") if k in parts)}
    if "pixels" in parts:
        if not _image_like(parts["pixels"]):
            return None
        height, width, _ = _channel_last(parts["pixels"])
        out["size"] = height if height == width else [height, width]
    if "state" in parts and tuple(parts["state"].shape) != (39,):
        return None
    out["include_tokens"] = "tokens" in parts
    return out


def _shown(space: gym.Space) -> str:
    """A space in a few words: ``Box(39,) float64``, ``Box(64, 64, 3) uint8``, ``Discrete(3)``, ``Dict(...)``."""
    if isinstance(space, gym.spaces.Dict):
        return "Dict(" + ", ".join(f"{k}: {_shown(v)}" for k, v in space.spaces.items()) + ")"
    if isinstance(space, gym.spaces.Box):
        return f"Box{tuple(space.shape)} {space.dtype}"
    return str(space)


def check_model_spaces(
    name: str, model: Any, observation_space: gym.Space, action_space: gym.Space, env_kwargs: dict[str, Any]
) -> None:
    """Refuse a model (with ``observation_space`` and ``action_space`` attributes, as SB3's) whose spaces
    are not those of the env (made with ``env_kwargs``), naming both and the ``--env`` that fits."""
    model_obs, model_act = getattr(model, "observation_space", None), getattr(model, "action_space", None)
    if model_act is not None and not spaces_match(model_act, action_space):
        raise SpaceMismatchError(
            f"{name} acts in {_shown(model_act)}, the envs' actions are {_shown(action_space)}: "
            "no environment setting changes the action space; train the model on these envs"
        )
    if model_obs is None or spaces_match(model_obs, observation_space):
        return
    fits = compmw_settings_for(model_obs)
    message = f"{name} expects observations {_shown(model_obs)}; the envs give {_shown(observation_space)}"
    if fits is None or "obs_mode" not in env_kwargs:
        raise SpaceMismatchError(message + "; no environment setting of the suite gives the model's space")
    changes = [f"--env {k}={_setting(v)}" for k, v in fits.items() if env_kwargs.get(k) != v]
    raise SpaceMismatchError(
        message
        + f"; evaluate it with {' '.join(changes)} (compenv.evaluate(..., "
        + ", ".join(f"{k}={v!r}" for k, v in fits.items() if env_kwargs.get(k) != v)
        + "))"
    )


def _setting(value: Any) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, list):
        return "[" + ",".join(map(str, value)) + "]"
    return str(value)
