"""Shared fixtures: small split files, and envs that are always closed."""

from __future__ import annotations

import textwrap

import pytest

import compenv


@pytest.fixture
def write_split(tmp_path):
    """Write a split YAML (given as text) into a temporary folder and return its path."""

    def write(text: str, name: str = "split.yaml"):
        path = tmp_path / name
        path.write_text(textwrap.dedent(text))
        return path

    return write


@pytest.fixture
def tiny_split(write_split):
    """A valid three-task split: door-open recombines the open of window-open and the door of door-close."""
    return write_split(
        """
        name: tiny
        family: metaworld
        train: [door-close, window-open]
        test:
          - {task: door-open, kind: recombination}
        """,
        name="tiny.yaml",
    )


@pytest.fixture
def make_env():
    """``compenv.make`` whose envs are closed at the end of the test."""
    made = []

    def make(task, **kwargs):
        env = compenv.make(task, **kwargs)
        made.append(env)
        return env

    yield make
    for env in made:
        env.close()
