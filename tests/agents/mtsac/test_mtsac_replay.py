"""MT-SAC's replay (each frame stored once, next observations rebuilt, task-balanced), augmentation, env success."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import DictReplayBuffer

from agents.mtsac.envs import SuiteVecEnv
from agents.mtsac.networks import random_shift
from agents.mtsac.replay import FrameReplayBuffer

N_ENVS, SIZE = 3, 8
OBS_SPACE = spaces.Dict(
    {"pixels": spaces.Box(0, 255, (3, SIZE, SIZE), dtype=np.uint8), "tokens": spaces.MultiDiscrete([20, 22])}
)
ACT_SPACE = spaces.Box(-1, 1, (4,), dtype=np.float32)


def frame(step: int, env: int) -> np.ndarray:
    """A frame that names its (step, env), so that a rebuilt next observation can be checked."""
    out = np.zeros((3, SIZE, SIZE), dtype=np.uint8)
    out[0, 0, 0], out[1, 0, 0] = step % 256, env
    out[2, 0, 0] = step // 256
    return out


def frame_id(pixels: np.ndarray) -> tuple[int, int]:
    return int(pixels[2, 0, 0]) * 256 + int(pixels[0, 0, 0]), int(pixels[1, 0, 0])


def fill(buffer: FrameReplayBuffer, steps: int, episode: int) -> dict[tuple[int, int], tuple[int, int]]:
    """Runs ``steps`` vector steps with episodes of ``episode`` steps; returns (step, env) -> next frame id.

    A final frame (before the reset) is frame ``10_000 + step``; the reset frame is ``step + 1``.
    """
    expected = {}
    for t in range(steps):
        obs = {
            "pixels": np.stack([frame(t, e) for e in range(N_ENVS)]),
            "tokens": np.tile([e for e in (1, 2)], (N_ENVS, 1)),
        }
        done = np.full(N_ENVS, (t + 1) % episode == 0)
        nxt = np.stack([frame(10_000 + t if done[e] else t + 1, e) for e in range(N_ENVS)])
        infos = [{"TimeLimit.truncated": bool(d)} for d in done]
        buffer.add(
            obs,
            {"pixels": nxt, "tokens": obs["tokens"]},
            np.full((N_ENVS, 4), t / 1000),
            np.full(N_ENVS, t),
            done,
            infos,
        )
        for e in range(N_ENVS):
            expected[(t, e)] = (10_000 + t if done[e] else t + 1, e)
    return expected


# not full, just wrapped, wrapped twice; and episodes shorter than promised (side store overflows)
@pytest.mark.parametrize(("steps", "episode"), [(7, 5), (23, 5), (40, 5), (40, 2)])
def test_next_observations_are_rebuilt_exactly(steps, episode):
    buffer = FrameReplayBuffer(16 * N_ENVS, OBS_SPACE, ACT_SPACE, device="cpu", n_envs=N_ENVS, min_episode_length=5)
    expected = fill(buffer, steps, episode=episode)
    assert buffer.orphaned.any() == (episode < 5)
    np.random.seed(0)
    for _ in range(20):
        batch = buffer.sample(30)
        obs = batch.observations["pixels"].numpy()
        nxt = batch.next_observations["pixels"].numpy()
        for i in range(len(obs)):
            t, e = frame_id(obs[i])
            assert e == int(batch.task_indices[i])
            assert t > steps - 1 - 16, "sampled a transition that the ring has overwritten"
            assert frame_id(nxt[i]) == expected[(t, e)]
            assert float(batch.rewards[i]) == t
            # episodes end by truncation only: no done reaches the TD target
            assert float(batch.dones[i]) == 0.0
        assert batch.observations["tokens"].dtype == th.int64


def test_sampling_is_task_balanced():
    buffer = FrameReplayBuffer(30 * N_ENVS, OBS_SPACE, ACT_SPACE, device="cpu", n_envs=N_ENVS)
    fill(buffer, 30, episode=50)
    counts = np.bincount(buffer.sample(31).task_indices.numpy(), minlength=N_ENVS)
    assert counts.sum() == 31 and counts.min() >= 31 // N_ENVS and counts.max() <= 31 // N_ENVS + 1


def test_each_frame_is_stored_once():
    size = 64
    space = spaces.Dict(
        {"pixels": spaces.Box(0, 255, (3, size, size), dtype=np.uint8), "tokens": spaces.MultiDiscrete([20, 22])}
    )
    n = 10_000
    ours = FrameReplayBuffer(n, space, ACT_SPACE, device="cpu", n_envs=2)
    sb3 = DictReplayBuffer(n, space, ACT_SPACE, device="cpu", n_envs=2)
    sb3_bytes = sum(a.nbytes for a in (*sb3.observations.values(), *sb3.next_observations.values()))
    sb3_bytes += sb3.actions.nbytes + sb3.rewards.nbytes + sb3.dones.nbytes + sb3.timeouts.nbytes
    frame_bytes = 3 * size * size
    assert frame_bytes < ours.bytes_per_transition < 1.05 * frame_bytes
    assert sb3_bytes / n > 2 * frame_bytes
    assert ours.bytes_per_transition < 0.55 * sb3_bytes / n


def test_state_round_trip():
    buffer = FrameReplayBuffer(16 * N_ENVS, OBS_SPACE, ACT_SPACE, device="cpu", n_envs=N_ENVS, min_episode_length=5)
    fill(buffer, 21, episode=5)
    other = FrameReplayBuffer(16 * N_ENVS, OBS_SPACE, ACT_SPACE, device="cpu", n_envs=N_ENVS, min_episode_length=5)
    other.load_state(buffer.state())
    np.random.seed(1)
    a = buffer.sample(12)
    np.random.seed(1)
    b = other.sample(12)
    assert th.equal(a.next_observations["pixels"], b.next_observations["pixels"]) and other.pos == buffer.pos
    small = FrameReplayBuffer(4 * N_ENVS, OBS_SPACE, ACT_SPACE, device="cpu", n_envs=N_ENVS)
    with pytest.raises(ValueError, match="shape"):
        small.load_state(buffer.state())


def test_random_shift_crops_the_padded_image():
    th.manual_seed(0)
    images = th.randint(0, 256, (16, 3, 12, 12), dtype=th.uint8)
    assert th.equal(random_shift(images, 0), images.float())
    shifted = random_shift(images, 2)
    assert shifted.shape == (16, 3, 12, 12)
    padded = th.nn.functional.pad(images.float(), (2, 2, 2, 2), mode="replicate")
    moved = 0
    for i in range(16):
        crops = [padded[i, :, dy : dy + 12, dx : dx + 12] for dy in range(5) for dx in range(5)]
        match = [k for k, c in enumerate(crops) if th.allclose(c, shifted[i], atol=1e-3)]
        assert match, "the shifted image is not an integer crop of the padded image"
        moved += match[0] != 12  # index 12 is the unshifted crop
    assert moved >= 8


def _add(buffer: FrameReplayBuffer, t: int, nxt: int, done: bool = False) -> None:
    """One vector step from frame ``t`` to frame ``nxt`` in every env."""
    obs = {"pixels": np.stack([frame(t, e) for e in range(N_ENVS)]), "tokens": np.tile([1, 2], (N_ENVS, 1))}
    nxt_obs = {"pixels": np.stack([frame(nxt, e) for e in range(N_ENVS)]), "tokens": obs["tokens"]}
    infos = [{"TimeLimit.truncated": done} for _ in range(N_ENVS)]
    buffer.add(obs, nxt_obs, np.zeros((N_ENVS, 4)), np.zeros(N_ENVS), np.full(N_ENVS, done), infos)


@pytest.mark.parametrize("steps", [3, 4])  # 4: the ring wraps, pos is 0 at the cut
def test_truncate_last_keeps_an_env_reset_out_of_the_old_episode(steps):
    """After a reset mid-episode (a resumed run, a re-seeded adaptation env), the new episode's first
    frame must not become the next observation of the old episode's last transition."""
    buffer = FrameReplayBuffer(4 * N_ENVS, OBS_SPACE, ACT_SPACE, device="cpu", n_envs=N_ENVS, min_episode_length=2)
    for t in range(steps):
        _add(buffer, t, t + 1)  # 0 -> 1 -> 2 -> 3 (-> 4)
    last = (buffer.pos - 1) % buffer.buffer_size
    buffer.truncate_last()
    _add(buffer, 50, 51)  # the env was reset: a new episode starts at frame 50
    buffer.truncate_last()  # twice in a row: the second only cuts the new episode
    _add(buffer, 70, 71)
    envs = np.arange(N_ENVS)
    batch = buffer._get_samples(np.full(N_ENVS, last), envs)
    assert [frame_id(p)[0] for p in batch.next_observations["pixels"].numpy()] == [steps] * N_ENVS
    # a truncation: the TD target still bootstraps from that last frame
    assert batch.dones.flatten().tolist() == [0.0] * N_ENVS
    assert buffer.dones[last].tolist() == [1.0] * N_ENVS and buffer.timeouts[last].tolist() == [1.0] * N_ENVS
    reset_slot = (last + 1) % buffer.buffer_size
    batch = buffer._get_samples(np.full(N_ENVS, reset_slot), envs)
    assert [frame_id(p)[0] for p in batch.next_observations["pixels"].numpy()] == [51] * N_ENVS
    # a transition that already ended its episode is left as it is; an empty buffer is a no-op
    done_buffer = FrameReplayBuffer(4 * N_ENVS, OBS_SPACE, ACT_SPACE, device="cpu", n_envs=N_ENVS)
    done_buffer.truncate_last()
    assert done_buffer.size() == 0 and not done_buffer.dones.any()
    _add(done_buffer, 0, 10_000, done=True)
    index = done_buffer.final_index.copy()
    done_buffer.truncate_last()
    assert np.array_equal(done_buffer.final_index, index)


class _LastStepSuccess(gym.Env):
    """A 3-step episode of blank frames that succeeds at its last step only (or never)."""

    observation_space = spaces.Dict(
        {"pixels": spaces.Box(0, 255, (SIZE, SIZE, 3), dtype=np.uint8), "tokens": spaces.MultiDiscrete([20, 22])}
    )
    action_space = ACT_SPACE

    def __init__(self, succeeds: bool):
        self.succeeds, self.t = succeeds, 0

    def _obs(self):
        return {"pixels": np.full((SIZE, SIZE, 3), self.t, dtype=np.uint8), "tokens": np.array([1, 2])}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {"success": False}

    def step(self, action):
        self.t += 1
        return self._obs(), 0.0, False, self.t == 3, {"success": self.succeeds and self.t == 3}


def test_a_success_at_the_last_step_counts():
    """In SAME_STEP autoreset the info of a finished env is its reset's: the last step's success is
    in final_info, and must reach the episode's ``is_success`` and the rollout statistics."""
    vec = gym.vector.SyncVectorEnv(
        [lambda: _LastStepSuccess(True), lambda: _LastStepSuccess(False)],
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    )
    env = SuiteVecEnv(vec, ["yes", "no"])
    env.reset()
    for _ in range(3):
        env.step_async(np.zeros((2, 4), dtype=np.float32))
        _, _, dones, infos = env.step_wait()
    env.close()
    assert dones.tolist() == [True, True]
    assert [info["is_success"] for info in infos] == [True, False]
    assert [info["success"] for info in infos] == [True, False]
    assert [s for _, _, s in env.finished] == [True, False]
