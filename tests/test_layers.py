"""The layer contracts (``[tool.importlinter]`` in pyproject.toml, checked by ``lint-imports``)
hold on this tree, and a new forbidden import in a copy of it breaks them."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINT = Path(sys.executable).parent / "lint-imports"


@pytest.fixture
def tree(tmp_path) -> Path:
    """A copy of the package, to import from instead of the checkout (``PYTHONPATH``)."""
    shutil.copytree(
        ROOT / "src" / "ssprog",
        tmp_path / "src" / "ssprog",
        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"),
    )
    return tmp_path / "src"


def lint(src: Path) -> subprocess.CompletedProcess:
    """``lint-imports`` with the checkout's contracts (its pyproject.toml, read from the working
    folder) on the package found first on ``PYTHONPATH``: ``src``'s copy."""
    env = dict(os.environ, PYTHONPATH=str(src))
    return subprocess.run(
        [LINT, "--no-cache"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_contracts_hold_on_the_tree(tree):
    proc = lint(tree)
    assert proc.returncode == 0 and " BROKEN" not in proc.stdout, proc.stdout + proc.stderr
    assert " KEPT" in proc.stdout


@pytest.mark.parametrize(
    "module, line, contract, chain",
    [
        (
            "simulate.py",
            "import ssprog.tracking",
            "Numerics do not import the workflow layer",
            "ssprog.simulate -> ssprog.tracking",
        ),
        (
            "models/koopman.py",
            "import mlflow",
            "Numerics do not import the workflow layer",
            "ssprog.models.koopman -> mlflow",
        ),
        (
            "stages/__init__.py",
            "from omegaconf import OmegaConf",
            "Stages do not import the workflow layer",
            "ssprog.stages -> omegaconf",
        ),
        (
            "systems/base.py",
            "import ssprog.simulate",
            "Numerics layers",
            "ssprog.systems.base -> ssprog.simulate",
        ),
    ],
)
def test_a_new_forbidden_import_breaks_a_contract(tree, module, line, contract, chain):
    path = tree / "ssprog" / module
    path.write_text(path.read_text() + f"\n{line}  # the forbidden import\n")
    proc = lint(tree)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    broken = [ln for ln in proc.stdout.splitlines() if " BROKEN" in ln]
    assert [ln for ln in broken if ln.startswith(contract)], proc.stdout
    assert chain in proc.stdout, proc.stdout
