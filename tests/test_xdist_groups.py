"""tests/conftest.py: the tests that use a module fixture of their module share one xdist group."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def built_once():
    return object()


def test_a_test_of_a_module_fixture_is_in_its_modules_group(request, built_once):
    mark = request.node.get_closest_marker("xdist_group")
    assert mark is not None and mark.args == ("tests/test_xdist_groups.py",)


def test_a_test_without_one_is_in_no_group(request):
    assert request.node.get_closest_marker("xdist_group") is None
