"""Shared fixtures: the Mantis, and solo12 from example-robot-data as a second, unrelated URDF;
the `quick` marker on a fast, representative subset (`python -m pytest -q -m quick`)."""
from __future__ import annotations

import importlib.metadata
from pathlib import Path

import pytest

import dynamics


# Whole files, each taking seconds rather than minutes (pytest --durations): the DCT and SCOPE,
# the heads and arms, the GA, reading a URDF, contact and servo sets (with one short trial), the
# support polygon, the study file, statistics, the commands' help, defaults and refusals. Left out: physics parities, whole trials and studies, the browser.
QUICK = ("test_dct.py", "test_arms.py", "test_heads.py", "test_compress.py", "test_history.py", "test_ssga.py",
         "test_cpg.py", "test_robot.py", "test_mantis_urdf.py", "test_kinematics.py", "test_collision.py",
         "test_parameters.py", "test_stability.py", "test_study.py", "test_stats.py", "test_help.py",
         "test_commands.py")


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.path.name in QUICK:
            item.add_marker(pytest.mark.quick)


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
