"""``compenv references``: a split's reference agents on the same episodes, and the lines read from them."""

from __future__ import annotations

import json

import numpy as np
import pytest

from compenv.cli import main
from compenv.eval.references import PER_TASK, SINGLE, evaluate_references, reference_scores
from compenv.eval.report import Report

ENV = {"process_seed": 5, "process_config": {"action_strength": 2.0, "action_binding": 0.8}}
TASKS = ["synth-000", "synth-121", "synth-012"]  # two train tasks, one recombination


@pytest.fixture(scope="module")
def references():
    return evaluate_references("synthetic", episodes=2, tasks=TASKS, progress=False, **ENV)


def _task_means(report: Report) -> dict[str, float]:
    out: dict[str, list[float]] = {}
    for e in report.episodes:
        out.setdefault(e.task, []).append(e.episode_return)
    return {t: float(np.mean(v)) for t, v in out.items()}


def test_the_constant_lines_are_the_best_constant_actions_of_these_episodes(references):
    train = references["train"]
    assert set(train) == {"random", "constant:0", "constant:1", "constant:2", "planner", SINGLE, PER_TASK}
    assert sorted(train["random"].tasks) == ["synth-000", "synth-121"] and references["test"]["planner"].tasks == [
        "synth-012"
    ]
    means = {k: _task_means(train[f"constant:{k}"]) for k in range(3)}
    # independently: the single line is the action of the highest mean over tasks, per task the argmax
    single = max(range(3), key=lambda k: np.mean(list(means[k].values())))
    assert _task_means(train[SINGLE]) == pytest.approx(means[single])
    assert _task_means(train[PER_TASK]) == pytest.approx({t: max(means[k][t] for k in range(3)) for t in means[0]})
    # every reference met the same episodes
    seeds = {name: [e.reset_seed for e in r.episodes] for name, r in train.items()}
    assert len({tuple(sorted(v)) for v in seeds.values()}) == 1


def test_normalized_scores_put_random_at_0_the_planner_at_1_and_per_task_above_single(references):
    scores = reference_scores(references)
    for phase, group in (("train", "train"), ("test", "recombination")):
        rows = scores[phase]
        assert rows["random"]["normalized"][group] == pytest.approx(0.0, abs=1e-6)
        assert rows["planner"]["normalized"][group] == pytest.approx(1.0, abs=1e-6)
        assert rows[PER_TASK]["normalized"][group] >= rows[SINGLE]["normalized"][group] - 1e-9
        assert rows[SINGLE]["score"][group] == pytest.approx(
            max(rows[f"constant:{k}"]["score"][group] for k in range(3))
        )


def test_the_command_writes_every_report_and_the_table_and_keeps_others_files(tmp_path, capsys):
    out = tmp_path / "refs"
    args = [
        "references",
        "--split",
        "synthetic",
        "--episodes",
        "1",
        "--tasks",
        "synth-000,synth-012",
        "--out",
        str(out),
    ]
    env = ["--env", "process_seed=5", "--env", "process_config={action_strength: 2.0, action_binding: 0.8}"]
    assert main(args + env) == 0
    index = json.loads((out / "references.json").read_text())
    for phase, files in index["files"].items():
        for name, file in files.items():
            report = Report.from_json(out / file)
            assert report.stamp["env_kwargs"]["process_seed"] == 5, (phase, name)
    assert "| constant:per-task |" in (out / "references.md").read_text()
    assert "| planner |" in capsys.readouterr().out
    # a second run into the same folder replaces only its own files; a folder of someone else's is refused
    assert main(args + env) == 0
    other = tmp_path / "theirs"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(SystemExit) as exit_:
        main(args[:-1] + [str(other)] + env)
    assert exit_.value.code == 2 and (other / "notes.txt").read_text() == "mine"


def test_unknown_tasks_are_named():
    with pytest.raises(ValueError, match=r"\['synth-999'\] are not tasks of split 'synthetic'"):
        evaluate_references("synthetic", tasks=["synth-999"], progress=False)


def test_metaworld_references_are_random_and_the_expert_and_phases_are_checked():
    refs = evaluate_references("wm3c", episodes=1, tasks=["door-open"], progress=False, obs_mode="state")
    assert list(refs) == ["test"] and set(refs["test"]) == {"random", "expert"}
    scores = reference_scores(refs)["test"]
    assert scores["expert"]["normalized"] is None  # no planner: raw success only
    assert scores["expert"]["score"]["recombination"] == 1.0 >= scores["random"]["score"]["recombination"]
    with pytest.raises(ValueError, match=r"phases \['all'\] are not train or test"):
        evaluate_references("wm3c", phases=("all",), progress=False)
