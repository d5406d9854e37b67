"""The version is defined once (``version`` in pyproject.toml); ``ssprog.__version__`` reads it
from the installed metadata."""

from __future__ import annotations

from importlib.metadata import version
from pathlib import Path

import pytest

import ssprog

PYPROJECT = Path(__file__).resolve().parents[1] / "pyproject.toml"


def test_version_is_the_one_in_pyproject():
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    declared = tomllib.loads(PYPROJECT.read_text())["project"]["version"]
    # differs after a version bump until the package is reinstalled: pip install -e ".[dev]"
    assert ssprog.__version__ == version("ssprog") == declared
