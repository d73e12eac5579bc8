"""CompMW environments: spaces, episodes, seeding, rendering, registration and bad input."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import compenv
from compenv.envs import rendering
from compenv.reference import ExpertAgent, RandomAgent, run_episode
from compenv.tasks.catalog import get_family

ACTIONS = np.random.default_rng(0).uniform(-1, 1, (6, 4)).astype(np.float32)


def _rollout(env, seed, actions=ACTIONS):
    obs, info = env.reset(seed=seed)
    frames, states = [obs], [info["state"]]
    for a in actions:
        obs, _, _, _, info = env.step(a)
        frames.append(obs)
        states.append(info["state"])
    return np.stack(frames), np.stack(states)


@pytest.mark.parametrize(
    ("task", "kwargs"),
    [
        ("door-open", {}),
        ("reach", {"obs_mode": "state"}),
        ("drawer-close", {"obs_mode": "state", "include_tokens": True}),
        ("pick-place", {"obs_mode": "pixels+state", "include_tokens": True, "size": 32}),
        ("coffee-button", {"obs_mode": "pixels", "render_mode": "rgb_array", "render_size": 48}),
    ],
)
def test_check_env_passes_without_warnings(make_env, task, kwargs):
    env = make_env(task, **kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped, skip_render_check=False)


def test_default_observation_is_a_64x64_uint8_image(make_env):
    env = make_env("door-open")
    assert env.observation_space == gym.spaces.Box(0, 255, (64, 64, 3), np.uint8)
    obs, info = env.reset(seed=0)
    assert obs.shape == (64, 64, 3) and obs.dtype == np.uint8 and obs.std() > 10
    assert set(info) == {"success", "task", "verb", "object", "token_ids"}  # the true state only if privileged
    assert info["task"] == "door-open" and (info["verb"], info["object"]) == ("open", "door")
    assert tuple(info["token_ids"]) == compenv.get_task("door-open").token_ids
    assert env.unwrapped.max_episode_steps == 250


def test_dict_observations_with_tokens(make_env):
    env = make_env("handle-press-side", obs_mode="pixels+state", include_tokens=True, size=(24, 40))
    space = env.observation_space
    assert set(space.spaces) == {"pixels", "state", "tokens"}
    assert space["pixels"].shape == (24, 40, 3) and space["state"].shape == (39,)
    assert list(space["tokens"].nvec) == list(get_family("metaworld").nvec)
    obs, _ = env.reset(seed=1)
    assert tuple(obs["tokens"]) == compenv.get_task("handle-press-side").token_ids
    assert space.contains(obs)


def test_state_mode_never_creates_a_gl_context():
    # a fresh interpreter: no OpenGL library is loaded and no backend is even chosen
    code = (
        "import sys, os, compenv\n"
        "env = compenv.make('reach', obs_mode='state')\n"
        "env.reset(seed=0)\n"
        "for _ in range(5): env.step(env.action_space.sample())\n"
        "assert env.unwrapped._renderer is None\n"
        "assert 'OpenGL' not in sys.modules, 'PyOpenGL was imported'\n"
        "assert 'MUJOCO_GL' not in os.environ, 'a backend was probed'\n"
        "env.close()\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY")}
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr


def test_episode_is_250_steps_then_needs_a_reset(make_env):
    env = make_env("reach", obs_mode="state")
    env.reset(seed=0)
    for step in range(1, 251):
        _, _, terminated, truncated, _ = env.step(np.zeros(4))
        assert not terminated and truncated == (step == 250)
    with pytest.raises(gym.error.ResetNeeded, match="ended after 250 steps"):
        env.step(np.zeros(4))
    env.reset()
    env.step(np.zeros(4))  # usable again
    assert make_env("reach", obs_mode="state", action_repeat=3).unwrapped.max_episode_steps == 166


def test_action_repeat_sums_rewards_and_ors_success(make_env):
    once = make_env("reach", obs_mode="state", action_repeat=1, privileged=True)
    twice = make_env("reach", obs_mode="state", action_repeat=2, privileged=True)
    once.reset(seed=3)
    twice.reset(seed=3)
    for a in ACTIONS:
        _, r1, _, _, i1 = once.step(a)
        _, r2, _, _, i2 = once.step(a)
        _, r, _, _, info = twice.step(a)
        assert r == pytest.approx(r1 + r2)
        assert info["success"] == (i1["success"] or i2["success"])
        np.testing.assert_array_equal(info["state"], i2["state"])


def test_expert_success_is_reported_as_a_bool_and_or_ed(make_env):
    env = make_env("reach", obs_mode="state", action_repeat=4, privileged=True)
    result = run_episode(env, ExpertAgent(), seed=0)
    assert result["success"] is True and result["first_success_step"] < 60


def test_reset_seed_fixes_the_episode_and_different_seeds_differ(make_env):
    a, b = make_env("pick-place", privileged=True), make_env("pick-place", privileged=True)
    frames_a, states_a = _rollout(a, seed=7)
    frames_b, states_b = _rollout(b, seed=7)
    np.testing.assert_array_equal(frames_a, frames_b)
    np.testing.assert_array_equal(states_a, states_b)
    frames_c, states_c = _rollout(a, seed=8)
    assert not np.array_equal(states_a[0, 36:], states_c[0, 36:])  # another goal
    assert not np.array_equal(frames_a[0], frames_c[0])
    # unseeded resets continue the seeded generator: reproducible sequences
    a.reset(seed=11)
    goals = [a.reset()[1]["state"][36:] for _ in range(3)]
    b.reset(seed=11)
    np.testing.assert_array_equal(goals, [b.reset()[1]["state"][36:] for _ in range(3)])
    assert not np.array_equal(goals[0], goals[1])


@pytest.mark.parametrize("task", ["drawer-open", "faucet-open", "window-close"])
def test_first_observation_is_not_stale(make_env, task):
    # Meta-World's own reset reports these objects where they were before the reset
    env = make_env(task, obs_mode="state", privileged=True)
    _, info = env.reset(seed=0)
    _, _, _, _, after = env.step(np.zeros(4))
    assert np.abs(info["state"][4:7] - after["state"][4:7]).max() < 0.01


@pytest.mark.parametrize("camera", ["corner4", "corner", "corner2", "corner3"])
def test_frames_are_upright_and_not_mirrored(make_env, camera):
    """World-up shows as image-up, and the viewer's right (from the camera, head up) as image-right.

    Meta-World's raw corner frames fail both (they are upside down); a mirrored frame fails the second.
    """
    import mujoco

    size = 128
    env = make_env("reach", camera=camera, size=size)
    env.reset(seed=0)
    raw = env.unwrapped._raw
    model, data = raw.model, raw.data
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "goal")
    assert model.site_bodyid[site] == 0  # a world site: site_pos is its world position
    model.site_rgba[site] = [1, 0, 1, 1]  # a big magenta marker
    model.site_size[site] = [0.02, 0.02, 0.02]
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    view = -data.cam_xmat[cam].reshape(3, 3)[:, 2]  # the camera looks along its -z axis
    right = np.cross(view, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    base = np.array([0.0, 0.7, 0.15])

    def marker_at(point):
        model.site_pos[site] = point
        mujoco.mj_forward(model, data)
        frame = env.unwrapped.renderer.render(camera, size, size)
        mask = (frame[..., 0] > 150) & (frame[..., 1] < 90) & (frame[..., 2] > 150)
        assert mask.sum() > 3, f"marker not visible from {camera}"
        return np.argwhere(mask).mean(axis=0)  # (row, col)

    row0, col0 = marker_at(base)
    row_up, _ = marker_at(base + [0.0, 0.0, 0.1])
    _, col_right = marker_at(base + 0.1 * right)
    assert row_up < row0 - 3, "moving up in the world should move up in the image"
    assert col_right > col0 + 3, "moving to the viewer's right should move right in the image"


def test_envs_rendering_in_one_process_each_get_their_own_frames(make_env):
    alone = [_rollout(make_env(task, privileged=True), seed=0)[0] for task in ("door-open", "drawer-close")]
    a, b = make_env("door-open"), make_env("drawer-close")
    fa, fb = [a.reset(seed=0)[0]], [b.reset(seed=0)[0]]
    for action in ACTIONS:
        fa.append(a.step(action)[0])
        fb.append(b.step(action)[0])
    np.testing.assert_array_equal(np.stack(fa), alone[0])
    np.testing.assert_array_equal(np.stack(fb), alone[1])


def test_standard_and_fast_quality_differ_but_show_the_same_scene(make_env):
    fast = make_env("door-open", render_quality="fast").reset(seed=0)[0].astype(int)
    standard = make_env("door-open", render_quality="standard").reset(seed=0)[0].astype(int)
    assert not np.array_equal(fast, standard)
    assert np.abs(fast - standard).mean() < 25  # lighting effects, not another picture


def test_render_returns_a_larger_upright_frame_and_records_video(make_env, tmp_path):
    env = make_env("door-open", render_mode="rgb_array", render_size=(120, 160))
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8
    assert env.metadata["render_fps"] == 40
    plain = make_env("door-open")
    plain.reset(seed=0)
    assert plain.render() is None  # no render_mode
    video = gym.wrappers.RecordVideo(
        compenv.make("reach", render_mode="rgb_array", render_size=64),
        str(tmp_path / "videos"),
        episode_trigger=lambda e: True,
        video_length=8,
        disable_logger=True,
    )
    video.reset(seed=0)
    for _ in range(10):
        video.step(video.action_space.sample())
    video.close()
    videos = list((tmp_path / "videos").glob("*.mp4"))
    assert videos and videos[0].stat().st_size > 1000


def test_close_is_idempotent_and_exit_is_quiet():
    code = (
        "import compenv\n"
        "a = compenv.make('door-open'); a.reset(seed=0); a.close(); a.close()\n"
        "b = compenv.make('drawer-open'); b.reset(seed=0); b.step(b.action_space.sample())\n"
        "print('done')\n"  # b is left open on purpose: interpreter exit must stay silent
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == "done\n" and proc.stderr == ""


def test_egl_failure_falls_back_to_osmesa():
    code = (
        "import os, compenv\n"
        "env = compenv.make('reach'); obs, _ = env.reset(seed=0)\n"
        "assert obs.std() > 10\n"
        "print(os.environ['MUJOCO_GL'])\n"
        "env.close()\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY")}
    env["MUJOCO_EGL_DEVICE_ID"] = "99"  # no such EGL device: EGL cannot start
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "osmesa"


def test_no_working_backend_names_the_debian_packages(make_env, monkeypatch):
    monkeypatch.setattr(rendering, "_backend", None)
    monkeypatch.setattr(rendering, "probe_backend", lambda backend: f"{backend} cannot start")
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.delenv("DISPLAY", raising=False)
    env = make_env("reach")
    with pytest.raises(rendering.RenderingUnavailableError, match="apt-get install libegl1 libgl1-mesa-dri libosmesa6"):
        env.reset(seed=0)
    monkeypatch.setenv("MUJOCO_GL", "wgl")
    with pytest.raises(rendering.RenderingUnavailableError, match="allowed: egl, osmesa, glfw"):
        rendering.gl_backend()


def test_async_vector_env_matches_sync(tiny_split):
    actions = np.stack([ACTIONS[:, :], ACTIONS[::-1, :]], axis=1)
    results = {}
    for mode in ("sync", "async"):
        vec = compenv.make_split_vec(tiny_split, "train", vectorization_mode=mode)
        try:
            assert [t.name for t in vec.task_specs] == ["door-close", "window-open"]
            obs, info = vec.reset(seed=[0, 1])
            frames = [obs]
            for a in actions:
                obs, reward, terminated, truncated, info = vec.step(a)
                frames.append(obs)
            assert list(info["task"]) == ["door-close", "window-open"]
            results[mode] = np.stack(frames)
        finally:
            vec.close()
    assert results["sync"].shape == (len(ACTIONS) + 1, 2, 64, 64, 3)
    np.testing.assert_array_equal(results["sync"], results["async"])
    with pytest.raises(ValueError, match="allowed: sync, async"):
        compenv.make_split_vec(tiny_split, "train", vectorization_mode="ray")


def test_make_vec_on_a_single_id():
    vec = gym.make_vec("CompMW/reach-v0", num_envs=2, vectorization_mode="sync", obs_mode="state")
    try:
        obs, _ = vec.reset(seed=0)
        assert obs.shape == (2, 39)
        vec.step(np.zeros((2, 4)))
    finally:
        vec.close()


def test_pickled_env_is_rebuilt_with_the_same_settings(make_env):
    import pickle

    env = make_env("drawer-open", size=32, action_repeat=3)
    first = env.reset(seed=5)[0]
    clone = pickle.loads(pickle.dumps(env))
    try:
        assert clone.unwrapped.size == (32, 32) and clone.unwrapped.action_repeat == 3
        np.testing.assert_array_equal(clone.reset(seed=5)[0], first)
    finally:
        clone.close()


def test_spec_json_round_trip_makes_the_same_env():
    spec = gym.spec("CompMW/door-open-v0")
    restored = gym.envs.registration.EnvSpec.from_json(spec.to_json())
    env = gym.make(restored, obs_mode="state")
    try:
        assert env.unwrapped.task.name == "door-open"
        json.dumps(env.spec.kwargs)  # the kwargs a made env carries stay serializable
    finally:
        env.close()


@pytest.mark.parametrize("task", ["button-press", "door-open", "drawer-close", "faucet-close", "plate-slide"])
def test_expert_solves_tasks_through_the_wrapper(make_env, task):
    env = make_env(task, obs_mode="state", privileged=True)
    result = run_episode(env, ExpertAgent(), seed=0)
    assert result["success"], result


def test_expert_needs_only_info_in_pixel_mode(make_env):
    env = make_env("door-open", render_quality="fast", size=32, privileged=True)
    assert run_episode(env, ExpertAgent(), seed=1)["success"]


def test_random_agent_rarely_succeeds(make_env):
    env = make_env("door-open", obs_mode="state")
    runs = [run_episode(env, RandomAgent(seed=s), seed=s) for s in range(3)]
    assert not any(r["success"] for r in runs)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"camera": "front"}, "unknown camera 'front'; allowed: corner4, corner"),
        ({"size": 0}, "size must be positive"),
        ({"size": -4}, "size must be positive"),
        ({"size": 6.5}, "size must be a positive int or a"),
        ({"render_size": (0, 10)}, "render_size must be positive"),
        ({"obs_mode": "rgb"}, "unknown obs_mode 'rgb'; allowed: pixels, state, pixels+state"),
        ({"render_quality": "ultra"}, "unknown render_quality 'ultra'; allowed: fast, standard"),
        ({"action_repeat": 0}, "action_repeat must be an int from 1 to 500"),
        ({"action_repeat": 501}, "action_repeat must be an int from 1 to 500"),
        ({"action_repeat": 2.0}, "action_repeat must be an int from 1 to 500"),
    ],
)
def test_bad_kwargs_name_the_allowed_values(kwargs, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace("+", r"\+")):
        compenv.make("reach", obs_mode=kwargs.pop("obs_mode", "state"), **kwargs)


def test_unknown_render_mode():
    from compenv.envs.metaworld_env import CompMWEnv

    # gym.make turns "human" into a HumanRendering wrapper, so ask the class itself
    with pytest.raises(ValueError, match="unknown render_mode 'human'; allowed: None, 'rgb_array'"):
        CompMWEnv("reach", render_mode="human")


def test_bad_actions(make_env):
    env = make_env("reach", obs_mode="state")
    with pytest.raises(gym.error.ResetNeeded, match="reset"):
        env.step(np.zeros(4))
    with pytest.raises(gym.error.ResetNeeded, match="call reset"):
        env.unwrapped.step(np.zeros(4))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="must be finite"):
        env.step(np.array([0.0, np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match=r"shape \(4,\), got shape \(3,\)"):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match="must be 4 floats"):
        env.step("left")
    # out-of-range actions are clipped to the space
    other = make_env("reach", obs_mode="state")
    other.reset(seed=0)
    big = np.array([5.0, -3.0, 2.0, 9.0])
    np.testing.assert_array_equal(env.step(big)[0], other.step(np.clip(big, -1, 1))[0])


def test_unknown_ids_suggest_the_closest():
    with pytest.raises(gym.error.NameNotFound, match="door-open"):
        gym.make("CompMW/dor-open-v0")
    with pytest.raises(compenv.UnknownTaskError, match="Did you mean 'door-open'"):
        compenv.make("dor-open")
