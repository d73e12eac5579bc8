"""Block identification metrics, checked on known answers with CompSynth's true latents."""

from __future__ import annotations

import json

import numpy as np
import pytest

import compenv
from compenv import synthetic as S
from compenv.eval.identification import BlockR2, ImaginationR2, block_r2, imagination_r2
from compenv.eval.regression import select_and_fit

SMALL = {"fit_size": 700, "eval_size": 500}  # small subsamples keep each call around a second


@pytest.fixture(scope="module")
def train_blocks():
    """True latent blocks of 240 default-process episodes on the synthetic split's train tasks."""
    return S.rollouts("synthetic", "train", episodes=240, length=S.DEFAULT_LENGTH, seed=0).blocks()


def test_true_latents_against_themselves_give_the_process_floor(train_blocks):
    result = block_r2(train_blocks, train_blocks, label="true vs true", **SMALL)
    assert result.estimated == result.true == S.COMPONENTS
    assert result.diagonal.min() > 0.98
    # the dependence the process itself induces between components (through s_{t-1}, the shared
    # action and the split's token imbalance): any model's off-diagonal is compared with it
    assert result.off_diagonal_max < 0.1, str(result)
    assert (result.fit_size, result.eval_size, result.n_samples) == (700, 500, 240 * 51)
    assert set(result.best_params) == {f"{e}->{t}" for e in S.COMPONENTS for t in S.COMPONENTS}


def test_invertible_nonlinear_transform_of_each_block_keeps_the_diagonal(train_blocks):
    def warp(block):  # (x, y) -> (sinh(y / 2), x + tanh(y)): smooth, invertible, nonlinear
        x, y = block[:, 0], block[:, 1]
        return np.stack([np.sinh(y / 2), x + np.tanh(y)], axis=1)

    estimated = {f"z{i + 1}": warp(train_blocks[c]) for i, c in enumerate(S.COMPONENTS)}
    result = block_r2(estimated, train_blocks, **SMALL)
    assert result.diagonal.min() > 0.9, str(result)
    assert result.off_diagonal_max < 0.15, str(result)


def test_mixing_two_blocks_raises_their_off_diagonal(train_blocks):
    base = block_r2(train_blocks, train_blocks, **SMALL)
    mixed = dict(train_blocks)
    c1, c2 = train_blocks["c1"], train_blocks["c2"]
    mixed["c1"] = (c1 - c1.mean(0)) / c1.std(0) + (c2 - c2.mean(0)) / c2.std(0)
    result = block_r2(mixed, train_blocks, **SMALL)
    assert result.r2("c1", "c2") > base.r2("c1", "c2") + 0.2, str(result)
    assert result.r2("c1", "c3") < 0.1  # only the mixed pair moves
    assert result.r2("c1", "c1") < base.r2("c1", "c1") - 0.2


def test_pure_noise_explains_nothing(train_blocks):
    rng = np.random.default_rng(1)
    n = len(train_blocks["c1"])
    noise = {f"n{i}": rng.normal(size=(n, 2)) for i in range(3)}
    result = block_r2(noise, train_blocks, **SMALL)
    assert np.abs(result.matrix).max() < 0.05, str(result)


def test_the_fast_search_is_gridsearchcv(train_blocks):
    from sklearn.kernel_ridge import KernelRidge
    from sklearn.model_selection import GridSearchCV, KFold

    rng = np.random.default_rng(0)
    idx = rng.choice(len(train_blocks["c1"]), 300, replace=False)
    x = train_blocks["c1"][idx]
    x = (x - x.mean(0)) / x.std(0)
    y = np.sin(2 * x[:, :1]) + 0.3 * rng.normal(size=(300, 1))
    alphas, scales = (1e-3, 1e-2, 1e-1, 1.0), (0.1, 0.5, 2.0)
    [(model, best)] = select_and_fit(x, [y], alphas, scales, cv=3, seed=4)
    reference = GridSearchCV(
        KernelRidge(kernel="rbf"),
        {"alpha": list(alphas), "gamma": [s / 2 for s in scales]},
        cv=KFold(3, shuffle=True, random_state=4),
        scoring="r2",
    ).fit(x, y)
    assert {k: best[k] for k in ("alpha", "gamma")} == reference.best_params_
    assert best["cv_r2"] == pytest.approx(reference.best_score_, abs=1e-8)
    np.testing.assert_allclose(model.predict(x), reference.predict(x), atol=1e-8)


def test_result_prints_saves_and_plots(train_blocks, tmp_path):
    result = block_r2(train_blocks, train_blocks, fit_size=200, eval_size=100, label="demo")
    text = str(result)
    assert "c1" in text and "demo" in text and "fit 200, eval 100" in text
    path = result.save_json(tmp_path / "out" / "r2.json")
    loaded = BlockR2.load_json(path)
    np.testing.assert_array_equal(loaded.matrix, result.matrix)
    assert loaded.estimated == result.estimated and loaded.best_params == result.best_params
    assert json.loads(path.read_text())["kind"] == "block_r2"
    with pytest.raises(ValueError, match="not a imagination_r2 result"):
        ImaginationR2.load_json(path)
    png = result.plot(tmp_path / "r2.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(tmp_path.glob("out/.*.tmp"))  # the atomic write left no temporary file


def test_block_r2_rejects_bad_inputs(train_blocks):
    with pytest.raises(ValueError, match="same samples"):
        block_r2({"a": np.zeros((10, 2))}, {"b": np.ones((11, 2))})
    with pytest.raises(ValueError, match="true block 'b' is constant"):
        block_r2({"a": np.arange(40.0)}, {"b": np.ones(40)})
    with pytest.raises(ValueError, match="contains NaN"):
        block_r2({"a": np.full((40, 1), np.nan)}, {"b": np.ones(40)})
    with pytest.raises(ValueError, match="too few"):
        block_r2({"a": np.arange(5.0)}, {"b": np.arange(5.0)})
    with pytest.raises(ValueError, match="cv must be an int >= 2"):
        block_r2(train_blocks, train_blocks, cv=1)
    with pytest.raises(ValueError, match="alphas must be"):
        block_r2(train_blocks, train_blocks, alphas=(0.0,))


def test_imagination_r2_per_horizon_step(train_blocks):
    test = S.rollouts("synthetic", "test", episodes=150, length=10, seed=3)
    truth = S.latent_blocks(test.latents[:, 1:])  # (episodes, horizon, 2) per component
    rng = np.random.default_rng(0)
    drift = np.linspace(0.0, 1.0, 10)[None, :, None]  # imagination error growing with the horizon
    imagined = {c: b + drift * rng.normal(size=b.shape) * b.std() for c, b in truth.items()}
    result = imagination_r2(train_blocks, train_blocks, imagined, truth, fit_size=600, label="drift")
    assert result.matrix.shape == (3, 10) and result.true == S.COMPONENTS
    assert result.matrix[:, 0].min() > 0.95  # no drift: the true latents themselves
    assert np.all(result.mean[-1] < result.mean[0] - 0.5)
    assert np.all(np.diff(result.mean) < 0.05)  # falls (up to noise) with the horizon
    assert "c1->c1" in str(result)
    loaded = ImaginationR2.from_dict(json.loads(json.dumps(result.to_dict())))
    np.testing.assert_array_equal(loaded.matrix, result.matrix)
    with pytest.raises(ValueError, match="give pairs="):
        imagination_r2({"a": train_blocks["c1"]}, train_blocks, {"a": truth["c1"]}, truth)
    with pytest.raises(ValueError, match=">= 2 imagined episodes"):
        imagination_r2(
            train_blocks, train_blocks, {c: b[:1] for c, b in imagined.items()}, {c: b[:1] for c, b in truth.items()}
        )


def test_metrics_are_reachable_from_the_package():
    assert compenv.block_r2 is block_r2 and compenv.imagination_r2 is imagination_r2
    assert compenv.synthetic.rollouts is S.rollouts


def test_grouped_splits_keep_episodes_whole_and_remove_the_leak():
    data = S.rollouts("synthetic", "train", episodes=240, length=S.DEFAULT_LENGTH, seed=0)
    blocks, ids = data.blocks(), data.episode_ids()
    assert ids.shape == (240 * 51,) and np.array_equal(np.unique(ids), np.arange(240))
    from compenv.eval.regression import group_folds, grouped_fit_and_eval_indices

    fit, held_out = grouped_fit_and_eval_indices(ids, 700, 500, 3, np.random.default_rng(0))
    assert not set(ids[fit]) & set(ids[held_out]) and (len(fit), len(held_out)) == (700, 500)
    for train, test in group_folds(ids[fit], 3, seed=0):
        assert not set(ids[fit][train]) & set(ids[fit][test])
    # a per-episode tag says nothing about the latents of another episode; split by sample, the
    # regressor learns each episode's (task's) mean from its neighbouring steps and scores > 0
    tag = np.random.default_rng(0).normal(size=(240, 2))[ids]
    leaky = block_r2({"tag": tag}, blocks, **SMALL)
    grouped = block_r2({"tag": tag}, blocks, groups=ids, **SMALL)
    assert leaky.matrix.max() > 0.08 and not leaky.grouped, str(leaky)
    assert grouped.matrix.max() < 0.03 and grouped.grouped and "split by episode" in str(grouped), str(grouped)
    truth = block_r2(blocks, blocks, groups=ids, **SMALL)
    assert truth.diagonal.min() > 0.98 and truth.off_diagonal_max < 0.1
    with pytest.raises(ValueError, match=r"groups must hold one id per sample"):
        block_r2(blocks, blocks, groups=ids[:-1])
