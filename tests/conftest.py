"""Shared fixtures: composing the real config tree, a throw-away MLflow store."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hypothesis import settings

import ssprog.config  # noqa: F401  (registers the config schemas)
from ssprog.conf import CONF_DIR

torch.set_num_threads(1)
os.environ.setdefault("MLFLOW_ENABLE_ASYNC_LOGGING", "false")

# Property tests draw the same examples on every machine (CI reruns on a fresh clone must not
# depend on luck); HYPOTHESIS_PROFILE=explore draws new ones, as a developer's search for bugs.
settings.register_profile("deterministic", derandomize=True, database=None)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "deterministic"))


def compose_config(overrides: list[str] | None = None):
    """Compose ``conf/config.yaml`` with overrides, as the ``ssprog`` app would."""
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose(config_name="config", overrides=list(overrides or []))


@pytest.fixture(scope="session")
def _empty_store_db(tmp_path_factory) -> Path:
    """One migrated, empty sqlite store per session (MLflow's migrations take seconds)."""
    import mlflow

    db = tmp_path_factory.mktemp("store-template") / "mlflow.db"
    mlflow.MlflowClient(f"sqlite:///{db}").search_experiments()
    return db


@pytest.fixture
def store(tmp_path, _empty_store_db):
    """A fresh sqlite MLflow store URI in a temporary directory (a copy of an empty store)."""
    shutil.copyfile(_empty_store_db, tmp_path / "mlflow.db")
    return f"sqlite:///{tmp_path / 'mlflow.db'}"


@pytest.fixture
def tiny(store):
    """Overrides for a seconds-long job logging to the temporary store."""
    return ["experiment=tiny", f"tracking.tracking_uri={store}", "torch_threads=1"]
