"""The package works from a wheel: built from this checkout, installed (not editable) into a
fresh virtual environment, ``ssprog experiment=tiny`` runs from an empty folder elsewhere and
finds its config tree inside the installed package.

Installing every dependency from the registry would take minutes, so the fresh environment
reuses the running interpreter's: a ``.pth`` file lists its site-packages folders. A ``.pth``
line is a plain sys.path entry (the ``.pth`` files inside that folder are not read), so the
checkout's editable install (``__editable__.ssprog-*.pth``) does not leak in, and the new
environment's own site-packages comes first; the test checks where ``ssprog`` is imported
from."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import mlflow
import pytest

pytestmark = pytest.mark.slow  # a wheel build, a venv and a whole job in a subprocess

ROOT = Path(__file__).resolve().parents[1]
BIN = "Scripts" if os.name == "nt" else "bin"


def _deps() -> list[str]:
    """This interpreter's site-packages folders, which the new venv borrows."""
    return sorted({sysconfig.get_paths()[k] for k in ("purelib", "platlib")})


def _run(cmd: list, **kw) -> subprocess.CompletedProcess:
    proc = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, **kw)
    assert proc.returncode == 0, f"{cmd} exited {proc.returncode}:\n{proc.stdout}\n{proc.stderr}"
    return proc


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """A wheel of the checkout. Built from a copy of what goes into it, so that no ``build/``
    folder is left in the checkout (nor stale files from an older one packed)."""
    src = tmp_path_factory.mktemp("sdist")
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        if (ROOT / name).exists():
            shutil.copy2(ROOT / name, src / name)
    junk = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    shutil.copytree(ROOT / "conf", src / "conf", ignore=junk)  # src/ssprog/conf links to it
    shutil.copytree(ROOT / "src", src / "src", ignore=junk, symlinks=True)
    out = tmp_path_factory.mktemp("dist")
    _run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index"]
        + ["-q", "-w", out, src],
        timeout=300,
    )
    (whl,) = out.glob("ssprog-*.whl")
    return whl


@pytest.fixture(scope="module")
def venv(wheel, tmp_path_factory) -> Path:
    """A fresh venv with the wheel installed (no dependencies: they come from this one)."""
    env = tmp_path_factory.mktemp("venv") / "env"
    _run([sys.executable, "-m", "venv", "--without-pip", env], timeout=120)
    python = env / BIN / "python"
    site = _run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"])
    (Path(site.stdout.strip()) / "_ssprog_test_deps.pth").write_text("\n".join(_deps()))
    # pip comes from this interpreter's site-packages and installs into the new prefix;
    # --ignore-installed: never touch the editable ssprog it can see there
    _run(
        [python, "-m", "pip", "install", "-q", "--no-deps", "--no-index", "--ignore-installed"]
        + ["--no-compile", "--disable-pip-version-check", wheel],
        timeout=300,
    )
    return env


def _env(venv: Path) -> dict[str, str]:
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP", "MLFLOW_TRACKING_URI")
        and not k.startswith("SSPROG_")
    }
    env["VIRTUAL_ENV"] = str(venv)
    env["PATH"] = os.pathsep.join([str(venv / BIN), env.get("PATH", "")])
    return env


def test_wheel_install_runs_the_tiny_job_outside_the_checkout(venv, tmp_path):
    work = tmp_path / "work"
    work.mkdir()
    where = _run(
        [
            venv / BIN / "python",
            "-c",
            "import sys, ssprog, ssprog.conf as c; print(ssprog.__file__); print(c.CONF_DIR); "
            "print(ssprog.__version__); print(*sys.path)",
        ],
        cwd=work,
        env=_env(venv),
    ).stdout.split()
    prefix = venv.resolve()
    assert Path(where[0]).resolve().is_relative_to(prefix), where  # not the checkout's src/
    conf = Path(where[1])
    assert conf.is_relative_to(prefix) and (conf / "config.yaml").is_file(), where
    assert (conf / "experiment" / "tiny.yaml").is_file()  # the groups are package data too
    from ssprog import __version__

    assert where[2] == __version__
    borrowed = {Path(p).resolve() for p in _deps()}
    leaked = [
        p
        for p in where[3:]
        if p and Path(p).resolve().is_relative_to(ROOT) and Path(p).resolve() not in borrowed
    ]
    assert not leaked, leaked  # no checkout folder on sys.path (its editable install: src/)

    proc = subprocess.run(
        [venv / BIN / "ssprog", "experiment=tiny"],
        cwd=work,
        env=_env(venv),
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    client = mlflow.MlflowClient(f"sqlite:///{work / 'mlflow.db'}")
    exp = client.get_experiment_by_name("ssprog")
    (run,) = client.search_runs([exp.experiment_id])
    assert run.info.status == "FINISHED", run.data.tags.get("error")
