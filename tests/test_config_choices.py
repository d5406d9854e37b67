"""Every choice of every config group composes, validates and instantiates (so a renamed key
or a broken preset fails here, not in a user's sweep)."""

from __future__ import annotations

import pytest
import torch
from conftest import compose_config
from hydra.utils import instantiate
from omegaconf import OmegaConf

from ssprog.cli import CONF_DIR
from ssprog.config.validate import ConfigError, validate

GROUPS = ("system", "dataset", "model", "optimizer", "scheduler", "trainer", "program",
          "tracking", "experiment", "search")


def choices() -> list[tuple[str, str]]:
    out = [(g, p.stem) for g in GROUPS for p in sorted((CONF_DIR / g).glob("*.yaml"))]
    assert len(out) > 20
    return out


@pytest.mark.parametrize(("group", "choice"), choices(), ids=lambda v: str(v))
def test_choice_composes_validates_and_instantiates(group, choice, tmp_path):
    overrides = [f"{group}={choice}"]
    if (group, choice) == ("dataset", "csv"):  # needs a file: a missing one is named
        with pytest.raises(ConfigError, match="dataset.generator.path"):
            validate(compose_config([*overrides, f"dataset.generator.path={tmp_path}/no.csv"]))
        return
    cfg = compose_config(overrides)
    v = validate(cfg)  # builds the system and the model, checks every range
    assert v.system.n_states == len(v.system.state_names)
    model = instantiate(cfg.model, _convert_="all")
    if isinstance(model, torch.nn.Module) and list(model.parameters()):  # trained nets
        opt = instantiate(cfg.optimizer)(params=model.parameters())
        if cfg.scheduler is not None:
            instantiate(cfg.scheduler)(optimizer=opt)
    if cfg.get("search") is not None:
        assert OmegaConf.select(cfg, "search.n_trials") >= 1
