"""Known-answer tests of behaviours that a one-line break would otherwise leave unnoticed.

Each test produces the case that tells the right line from its broken variants: a success that
happens on an inner simulator sub-step only, frames of the cameras that need no turn, a mutual
information known in closed form.
"""

from __future__ import annotations

import math

import gymnasium as gym
import mujoco
import numpy as np
import pytest
import torch

from compenv.reference import ExpertAgent


# ----------------------------------------------------------------------------- success semantics
def test_success_on_an_inner_sub_step_only_is_reported(make_env):
    """Success is OR-ed over the action repeats: a success that is over by the last sub-step counts.

    The expert reaches the goal; then one agent step of 10 sub-steps moves the hand straight away
    from it. Meta-World's own per-sub-step successes (recorded, not faked) are True on the first
    sub-steps and False on the last, and the step must report success.
    """
    env = make_env("reach", obs_mode="state", action_repeat=10, privileged=True)  # the expert reads info["state"]
    raw = env.unwrapped._raw
    raw_step, sub_successes = raw.step, []

    def recording_step(action):
        out = raw_step(action)
        sub_successes.append(bool(out[4]["success"]))
        return out

    raw.step = recording_step
    obs, info = env.reset(seed=0)
    agent = ExpertAgent()
    agent.reset("reach")
    for _ in range(20):
        obs, _, _, _, info = env.step(agent.act(obs, info))
        if info["success"]:
            break
    assert info["success"]
    hand, goal = info["state"][:3], info["state"][-3:]
    away = (hand - goal) / np.linalg.norm(hand - goal)
    sub_successes.clear()
    _, _, _, _, info = env.step(np.append(away, 0.0).astype(np.float32))
    assert len(sub_successes) == 10
    assert sub_successes[0] and not sub_successes[-1], sub_successes  # an inner success, over by the end
    assert info["success"] is True
    # and the step after it, with no sub-step success, reports none
    sub_successes.clear()
    _, _, _, _, info = env.step(np.append(away, 0.0).astype(np.float32))
    assert not any(sub_successes) and info["success"] is False


def test_rewards_are_summed_over_the_sub_steps(make_env):
    env = make_env("reach", obs_mode="state", action_repeat=3)
    raw = env.unwrapped._raw
    raw_step, sub_rewards = raw.step, []

    def recording_step(action):
        out = raw_step(action)
        sub_rewards.append(float(out[1]))
        return out

    raw.step = recording_step
    env.reset(seed=0)
    _, reward, _, _, _ = env.step(np.array([0.5, -0.5, 0.2, 0.0], dtype=np.float32))
    assert len(sub_rewards) == 3 and len(set(sub_rewards)) > 1
    assert reward == pytest.approx(sum(sub_rewards))


def test_actions_reach_the_simulator_clipped_to_the_unit_box(make_env):
    """Each coordinate beyond [-1, 1] is cut to the bound, on every sub-step; the others pass as they are."""
    env = make_env("reach", obs_mode="state", action_repeat=2)
    raw = env.unwrapped._raw
    raw_step, sent = raw.step, []

    def recording_step(action):
        sent.append(np.array(action, copy=True))
        return raw_step(action)

    raw.step = recording_step
    env.reset(seed=0)
    env.step([5.0, -3.0, 0.5, -0.25])
    assert len(sent) == 2
    for action in sent:
        np.testing.assert_array_equal(action, [1.0, -1.0, 0.5, -0.25])


def test_an_episode_is_truncated_exactly_at_its_step_limit_and_never_terminated(make_env):
    """Meta-World's 500 simulator steps make ``500 // action_repeat`` agent steps (100 here): truncated
    on the last one only, then the env refuses to step until a reset."""
    env = make_env("reach", obs_mode="state", action_repeat=5).unwrapped  # the class's own flags, no wrapper
    assert env.max_episode_steps == 100
    env.reset(seed=0)
    flags = [env.step(np.zeros(4))[2:4] for _ in range(100)]
    assert flags == [(False, False)] * 99 + [(False, True)]
    assert all(type(t) is bool and type(u) is bool for t, u in flags)
    with pytest.raises(gym.error.ResetNeeded) as err:
        env.step(np.zeros(4))
    assert str(err.value) == "the episode ended after 100 steps (truncated); call reset()"
    env.reset(seed=1)  # a reset starts the count again
    assert [env.step(np.zeros(4))[3] for _ in range(100)] == [False] * 99 + [True]


@pytest.mark.parametrize(
    "action, error, message",
    [
        (None, gym.error.ResetNeeded, "call reset() before step()"),
        ("left", ValueError, "action must be 4 floats, got 'left'"),
        ([0.0, 0.0, 0.0], ValueError, "action must have shape (4,), got shape (3,)"),
        ([0.0, float("nan"), 0.0, 1.0], ValueError, "action must be finite, got [0.0, nan, 0.0, 1.0]"),
    ],
)
def test_step_errors_say_what_is_wrong(make_env, action, error, message):
    env = make_env("reach", obs_mode="state").unwrapped
    if action is not None:
        env.reset(seed=0)
    with pytest.raises(error) as err:
        env.step(np.zeros(4) if action is None else action)
    assert str(err.value) == message


# ----------------------------------------------------------------------------- rendering orientation
@pytest.mark.parametrize("camera, distance", [("topview", 0.3), ("behindGripper", 0.3), ("gripperPOV", 0.1)])
def test_cameras_without_a_turn_give_upright_unmirrored_frames(make_env, camera, distance):
    """For a camera MuJoCo renders upright, image-up is the camera's +y axis and image-right its +x.

    A marker moved along those axes (in front of the camera) must move up, and right, in the frame;
    a frame returned upside down or mirrored fails one of the two.
    """
    size = 128
    env = make_env("reach", camera=camera, size=size)
    env.reset(seed=0)
    renderer = env.unwrapped.renderer
    assert renderer.view(camera).rotate_180 is False
    model, data = env.unwrapped._raw.model, env.unwrapped._raw.data
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "goal")
    assert model.site_bodyid[site] == 0  # a world site: site_pos is its world position
    model.site_rgba[site] = [1, 0, 1, 1]  # a magenta marker
    model.site_size[site] = [0.02, 0.02, 0.02]
    mujoco.mj_forward(model, data)
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    axes, origin = data.cam_xmat[cam].reshape(3, 3).copy(), data.cam_xpos[cam].copy()
    base = origin - distance * axes[:, 2]  # the camera looks along its -z axis

    def marker_at(point):
        model.site_pos[site] = point
        mujoco.mj_forward(model, data)
        frame = renderer.render(camera, size, size)
        mask = (frame[..., 0] > 150) & (frame[..., 1] < 90) & (frame[..., 2] > 150)
        assert mask.sum() > 3, f"marker not visible from {camera}"
        return np.argwhere(mask).mean(axis=0)  # (row, col)

    row0, col0 = marker_at(base)
    assert abs(row0 - size / 2) < 4 and abs(col0 - size / 2) < 4  # straight ahead: the frame's centre
    row_up, col_up = marker_at(base + 0.2 * distance * axes[:, 1])
    row_right, col_right = marker_at(base + 0.2 * distance * axes[:, 0])
    assert row_up < row0 - 5 and abs(col_up - col0) < 2, "camera-up should be image-up"
    assert col_right > col0 + 5 and abs(row_right - row0) < 2, "camera-right should be image-right"


def test_every_camera_is_found_by_name_and_unknown_ones_are_refused(make_env):
    env = make_env("reach", size=64)
    renderer = env.unwrapped.renderer
    model = env.unwrapped._raw.model
    assert model.ncam > 1
    for cam_id in range(model.ncam):  # the first camera (id 0) included
        assert renderer.view(model.cam(cam_id).name).camera_id == cam_id
    with pytest.raises(ValueError) as err:
        renderer.view("bogus")
    assert str(err.value) == "unknown camera 'bogus'"


def test_frames_up_to_the_renderers_size_and_no_larger(make_env):
    env = make_env("reach", size=64, camera="topview")
    env.reset(seed=0)
    renderer = env.unwrapped.renderer
    w, h = renderer.max_width, renderer.max_height
    assert renderer.render("topview", w, h).shape == (h, w, 3)  # the largest frame allowed
    for width, height in ((w + 1, h), (w, h + 1)):  # too wide alone, too tall alone
        with pytest.raises(ValueError) as err:
            renderer.render("topview", width, height)
        assert str(err.value) == f"frame {width}x{height} exceeds this renderer's {w}x{h}"


def test_a_fast_frame_at_the_renderers_full_size_is_the_frame_a_larger_buffer_gives(make_env):
    """In ``quality="fast"`` the offscreen buffer is exactly the largest frame, so a frame of that size
    fills it to its last row and column; a second renderer of the same scene with a larger buffer
    gives the same pixels (checked: identical), its frame well inside its buffer."""
    from compenv.envs.rendering import Renderer

    env = make_env("reach", size=64, camera="topview", render_quality="fast")
    env.reset(seed=0)
    renderer = env.unwrapped.renderer
    w, h = renderer.max_width, renderer.max_height
    frame = renderer.render("topview", w, h)
    larger = Renderer(env.unwrapped._raw.model, env.unwrapped._raw.data, "fast", (w + 8, h + 8))
    try:
        want = larger.render("topview", w, h)
    finally:
        larger.close()
    assert want[:, -1].std() > 1 and want[-1].std() > 1  # the last column and row show the scene
    diff = np.abs(frame.astype(int) - want.astype(int)).max(axis=2)
    rows, cols = np.nonzero(diff > 2)
    assert diff.max() <= 2, f"pixels differ in rows {np.unique(rows)[:5]}..., columns {np.unique(cols)[:5]}..."


# ----------------------------------------------------------------------------- MINE
def test_dv_bound_by_hand():
    from agents.wm3c.mine import MINEGroup

    t_joint = torch.tensor([[1.0, 0.0], [3.0, 2.0]])
    t_marg = torch.tensor([[0.0, 1.0], [math.log(3.0), 1.0]])
    # group 0: mean 2 - log((1 + 3) / 2); group 1: mean 1 - log(e)
    want = torch.tensor([2.0 - math.log(2.0), 0.0])
    torch.testing.assert_close(MINEGroup.dv_bound(t_joint, t_marg), want)


def test_dv_bound_counts_the_batch_not_the_groups():
    """Three samples of two groups: ``log mean exp`` divides by n = 3 (the batch axis)."""
    from agents.wm3c.mine import MINEGroup

    t_joint = torch.tensor([[1.0, 0.0], [2.0, 3.0], [3.0, 0.0]])
    t_marg = torch.zeros(3, 2)
    torch.testing.assert_close(MINEGroup.dv_bound(t_joint, t_marg), torch.tensor([2.0, 1.0]))  # log mean e^0 = 0


def test_mine_statistics_network_by_hand():
    """``T(label, x, shared)`` of each group: ``out(mid(silu(norm(W_x x + W_s shared + W_l label))))``;
    the marginal's samples pair each ``x`` and ``shared`` with the label of sample ``perm[i]``."""
    from agents.wm3c.mine import MINEGroup

    torch.manual_seed(0)
    n, groups, hidden = 7, 3, 6
    label, x, shared, perm = torch.randn(n, groups, 2), torch.randn(n, groups, 4), torch.randn(n, 5), torch.randperm(n)
    for shared_dim in (5, 0):
        net = MINEGroup(groups, 2, 4, shared_dim, hidden)
        s = shared[:, :shared_dim]
        with torch.no_grad():
            t_joint, t_marg = net(label, x, s, perm)

            def stat(lab, net=net, s=s, shared_dim=shared_dim):
                pre = net.w_x(x) + net.w_label(lab)
                if shared_dim:
                    pre = pre + net.w_shared(s).reshape(n, groups, hidden)
                return net.out(net.mid(torch.nn.functional.silu(net.norm(pre)))).reshape(n, groups)

            torch.testing.assert_close(t_joint, stat(label))
            torch.testing.assert_close(t_marg, stat(label[perm]))


def test_mine_loss_clamps_the_marginal_statistic_at_30_and_the_moving_average_at_1e_6():
    """exp(T) of the marginal samples is taken at min(T, 30) (the statistic is 30.5 here: the moving
    average starts at e^30), and the average is floored at 1e-6 when it divides (T = -20: e^-20 / 1e-6)."""
    from agents.wm3c.mine import MINEGroup

    def constant_net(value):
        net = MINEGroup(2, 3, 4, 0, 8)
        with torch.no_grad():
            net.out.weight.zero_()
            net.out.bias.fill_(value)
        return net

    inputs = (torch.randn(5, 2, 3), torch.randn(5, 2, 4), torch.zeros(5, 0), torch.randperm(5))
    high = constant_net(30.5)
    high.estimator_loss(*inputs)
    torch.testing.assert_close(high.ma_exp, torch.full((2,), math.exp(30.0)))
    low = constant_net(-20.0)
    loss, _ = low.estimator_loss(*inputs)
    torch.testing.assert_close(low.ma_exp, torch.full((2,), math.exp(-20.0)))
    assert loss.item() == pytest.approx(-2 * (-20.0 - math.exp(-20.0) / 1e-6), abs=1e-5)


def _train_mine_on_tokens(dependent: bool, vocab: int = 4, steps: int = 400, n: int = 256) -> float:
    from agents.wm3c.mine import MINEGroup

    torch.manual_seed(0)
    mine = MINEGroup(1, vocab, vocab, 0, 32, ma_rate=0.05)
    opt = torch.optim.Adam(mine.parameters(), lr=3e-3)
    estimates = []
    for step in range(steps):
        label = torch.randint(0, vocab, (n,))
        other = label if dependent else torch.randint(0, vocab, (n,))
        lab = torch.nn.functional.one_hot(label, vocab).float().reshape(n, 1, vocab)
        x = torch.nn.functional.one_hot(other, vocab).float().reshape(n, 1, vocab)
        loss, bound = mine.estimator_loss(lab, x, torch.zeros(n, 0), torch.randperm(n))
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step >= steps - 50:
            estimates.append(bound.item())
    return float(np.mean(estimates))


def test_mine_bound_reaches_the_known_mutual_information_of_a_copied_token():
    """A uniform token over 4 values and its copy share log 4 = 1.386 nats; independent ones share 0."""
    copied, independent = _train_mine_on_tokens(True), _train_mine_on_tokens(False)
    assert copied == pytest.approx(math.log(4), abs=0.12), copied
    assert abs(independent) < 0.06, independent


def test_mi_objective_by_hand():
    from agents.wm3c.mine import mi_objective

    bounds = torch.tensor([1.0, 0.2, 0.3, 2.0])  # m = 2: diagonal (max) 1 and 2, off-diagonal (min) 0.2, 0.3
    loss, sums = mi_objective(bounds, 2, maximize=True, minimize=True)
    assert loss.item() == pytest.approx(-(3.0 - 0.5))
    torch.testing.assert_close(sums, torch.tensor([3.0, 0.5]))
    assert mi_objective(bounds, 2, maximize=True, minimize=False)[0].item() == pytest.approx(-3.0)
    assert mi_objective(bounds, 2, maximize=False, minimize=True)[0].item() == pytest.approx(0.5)
    assert mi_objective(bounds, 2, maximize=False, minimize=False)[0].item() == 0.0


def test_mine_inputs_pair_each_token_with_each_component():
    from agents.wm3c.mine import build_inputs

    onehot = torch.eye(3)[torch.tensor([[0, 2]])]  # one sample, m = 2, V = 3: tokens l_0 = 0, l_1 = 2
    comp = torch.tensor([[[10.0], [20.0]]])  # c_0, c_1
    label, x, shared = build_inputs(onehot, comp, torch.tensor([[7.0]]), torch.tensor([[8.0, 9.0]]))
    # groups g = i * m + k: (0,0) max, (0,1) min, (1,0) min, (1,1) max
    torch.testing.assert_close(label[0], onehot[0][[0, 0, 1, 1]])
    torch.testing.assert_close(x[0, :, 0], torch.tensor([10.0, 20.0, 10.0, 20.0]))
    torch.testing.assert_close(x[0, :, 1:], torch.stack([torch.zeros(3), onehot[0, 1], onehot[0, 0], torch.zeros(3)]))
    torch.testing.assert_close(shared, torch.tensor([[7.0, 8.0, 9.0]]))


def test_mine_inputs_stay_on_the_device_of_their_inputs():
    """On another device than the CPU (``meta`` here: like CUDA, it refuses a CPU operand that is not
    a 0-dim scalar) every output is built there; a mask made on the CPU would fail."""
    from agents.wm3c.mine import build_inputs

    n, m, v = 4, 2, 3
    dev = torch.device("meta")
    label, x, shared = build_inputs(
        torch.zeros(n, m, v, device=dev),
        torch.zeros(n, m, 5, device=dev),
        torch.zeros(n, 7, device=dev),
        torch.zeros(n, 3, device=dev),
    )
    assert {label.device, x.device, shared.device} == {dev}
    assert label.shape == (n, m * m, v) and x.shape == (n, m * m, 5 + v) and shared.shape == (n, 10)


def test_token_onehot_has_the_vocabulary_width_even_when_its_largest_values_are_absent():
    from agents.wm3c.mine import token_onehot

    out = token_onehot(torch.tensor([[0, 1], [1, 0]]), 4)  # no token value 2 or 3 in the batch
    want = torch.tensor([[[1.0, 0, 0, 0], [0, 1, 0, 0]], [[0, 1, 0, 0], [1, 0, 0, 0]]])
    assert out.dtype == torch.float32
    torch.testing.assert_close(out, want)


# ----------------------------------------------------------------------------- masks
def test_mask_straight_through_gradient_is_the_sigmoid_slope():
    from agents.wm3c.masks import GatedMask

    mask = GatedMask(3, gate_init=0.0)
    with torch.no_grad():
        mask.b_gate.copy_(torch.tensor([-2.0, 0.5, -0.1]))
    x = torch.tensor([[1.0, -1.0, 0.05]])  # pre-gate: -1 (closed), 1.5 (open), -0.05 (closed)
    out, _, ratio = mask(x)
    torch.testing.assert_close(out, torch.tensor([[0.0, -1.0, 0.0]]))
    assert ratio.item() == pytest.approx(2 / 3)
    out.sum().backward()
    pre = torch.tensor([-1.0, 1.5, -0.05])
    s = torch.sigmoid(pre)
    # d out / d b_gate = (exp(r_mag) x + b_mag) * sigmoid'(pre), with r_mag = b_mag = 0
    torch.testing.assert_close(mask.b_gate.grad, x[0] * s * (1 - s))


def test_mine_estimator_loss_uses_a_moving_average_of_the_marginal_term():
    """MINE's bias-corrected loss: ``-(mean T_joint - mean exp(T_marg) / ma)``, ``ma`` a running mean."""
    from agents.wm3c.mine import MINEGroup

    torch.manual_seed(0)
    mine = MINEGroup(2, 3, 4, 2, 8, ma_rate=0.25)
    inputs = [(torch.randn(16, 2, 3), torch.randn(16, 2, 4), torch.randn(16, 2), torch.randperm(16)) for _ in range(2)]
    expected_ma = None
    for step, args in enumerate(inputs):
        with torch.no_grad():
            t_joint, t_marg = mine(*args)
        mean_exp = torch.exp(t_marg).mean(0)
        expected_ma = mean_exp if step == 0 else 0.75 * expected_ma + 0.25 * mean_exp
        loss, bound = mine.estimator_loss(*args)
        torch.testing.assert_close(mine.ma_exp, expected_ma)
        want = -(t_joint.mean(0) - mean_exp / expected_ma).sum()
        assert loss.item() == pytest.approx(want.item(), rel=1e-5)
        torch.testing.assert_close(bound, MINEGroup.dv_bound(t_joint, t_marg))
        assert not bound.requires_grad
    # the frozen bound is the same estimate, with gradients to the inputs and none to the estimator
    label, x, shared, perm = (a.clone() for a in inputs[0])
    x.requires_grad_()
    frozen = mine.frozen_bound(label, x, shared, perm)
    with torch.no_grad():
        torch.testing.assert_close(frozen, MINEGroup.dv_bound(*mine(label, x, shared, perm)))
    frozen.sum().backward()
    assert x.grad is not None and x.grad.abs().sum() > 0
    assert all(p.grad is None for p in mine.parameters())


def test_cosine_schedule_between_any_two_values():
    from agents.wm3c.masks import cosine_schedule

    assert cosine_schedule(0, 1, 0.2, 1.0) == pytest.approx(0.2)  # a one-step schedule still starts at start
    assert cosine_schedule(1, 1, 0.2, 1.0) == pytest.approx(1.0)
    assert cosine_schedule(50, 100, 0.2, 1.0) == pytest.approx(0.6)  # rising, half way: the midpoint
    # falling from 2 to 0.5, a quarter of the way: 0.5 + 0.75 (1 + cos(pi / 4))
    assert cosine_schedule(25, 100, 2.0, 0.5) == pytest.approx(0.5 + 0.75 * (1 + math.cos(math.pi / 4)))
    assert cosine_schedule(10, 100, 0.3, 0.3) == pytest.approx(0.3)
    # outside [0, duration] the value holds at its ends; a schedule of no duration is at its end at once
    assert cosine_schedule(150, 100, 0.2, 1.0) == pytest.approx(1.0)
    assert cosine_schedule(-20, 100, 0.2, 1.0) == pytest.approx(0.2)
    assert cosine_schedule(0, 0, 0.2, 1.0) == pytest.approx(1.0)


def test_a_gate_exactly_at_zero_is_closed_and_counted_as_closed():
    from agents.wm3c.masks import GatedMask

    mask = GatedMask(2, gate_init=-1.0)
    out, l1, ratio = mask(torch.tensor([[1.0, 3.0]]))  # pre-gate: exactly 0, and 2
    torch.testing.assert_close(out, torch.tensor([[0.0, 3.0]]))
    assert ratio.item() == pytest.approx(0.5) and l1.item() == pytest.approx(1.0)
