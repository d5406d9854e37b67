"""Every config composes and instantiates; invalid values fail early naming the key."""

from __future__ import annotations

import pytest
from conftest import compose_config
from hydra.errors import ConfigCompositionException
from hydra.utils import instantiate

from ssprog.config.validate import ConfigError, estimator_node, validate


def test_default_config_composes_and_instantiates():
    cfg = compose_config()
    v = validate(cfg)
    assert v.system.n_states == 5 and v.objective.describe() == "max x3"
    assert (cfg.model.n_states, cfg.model.n_inputs) == (5, 2)  # filled from the system
    net = instantiate(estimator_node(cfg.model))
    assert net.psi_x(__import__("torch").zeros(1, 5)).shape[-1] == 5 + cfg.model.n_lift_x
    opt = instantiate(cfg.optimizer)
    assert opt.func.__name__ == "Adam" and opt.keywords["lr"] > 0
    assert cfg.scheduler.T_max == cfg.trainer.max_epochs


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("model.widht=3", "widht"),
        ("model.width=abc", "model.width"),
        ("system.dt=fast", "system.dt"),
        ("trainer.max_epochs=many", "trainer.max_epochs"),
        ("program.verify.tol=[1]", "program.verify.tol"),
    ],
)
def test_composition_errors_name_the_key(override, key):
    with pytest.raises(ConfigCompositionException) as info:
        compose_config([override])
    text = str(info.value) + str(info.value.__cause__)
    assert key in text


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("system.dt=0", "system.dt: must be > 0"),
        ("system.dt=-0.1", "system.dt: must be > 0"),
        ("system.input_low=[0,20]", r"system.input_low\[1\]=20.0 is above"),
        ("program.target=x9", "program.target: unknown target state 'x9'"),
        ("program.target=7", "program.target: unknown target state"),
        ("dataset.generator.n_trajectories=0", "dataset.generator.n_trajectories: must be >= 1"),
        ("dataset.n_test=95", "dataset.n_test"),
        ("model.horizon=500", "model.horizon: 500 is longer than the trajectories"),
        ("optimizer.lr=0", "optimizer.lr: must be > 0"),
        ("program.sense=up", "program.sense"),
        ("+system.params.k42=1", "system.params.k42: unknown parameter"),
    ],
)
def test_value_errors_name_the_key(override, message):
    cfg = compose_config([override])
    with pytest.raises(ConfigError, match=message):
        validate(cfg)


def test_sweep_precheck_composes_each_job_as_hydra_does():
    """The precheck composes a sweep's tree once per set of group choices and assigns the
    plain key=value sweeps on copies: the same configs as Hydra's compose, job by job, and
    a bad value in a later job is still named with its job."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from omegaconf import OmegaConf

    from ssprog.conf import CONF_DIR
    from ssprog.config.precheck import compose_jobs, first_error, job_overrides

    args = [
        "model=deepdmd,deepdmd_sep_ux",
        "seed=0,1",
        "trainer.max_epochs=3",
        "++program.n_best=2",
        "experiment=tiny",
        "dataset.n_test=3",
    ]
    jobs = job_overrides(args, multirun=True)
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        fast = [OmegaConf.to_yaml(c) for c in compose_jobs(jobs, CONF_DIR)]
        slow = [OmegaConf.to_yaml(compose(config_name="config", overrides=j)) for j in jobs]
    assert len(jobs) == 4 and fast == slow
    assert len(set(fast)) == 4  # the seeds and models really differ
    err = first_error(["-m", "seed=0,1", "model.width=8,wide"], CONF_DIR)
    assert err.startswith("job 1 (seed=0 model.width=wide): model.width: Value 'wide'")
