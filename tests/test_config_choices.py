"""Every choice of every config group composes, validates and instantiates (so a renamed key
or a broken preset fails here, not in a user's sweep)."""

from __future__ import annotations

import pytest
import torch
from conftest import compose_config
from hydra.utils import instantiate
from omegaconf import OmegaConf

from ssprog.conf import CONF_DIR
from ssprog.config.validate import ConfigError, estimator_node, validate

GROUPS = (
    "system",
    "dataset",
    "model",
    "optimizer",
    "scheduler",
    "trainer",
    "program",
    "tracking",
    "experiment",
    "search",
    "loop",
)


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
    model = v.estimator  # built from the model group without the job's ensemble keys
    assert type(model) is type(instantiate(estimator_node(cfg.model), _convert_="all"))
    if isinstance(model, torch.nn.Module) and list(model.parameters()):  # trained nets
        opt = instantiate(cfg.optimizer)(params=model.parameters())
        if cfg.scheduler is not None:
            instantiate(cfg.scheduler)(optimizer=opt)
    if cfg.get("search") is not None:
        assert OmegaConf.select(cfg, "search.n_trials") >= 1


@pytest.mark.parametrize("model", [p.stem for p in sorted((CONF_DIR / "model").glob("*.yaml"))])
def test_the_smoke_preset_combines_with_every_model(model):
    """``experiment=tiny`` sets its small net as a model choice, so another model replaces
    it instead of failing on keys that model does not have (e.g. dmdc has no n_lift_x)."""
    cfg = compose_config(["experiment=tiny", f"model={model}"])
    validate(cfg)
    assert cfg.dataset.generator.n_trajectories == 12  # the preset's small data stays
    assert cfg.model._target_ == compose_config([f"model={model}"]).model._target_


def test_the_smoke_preset_combines_with_measured_data(tmp_path):
    cfg = compose_config(
        ["experiment=tiny", "dataset=csv", f"dataset.generator.path={tmp_path}/no.csv"]
    )
    assert cfg.trainer.max_epochs == compose_config(["experiment=tiny"]).trainer.max_epochs
    with pytest.raises(ConfigError, match="dataset.generator.path"):  # the file is checked
        validate(cfg)
