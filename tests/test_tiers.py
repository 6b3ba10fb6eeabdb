"""The test tiers (tests/conftest.py): the README's commands, .ci/run and pyproject's markers
say the same, and the marking rules put each test where the README says."""
import os
import re
import tomllib

import pytest

import conftest
from helpers import ROOT


def _read(path):
    with open(os.path.join(ROOT, path)) as f:
        return f.read()


def _pytest_commands(text):
    """Every `.venv/bin/python -m pytest ...` command line in `text`, up to the end of its
    line or the closing backtick."""
    return re.findall(r"\.venv/bin/python -m pytest[^`\n]*", text)


def test_readme_setup_test_command_is_what_ci_runs():
    # the set-up block (before the first rule) shows two commands, the second is the test
    # command; .ci/run runs it, and the long tier after it, with the same arguments
    setup = _read("README.md").split("\n---\n")[0]
    commands = [line.strip() for line in setup.splitlines() if line.startswith("    ")]
    assert len(commands) == 2, commands
    readme_test = _pytest_commands(commands[1])
    assert len(readme_test) == 1, commands[1]
    ci = [c.strip() for c in _pytest_commands(_read(".ci/run"))]
    assert ci == [readme_test[0].strip(), ".venv/bin/python -m pytest -n auto -m long"], ci
    assert '-m "not long"' in readme_test[0]
    # the long tier's and the everyday tier's one-line commands are in the set-up text
    shown = [c.strip() for c in _pytest_commands(setup)]
    assert ".venv/bin/python -m pytest -n auto -m long" in shown, shown
    assert '.venv/bin/python -m pytest -n auto -m "not slow"' in shown, shown


def test_markers_are_declared():
    with open(os.path.join(ROOT, "pyproject.toml"), "rb") as f:
        ini = tomllib.load(f)["tool"]["pytest"]["ini_options"]
    declared = {m.split(":")[0] for m in ini["markers"]}
    assert {"mpi", "slow", "long", "extended"} <= declared, declared


@pytest.mark.parametrize("nodeid,marks,want", [
    ("tests/test_config.py::test_x", set(), []),
    ("tests/test_config.py::test_x[a-1]", {"mpi"}, ["slow"]),
    ("tests/test_config.py::test_x", {"extended"}, ["long", "slow"]),
    ("tests/test_config.py::test_x", {"long"}, ["slow"]),
    ("tests/test_config.py::test_x", {"long", "slow"}, []),
])
def test_tier_rules(nodeid, marks, want):
    # long implies slow; mpi is slow, not long; a test marked by hand keeps its marks
    assert conftest.tier_marks(nodeid, marks) == want


def test_module_and_test_lists_name_what_exists():
    # a name that no longer exists (a file or test renamed) would put its tests in the wrong
    # tier without a word
    for group in ("LONG_MODULES", "SLOW_MODULES"):
        for name in getattr(conftest, group):
            found = [d for d, _, files in os.walk(os.path.join(ROOT, "tests")) if name in files]
            assert found, f"{group}: {name} not found"
            assert conftest.tier_marks(f"tests/{name}::test_x", set())[-1] == "slow"
            if group == "LONG_MODULES":
                assert conftest.tier_marks(f"tests/{name}::test_x", set()) == ["long", "slow"]
    for group in ("LONG_TESTS", "SLOW_TESTS"):
        for nodeid in getattr(conftest, group):
            path, name = nodeid.split("::")
            assert re.search(rf"^def {name}\(", _read(path), re.M), f"{group}: {nodeid}"
            assert "slow" in conftest.tier_marks(nodeid + "[p]", set())
