"""CompMW: one Meta-World v3 task as a Gymnasium environment with pixel observations and tokens."""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from compenv._checks import bool_value, horizon_spec
from compenv.envs.rendering import QUALITIES, Renderer
from compenv.tasks.catalog import TaskSpec, get_family, get_task

OBS_MODES = ("pixels", "state", "pixels+state")


@lru_cache(maxsize=1)
def text_space() -> spaces.Text:
    """The ``text`` entry's space (``include_text=True``): one for every CompMW task, so that envs of
    different tasks vectorize together; its characters are those of all the catalog's descriptions."""
    descriptions = [t.description for t in get_family("metaworld").tasks.values()]
    charset = "".join(sorted(set("".join(descriptions))))
    return spaces.Text(max_length=max(map(len, descriptions)), min_length=1, charset=charset)


#: ``"continuous"``: a fresh goal/object variation drawn at every reset (from the env's seeded
#: generator); ``"metaworld"``: one of the 50 variations Meta-World's MT benchmarks pre-sample
#: per task (``metaworld.MT1(task, seed=METAWORLD_VARIATION_SEED).train_tasks``).
VARIATIONS = ("continuous", "metaworld")
METAWORLD_VARIATIONS = 50
METAWORLD_VARIATION_SEED = 0
CAMERAS = ("corner4", "corner", "corner2", "corner3", "topview", "behindGripper", "gripperPOV")
STATE_DIM = 39
POSITION_BOUND = 10.0  # metres; see CompMWEnv._make_observation_space


def _image_size(value: int | Sequence[int], what: str) -> tuple[int, int]:
    """``(height, width)`` from an int (square) or a pair, each a positive int."""
    pair = (value, value) if np.isscalar(value) else tuple(value)
    if len(pair) != 2 or not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in pair):
        raise ValueError(f"{what} must be a positive int or a (height, width) pair of ints, got {value!r}")
    if min(pair) <= 0:
        raise ValueError(f"{what} must be positive, got {value!r}")
    return int(pair[0]), int(pair[1])


def _build_metaworld(metaworld_name: str):
    """The raw Meta-World env, goal observable, drawing a fresh variation at every reset.

    Meta-World freezes one variation per ``Task`` (``set_task``); building its tasks with
    ``metaworld.MT1`` resets each env 50 times. We set up the env the way Meta-World's own task
    factory does (``metaworld._make_tasks``) and leave the variation unfrozen and seeded, so each
    reset draws goal and object positions from the env's generator, which ``seed()`` controls.
    """
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    raw = ALL_V3_ENVIRONMENTS[metaworld_name]()
    raw._set_task_called = True
    raw._set_task_inner()
    raw._partially_observable = False  # the multi-task convention: the goal is in the state
    raw.__dict__.pop("sawyer_observation_space", None)  # cached for the old observability
    raw._freeze_rand_vec = False
    raw.seeded_rand_vec = True
    return raw


@lru_cache(maxsize=64)
def metaworld_variations(metaworld_name: str) -> np.ndarray:
    """Meta-World's 50 pre-sampled variations (``rand_vec``: goal and object positions) of a task, ``(50, d)``."""
    import pickle

    import metaworld

    tasks = metaworld.MT1(metaworld_name, seed=METAWORLD_VARIATION_SEED).train_tasks
    vecs = np.stack([pickle.loads(t.data)["rand_vec"] for t in tasks])
    vecs.setflags(write=False)
    return vecs


class CompMWEnv(gym.Env, gym.utils.EzPickle):
    """A Meta-World v3 task annotated with its language tokens.

    Args:
        task: task name from the catalog (``"door-open"``).
        obs_mode: ``"pixels"`` (uint8 image), ``"state"`` (Meta-World's 39 floats, nothing is
            rendered) or ``"pixels+state"`` (a Dict of both).
        size: observation image size, an int or ``(height, width)``.
        camera: Meta-World camera; frames are upright and not mirrored whatever the camera.
        render_quality: ``"fast"`` (no shadows, reflections or multisampling) or ``"standard"``
            (Meta-World's own look).
        action_repeat: simulator steps per agent step; rewards are summed and success OR-ed over
            them. An episode is Meta-World's 500 simulator steps, ``500 // action_repeat`` agent steps.
        include_tokens: add a ``tokens`` entry (MultiDiscrete, one id per language component).
        include_text: add a ``text`` entry: the task's description, its language instruction, in a
            Gymnasium ``Text`` space (:data:`TEXT_SPACE`), for language-conditioned agents.
        privileged: put the true 39-float state (goal included) in ``info["state"]`` (and, with
            ``variations="metaworld"``, the variation's index in ``info["variation"]``), whatever
            ``obs_mode``. Off by default, so that an agent learning from pixels cannot read the
            state there; the scripted expert needs it on (``compenv.evaluate`` makes the envs of
            privileged agents, the expert and the planner, with ``privileged=True``). The task's
            name and token ids stay in ``info`` either way: they are the task's language instruction.
        variations: ``"continuous"`` (default: every reset draws a fresh goal/object variation) or
            ``"metaworld"`` (every reset takes one of Meta-World's own 50 pre-sampled variations of
            the task, as its MT benchmarks evaluate: ``reset(options={"variation": k})`` picks
            the k-th, else the seed picks one).
        render_mode: ``None`` or ``"rgb_array"`` (``render()`` returns a ``render_size`` frame).
        render_size: size of ``render()`` frames, an int or ``(height, width)``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 40}

    def __init__(
        self,
        task: str,
        obs_mode: str = "pixels",
        size: int | Sequence[int] = 64,
        camera: str = "corner4",
        *,
        render_quality: str = "fast",
        action_repeat: int = 2,
        include_tokens: bool = False,
        render_mode: str | None = None,
        render_size: int | Sequence[int] = 256,
        privileged: bool = False,
        variations: str = "continuous",
        include_text: bool = False,
    ):
        # pickling rebuilds the env from these arguments (no simulator or GL state travels)
        gym.utils.EzPickle.__init__(
            self,
            task,
            obs_mode,
            size,
            camera,
            render_quality=render_quality,
            action_repeat=action_repeat,
            include_tokens=include_tokens,
            render_mode=render_mode,
            render_size=render_size,
            privileged=privileged,
            variations=variations,
            include_text=include_text,
        )
        spec = get_task(task)
        if spec.family != "metaworld":
            raise ValueError(f"task {spec.name!r} belongs to family {spec.family!r}, not to CompMW (metaworld)")
        if obs_mode not in OBS_MODES:
            raise ValueError(f"unknown obs_mode {obs_mode!r}; allowed: {', '.join(OBS_MODES)}")
        if camera not in CAMERAS:
            raise ValueError(f"unknown camera {camera!r}; allowed: {', '.join(CAMERAS)}")
        if render_quality not in QUALITIES:
            raise ValueError(f"unknown render_quality {render_quality!r}; allowed: {', '.join(QUALITIES)}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"unknown render_mode {render_mode!r}; allowed: None, 'rgb_array'")
        self.size = _image_size(size, "size")
        self.render_size = _image_size(render_size, "render_size")
        self._raw = _build_metaworld(spec.metaworld_name)
        limit = int(self._raw.max_path_length)
        if (
            not isinstance(action_repeat, (int, np.integer))
            or isinstance(action_repeat, bool)
            or not 1 <= action_repeat <= limit
        ):
            raise ValueError(f"action_repeat must be an int from 1 to {limit}, got {action_repeat!r}")

        self.task: TaskSpec = spec
        self.obs_mode, self.camera, self.render_quality = obs_mode, camera, render_quality
        self.action_repeat = int(action_repeat)
        self.include_tokens = bool_value("include_tokens", include_tokens)
        self.include_text = bool_value("include_text", include_text)
        if not isinstance(privileged, (bool, np.bool_)):
            raise ValueError(f"privileged must be True or False, got {privileged!r}")
        self.privileged = bool(privileged)
        if variations not in VARIATIONS:
            raise ValueError(f"unknown variations {variations!r}; allowed: {', '.join(VARIATIONS)}")
        self.variations = variations
        self.variation: int | None = None  # the index of the current Meta-World variation
        self.render_mode = render_mode
        self.max_episode_steps = limit // self.action_repeat
        dt = float(self._raw.model.opt.timestep) * self._raw.frame_skip * self.action_repeat
        self.metadata = {**self.metadata, "render_fps": max(1, round(1.0 / dt))}

        self.action_space = spaces.Box(-1.0, 1.0, (4,), dtype=np.float32)
        self.observation_space = self._make_observation_space()
        self._token_ids = np.asarray(spec.token_ids, dtype=np.int64)
        self._renderer: Renderer | None = None
        self._state: np.ndarray | None = None
        self._steps: int | None = None
        self._raw_seeded = False
        self._closed = False

    @property
    def spec(self) -> gym.envs.registration.EnvSpec | None:
        return getattr(self, "_spec", None)

    @spec.setter
    def spec(self, value: gym.envs.registration.EnvSpec | None) -> None:
        """``gymnasium.make`` sets the spec it made the env from: refuse an id of another task
        (``gym.make("CompMW/door-open-v0", task="push")`` would otherwise build push)."""
        if value is not None and value.id.startswith("CompMW/") and value.id != self.task.env_id:
            self.close()
            raise ValueError(
                f"{value.id} is a registered task of its own; task={self.task.name!r} was given too: make "
                f"{self.task.env_id} (or compenv.make({self.task.name!r})) instead"
            )
        self._spec = horizon_spec(value, self.max_episode_steps)

    # ----------------------------------------------------------------------------- spaces
    def _make_observation_space(self) -> spaces.Space:
        pixels = spaces.Box(0, 255, (*self.size, 3), dtype=np.uint8)
        # One state space for every task, so that envs of different tasks vectorize together:
        # Meta-World's own bounds for the hand and gripper; each object's position within
        # +-POSITION_BOUND metres (Meta-World leaves them unbounded, Gymnasium's checker wants
        # finite bounds; the table is about 1.5 m wide) and its quaternion within [-1, 1]; the goal
        # (whose bounds differ between tasks) within +-POSITION_BOUND too.
        hand = self._raw._HAND_SPACE
        pos, quat = np.full(3, POSITION_BOUND), np.ones(4)
        objects = np.hstack([pos, quat, pos, quat])
        high = np.hstack([hand.high, 1.0, objects, hand.high, 1.0, objects, pos])
        low = np.hstack([hand.low, -1.0, -objects, hand.low, -1.0, -objects, -pos])
        state = spaces.Box(low, high, dtype=np.float64)
        self._state_low, self._state_high = state.low, state.high
        parts: dict[str, spaces.Space] = {}
        if self.obs_mode in ("pixels", "pixels+state"):
            parts["pixels"] = pixels
        if self.obs_mode in ("state", "pixels+state"):
            parts["state"] = state
        if self.include_tokens:
            parts["tokens"] = spaces.MultiDiscrete(get_family(self.task.family).nvec)
        if self.include_text:
            parts["text"] = text_space()
        if len(parts) == 1:
            return next(iter(parts.values()))
        return spaces.Dict(parts)

    def _clip_state(self, state: np.ndarray) -> np.ndarray:
        return np.clip(np.asarray(state, dtype=np.float64), self._state_low, self._state_high)

    # ----------------------------------------------------------------------------- rendering
    @property
    def renderer(self) -> Renderer:
        """The renderer, created (with its GL context) on first use, in the rendering process."""
        if self._renderer is None:
            biggest = (max(self.size[1], self.render_size[1]), max(self.size[0], self.render_size[0]))
            self._renderer = Renderer(self._raw.model, self._raw.data, self.render_quality, biggest)
        return self._renderer

    def render(self) -> np.ndarray | None:
        """An upright ``render_size`` RGB frame when ``render_mode="rgb_array"``, else ``None``."""
        if self.render_mode != "rgb_array":
            return None
        height, width = self.render_size
        return self.renderer.render(self.camera, width, height)

    def _observe(self) -> Any:
        parts: dict[str, np.ndarray] = {}
        if self.obs_mode != "state":
            parts["pixels"] = self.renderer.render(self.camera, self.size[1], self.size[0])
        if self.obs_mode != "pixels":
            parts["state"] = self._state.copy()
        if self.include_tokens:
            parts["tokens"] = self._token_ids.copy()
        if self.include_text:
            parts["text"] = self.task.description
        return next(iter(parts.values())) if len(parts) == 1 else parts

    def _info(self, success: bool) -> dict[str, Any]:
        info = {
            "success": success,
            "task": self.task.name,
            "verb": self.task.verb,
            "object": self.task.object,
            "token_ids": self._token_ids.copy(),
        }
        if self.privileged:
            info["state"] = self._state.copy()
            if self.variation is not None:
                info["variation"] = self.variation
        return info

    # ----------------------------------------------------------------------------- gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode; ``seed`` fixes the goal/object variation and so the whole episode."""
        if self._closed:
            raise gym.error.ClosedEnvironmentError(f"{self.task.env_id} was closed; make a new env to reset")
        super().reset(seed=seed)
        options = dict(options or {})
        wanted = options.pop("variation", None)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; allowed: variation")
        if seed is not None or not self._raw_seeded:
            # the raw env ignores reset's seed: its own generator draws the variation
            self._raw.seed(int(self.np_random.integers(2**31 - 1)))
            self._raw_seeded = True
        if self.variations == "metaworld":
            vecs = metaworld_variations(self.task.metaworld_name)
            k = int(self.np_random.integers(len(vecs))) if wanted is None else wanted
            if not isinstance(k, (int, np.integer)) or isinstance(k, bool) or not 0 <= k < len(vecs):
                raise ValueError(f"variation must be an int in [0, {len(vecs)}), got {wanted!r}")
            self.variation = int(k)
            self._raw._freeze_rand_vec, self._raw._last_rand_vec = True, vecs[self.variation].copy()
        elif wanted is not None:
            raise ValueError('reset(options={"variation": k}) needs an env made with variations="metaworld"')
        self._raw.reset()
        # Meta-World's reset moves some bodies (drawer, faucet, dial, lever, window) by editing the
        # model without recomputing positions, so its first observation (and frame) shows them where
        # they were: recompute the kinematics and the observation, as its step() does.
        mujoco.mj_forward(self._raw.model, self._raw.data)
        self._raw._prev_obs = self._raw._get_curr_obs_combined_no_goal()
        self._state = self._clip_state(self._raw._get_obs())
        self._steps = 0
        return self._observe(), self._info(False)

    def step(self, action):
        """Apply ``action`` for ``action_repeat`` simulator steps (clipped to [-1, 1])."""
        if self._closed:
            raise gym.error.ClosedEnvironmentError(f"{self.task.env_id} was closed; make a new env to step")
        if self._steps is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        if self._steps >= self.max_episode_steps:
            raise gym.error.ResetNeeded(
                f"the episode ended after {self.max_episode_steps} steps (truncated); call reset()"
            )
        try:
            action = np.asarray(action, dtype=np.float32)
        except (TypeError, ValueError) as err:
            raise ValueError(f"action must be 4 floats, got {action!r}") from err
        if action.shape != (4,):
            raise ValueError(f"action must have shape (4,), got shape {action.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action must be finite, got {action.tolist()}")
        action = np.clip(action, -1.0, 1.0)
        reward, success = 0.0, False
        for _ in range(self.action_repeat):
            state, r, _, _, raw_info = self._raw.step(action)
            reward += float(r)
            success = success or bool(raw_info["success"])
        self._state = self._clip_state(state)
        self._steps += 1
        truncated = self._steps >= self.max_episode_steps
        return self._observe(), reward, False, truncated, self._info(success)

    @property
    def state(self) -> np.ndarray:
        """The current 39-float Meta-World state (in ``info["state"]`` too when ``privileged``), any ``obs_mode``."""
        if self._state is None:
            raise gym.error.ResetNeeded("call reset() first")
        return self._state.copy()

    def close(self) -> None:
        """Free the renderer and the simulator; calling it again does nothing."""
        if self._closed:
            return
        self._closed = True
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self._raw.close()
