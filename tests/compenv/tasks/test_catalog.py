"""The catalog: all 50 Meta-World v3 tasks, their tokens, ids, and the lookup API."""

from __future__ import annotations

import gymnasium as gym
import pytest
import yaml

import compenv
from compenv.tasks.catalog import CatalogError, _parse_family, families, get_family

# The appendix table of the WM3C paper, "Task descriptions in Meta-World training and test sets".
PAPER_TOKENS = {
    "box-close": ("pick-place", "cover"),
    "bin-picking": ("pick-place", "bin"),
    "basketball": ("pick-place", "basketball"),
    "soccer": ("push", "soccer"),
    "button-press": ("press", "button"),
    "coffee-pull": ("pull", "mug"),
    "dial-turn": ("open", "dial"),
    "door-close": ("close", "door"),
    "door-lock": ("lock", "door"),
    "door-unlock": ("unlock", "door"),
    "faucet-open": ("open", "faucet"),
    "handle-pull": ("pull", "handle"),
    "push-back": ("push", "puck"),
    "push": ("push", "puck"),
    "plate-slide-back": ("retrieve", "plate"),
    "sweep": ("sweep", "puck"),
    "window-close": ("close", "window"),
    "drawer-open": ("open", "drawer"),
    "faucet-close": ("close", "faucet"),
    "coffee-push": ("push", "mug"),
    "handle-press": ("press", "handle"),
    "drawer-close": ("close", "drawer"),
    "window-open": ("open", "window"),
    "door-open": ("open", "door"),
    "plate-slide": ("push", "plate"),
    "handle-press-side": ("press-side", "handle"),
    "coffee-button": ("press", "coffee-button"),
}


def test_catalog_holds_every_metaworld_v3_task():
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    specs = compenv.tasks(family="metaworld")
    assert len(specs) == 50
    assert sorted(t.metaworld_name for t in specs) == sorted(ALL_V3_ENVIRONMENTS)
    assert all(t.metaworld_name == f"{t.name}-v3" for t in specs)
    assert len({t.name for t in specs}) == 50


def test_paper_tasks_carry_the_papers_tokens():
    for name, (verb, obj) in PAPER_TOKENS.items():
        spec = compenv.get_task(name)
        assert (spec.verb, spec.object) == (verb, obj), name


def test_token_ids_are_stable_positions_in_ordered_vocabularies():
    fam = get_family("metaworld")
    assert list(fam.components) == ["verb", "object"]
    for comp, vocab in fam.components.items():
        assert len(set(vocab)) == len(vocab), comp
    for spec in fam.tasks.values():
        assert spec.token_ids == tuple(fam.components[c].index(spec.tokens[c]) for c in fam.components)
        assert spec.description and spec.description.endswith(".")
    assert fam.token_id("verb", "pick-place") == 0
    assert list(fam.nvec) == [len(fam.components["verb"]), len(fam.components["object"])]


def test_every_task_is_registered_with_serializable_kwargs():
    assert set(compenv.ENTRY_POINTS) == {f.name for f in families()}
    for spec in compenv.tasks():
        env_spec = gym.spec(spec.env_id)
        assert env_spec.entry_point == compenv.ENTRY_POINTS[spec.family]
        assert env_spec.kwargs == {"task": spec.name}
        restored = gym.envs.registration.EnvSpec.from_json(env_spec.to_json())
        assert restored == env_spec


def test_get_task_by_name_and_by_env_id():
    spec = compenv.get_task("door-open")
    assert spec.env_id == "CompMW/door-open-v0"
    assert compenv.get_task("CompMW/door-open-v0") is spec
    assert spec.tokens == {"verb": "open", "object": "door"}
    assert spec.phase("wm3c") == "test" and spec.kind("wm3c") == "recombination"
    assert compenv.get_task("door-close").phase() == "train"
    assert compenv.get_task("reach").phase("wm3c") is None


def test_unknown_task_suggests_the_closest_names():
    with pytest.raises(compenv.UnknownTaskError, match="Did you mean 'door-open'"):
        compenv.get_task("dor-open")
    with pytest.raises(ValueError, match="door-open"):
        compenv.make("dor-open")


def test_tasks_filters():
    opens = compenv.tasks(verb="open")
    assert {t.name for t in opens} == {"dial-turn", "faucet-open", "window-open", "door-open", "drawer-open"}
    assert {t.name for t in compenv.tasks(object="door", split="wm3c", phase="train")} == {
        "door-close",
        "door-lock",
        "door-unlock",
    }
    assert [t.name for t in compenv.tasks(split="wm3c", phase="test")] == list(compenv.load_split("wm3c").test)
    with pytest.raises(ValueError, match="needs a split"):
        compenv.tasks(phase="test")
    with pytest.raises(ValueError, match="allowed: train, test"):
        compenv.tasks(split="wm3c", phase="validation")
    with pytest.raises(ValueError, match="Did you mean 'open'"):
        compenv.tasks(verb="opne")


def test_spec_without_a_component_says_which_it_has():
    spec = compenv.get_task("reach")
    with pytest.raises(AttributeError, match="no 'l1' component"):
        spec._token("l1")


def _catalog(**overrides):
    data = yaml.safe_load(
        """
        family: metaworld
        env_namespace: CompMW
        components: {verb: [open, close], object: [door]}
        tasks:
          door-open: {metaworld: door-open-v3, verb: open, object: door, description: Open it.}
          door-close: {metaworld: door-close-v3, verb: close, object: door, description: Close it.}
        """
    )
    data.update(overrides)
    return data


def test_catalog_validation_names_each_broken_rule():
    _parse_family(_catalog(), "ok.yaml")  # the baseline is valid
    bad = _catalog(components={"verb": ["open", "open", "close"], "object": ["door", "lid"]})
    with pytest.raises(CatalogError) as err:
        _parse_family(bad, "bad.yaml")
    assert "bad.yaml" in str(err.value)
    assert "duplicate tokens ['open']" in str(err.value)
    assert "tokens used by no task: ['lid']" in str(err.value)
    bad = _catalog()
    bad["tasks"]["door-open"]["verb"] = "shut"
    bad["tasks"]["door-close"]["description"] = ""
    with pytest.raises(CatalogError) as err:
        _parse_family(bad, "bad.yaml")
    assert "task 'door-open': tokens not in the vocabulary: verb='shut'" in str(err.value)
    assert "task 'door-close': missing description" in str(err.value)
