"""Record a split's episodes with an agent as a Minari dataset (``compenv dataset record``).

Every task of the split's phase gets its own env wrapped in Minari's ``DataCollector``; the first
task's collector creates the dataset (``DataCollector.create_dataset``) and every later one adds its
episodes to it (``DataCollector.add_to_dataset``), so the files are Minari's own. Each step's
``infos`` keep the task (name and index), its tokens and the success flag (:func:`step_data_callback`).
Pixels are stored as raw uint8 arrays (``jpeg_encoding=False``): Minari's default JPEG-encodes image
observations, which is lossy. The dataset is built in a temporary folder beside ``out`` and renamed
onto it when complete.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
import warnings
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from compenv._checks import int_at_least
from compenv.eval.adapters import as_agent
from compenv.eval.agent_api import describe, is_privileged, start_episode
from compenv.eval.loop import episode_seed
from compenv.io import OutputError, check_output
from compenv.registration import make
from compenv.tasks.catalog import PHASES
from compenv.tasks.splits import load_split

__all__ = [
    "DATA_FOLDER",
    "DATA_FORMAT",
    "FORMAT_VERSION",
    "METADATA_KEY",
    "OBS_MODES",
    "DatasetError",
    "record",
    "step_data_callback",
]

#: Version of what compenv adds to a Minari dataset (the ``compenv`` metadata entry, the infos' keys).
FORMAT_VERSION = 1
#: The key of compenv's own entry in the dataset's Minari metadata.
METADATA_KEY = "compenv"
#: Minari's storage back end the datasets are written in (its default; h5py comes with the datasets extra).
DATA_FORMAT = "hdf5"
OBS_MODES = ("pixels", "state")
#: The folder of a Minari dataset's files inside its main folder (``DIR/data``), as Minari names it.
DATA_FOLDER = "data"
#: Env settings that ``record`` sets itself: given as ``env_kwargs`` they are refused.
_OWN_ENV_KEYS = ("obs_mode", "privileged", "max_episode_steps", "include_tokens", "render_mode")


class DatasetError(ValueError):
    """A dataset that cannot be recorded or read as asked: the message names the value and what is allowed."""


def _minari() -> Any:
    try:
        import minari
    except ImportError as err:  # pragma: no cover - the datasets extra installs it
        raise DatasetError(f"datasets need Minari: pip install 'compenv[datasets]' ({err})") from err
    return minari


def step_data_callback(task_index: dict[str, int]) -> type:
    """A Minari ``StepDataCallback`` class whose ``infos`` are what every CompMW step has: the
    success flag, the task's name and index (``task_index``), its verb, object and token ids.

    The true state of a privileged agent's env (``info["state"]``) is left out, so that a dataset
    recorded with the expert holds what one recorded with any other agent holds.
    """
    minari = _minari()
    index = dict(task_index)

    class CompenvStepData(minari.StepDataCallback):
        def __call__(self, env: Any, **kwargs: Any) -> dict[str, Any]:
            data = super().__call__(env, **kwargs)
            info = data["info"]
            data["info"] = {
                "success": bool(info["success"]),
                "task": str(info["task"]),
                "task_id": np.int64(index[info["task"]]),
                "verb": str(info["verb"]),
                "object": str(info["object"]),
                "token_ids": np.asarray(info["token_ids"], dtype=np.int64),
            }
            return data

    return CompenvStepData


@contextmanager
def _minari_root(root: Path) -> Iterator[None]:
    """Minari's datasets folder set to ``root`` for the block (it reads ``MINARI_DATASETS_PATH``
    when a collector is made and when a dataset is created), restored after."""
    before = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = before


def _check_out(out: Path, force: bool) -> bool:
    """Refuse an ``out`` that holds anything but a dataset of this command (even with ``force``: a
    dataset replaces the whole folder), and an earlier dataset without ``force``. Whether one is there."""
    check_output(out, marker=DATA_FOLDER, own=(DATA_FOLDER,))
    meta = out / DATA_FOLDER / "metadata.json"
    if not out.exists() or not any(out.iterdir()):
        return False
    try:
        ours = METADATA_KEY in json.loads(meta.read_text())
    except (OSError, ValueError):
        ours = False
    if not ours:
        raise OutputError(
            f"--out {str(out)!r} holds a {DATA_FOLDER}/ folder that is not a compenv dataset; choose another --out"
        )
    if not force:
        raise OutputError(f"--out {str(out)!r} holds a dataset; pass --force to replace it, or choose another --out")
    return True


def record(
    agent: Any,
    split: str = "wm3c",
    *,
    out: str | os.PathLike,
    phase: str = "train",
    tasks: Sequence[str] | None = None,
    episodes: int = 1,
    seed: int = 0,
    obs_mode: str = "pixels",
    max_steps: int | None = None,
    force: bool = False,
    progress: bool = True,
    author: str | None = None,
    description: str | None = None,
    **env_kwargs: Any,
) -> Path:
    """Record ``episodes`` episodes of every task of ``split``'s ``phase`` with ``agent`` into the
    Minari dataset folder ``out`` (``out/data``), and return ``out``.

    ``agent`` is what ``compenv.evaluate`` takes (``"expert"``, ``"random"``, a plugin or factory spec,
    an agent object); the random agent is seeded with ``seed``. ``tasks``: only these tasks of the
    phase (default all), in the split's order. Episode ``i`` of task ``t`` is reset
    with a seed drawn from ``(split digest, "dataset|t", i, seed)``: never one of an evaluation's
    episodes, so a dataset can be trained on without meeting the evaluation's goals. ``max_steps``
    cuts episodes short (default: the env's whole episode); ``env_kwargs`` are the envs' settings
    (``size``, ``camera``, ``action_repeat``, ...).
    """
    from tqdm import tqdm

    sp = load_split(split)
    if sp.family != "metaworld":
        raise DatasetError(f"split {sp.name!r} is of family {sp.family!r}; datasets are recorded on Meta-World splits")
    if phase not in PHASES:
        raise DatasetError(f"unknown phase {phase!r}; allowed: {', '.join(PHASES)}")
    if obs_mode not in OBS_MODES:
        raise DatasetError(f"unknown obs_mode {obs_mode!r}; allowed: {', '.join(OBS_MODES)}")
    episodes = int_at_least("episodes", episodes, 1)
    seed = int_at_least("seed", seed, 0)
    if max_steps is not None:
        max_steps = int_at_least("max_steps", max_steps, 1)
    taken = sorted(set(env_kwargs) & set(_OWN_ENV_KEYS))
    if taken:
        raise DatasetError(f"env settings {', '.join(taken)} are set by the recording itself; give the others only")
    minari = _minari()
    out = Path(out)
    replace = _check_out(out, force)

    specs = sp.tasks(phase)
    if tasks is not None:
        names = [s.name for s in specs]
        unknown = [t for t in tasks if t not in names]
        if unknown or not tasks:
            raise DatasetError(
                f"tasks {', '.join(unknown) or '(none)'} are not {phase} tasks of split {sp.name!r}; "
                f"its {phase} tasks: {', '.join(names)}"
            )
        specs = [s for s in specs if s.name in set(tasks)]
    settings = dict(env_kwargs)
    agent_obj = as_agent(agent, seed=seed, env_kwargs=settings)
    privileged = is_privileged(agent_obj)
    task_names = [s.name for s in specs]
    callback = step_data_callback({name: i for i, name in enumerate(task_names)})
    meta = {
        "format_version": FORMAT_VERSION,
        "split": sp.name,
        "split_digest": sp.digest,
        "phase": phase,
        "tasks": task_names,
        "episodes_per_task": episodes,
        "seed": seed,
        "obs_mode": obs_mode,
        "max_steps": max_steps,
        "env_kwargs": settings,
        "agent": agent if isinstance(agent, str) else describe(agent_obj),
        "agent_description": describe(agent_obj),
        "privileged": privileged,
    }
    dataset_id = "compmw-" + re.sub(r"[^A-Za-z0-9_.-]+", "_", f"{sp.name}-{phase}") + "-v0"
    out.parent.mkdir(parents=True, exist_ok=True)
    root = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)).absolute()
    try:
        dataset = None
        with (
            _minari_root(root),
            tqdm(
                total=len(specs) * episodes, desc="record", unit="episode", disable=not progress, dynamic_ncols=True
            ) as bar,
        ):
            for spec in specs:
                kwargs: dict[str, Any] = {"obs_mode": obs_mode, "privileged": privileged, **settings}
                if max_steps is not None:
                    kwargs["max_episode_steps"] = max_steps
                env = make(spec.name, **kwargs)
                collector = minari.DataCollector(
                    env, step_data_callback=callback, record_infos=True, data_format=DATA_FORMAT, jpeg_encoding=False
                )
                try:
                    bar.set_postfix_str(spec.name)
                    seeds = [episode_seed(sp.digest, f"dataset|{spec.name}", i, seed) for i in range(episodes)]
                    for reset_seed in seeds:
                        start_episode(agent_obj, spec)
                        obs, info = collector.reset(seed=reset_seed)
                        done = False
                        while not done:
                            action = np.asarray(agent_obj.act(obs, info), dtype=np.float32)
                            obs, _, terminated, truncated, info = collector.step(action)
                            done = terminated or truncated
                        bar.update(1)
                    if dataset is None:
                        with warnings.catch_warnings():
                            # the metadata Minari recommends but compenv has no value for: said in the docs
                            warnings.filterwarnings(
                                "ignore", message=r"`(code_permalink|author|author_email|eval_env)`"
                            )
                            dataset = collector.create_dataset(
                                dataset_id,
                                algorithm_name=meta["agent"],
                                author=author,
                                description=description
                                or f"compenv: {meta['agent']} on the {phase} tasks of split {sp.name} ({obs_mode})",
                                requirements=[f"compenv=={_version()}"],
                            )
                    else:
                        first = dataset.storage.total_episodes
                        collector.add_to_dataset(dataset)
                        # Minari's add_to_dataset copies the steps but not the episodes' seeds: set them again
                        dataset.storage.update_episode_metadata(
                            [{"seed": s} for s in seeds], episode_indices=range(first, first + episodes)
                        )
                finally:
                    collector.close()
        dataset.storage.update_metadata({METADATA_KEY: meta})
        built = root / dataset_id
        if replace:
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old.", dir=out.parent))
            os.replace(out, old / out.name)
            os.replace(built, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            if out.exists():
                out.rmdir()  # empty (checked above)
            os.replace(built, out)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return out


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("compenv")
    except PackageNotFoundError:  # pragma: no cover - a source tree that was never installed
        return "0.1.0"
