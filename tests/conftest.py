"""Shared fixtures: the Mantis, and solo12 from example-robot-data as a second, unrelated URDF."""
from __future__ import annotations

import importlib.metadata
from pathlib import Path

import pytest

import dynamics


@pytest.fixture(scope="session")
def mantis() -> dynamics.Robot:
    return dynamics.load_robot()


@pytest.fixture(scope="session")
def solo12_path() -> Path:
    # example-robot-data is a declared test dependency: a missing copy fails, it does not skip.
    root = Path(importlib.metadata.distribution("example-robot-data").locate_file(""))
    found = sorted(root.glob("**/solo_description/robots/solo12.urdf"))
    assert found, f"solo12.urdf not found below {root}"
    return found[0]


@pytest.fixture(scope="session")
def solo12(solo12_path) -> dynamics.Robot:
    return dynamics.load_robot(solo12_path)


@pytest.fixture(scope="session", params=["mantis", "solo12"])
def legged(request) -> dynamics.Robot:
    """Each of the two robots in turn."""
    return request.getfixturevalue(request.param)
