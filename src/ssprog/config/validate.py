"""Checks that need the system or cross-field knowledge; every error names its key."""

from __future__ import annotations

import dataclasses
import difflib
import functools
from collections.abc import Callable
from dataclasses import dataclass

from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from ssprog.data.trajectories import TrajectoryData
from ssprog.models.contract import Estimator
from ssprog.programming.objectives import Objective, Ratio, TargetPoint, TargetState
from ssprog.systems.base import System


class ConfigError(ValueError):
    """An invalid configuration value; the message starts with the key."""


def _require(ok: bool, key: str, msg: str) -> None:
    if not ok:
        raise ConfigError(f"{key}: {msg}")


def check_schema(node: DictConfig, prefix: str = "") -> None:
    """Refuse keys that a node's schema dataclass does not declare (``+key=value`` overrides
    bypass Hydra's struct check); raise `ConfigError` naming the key."""
    typ = OmegaConf.get_type(node)
    known = [f.name for f in dataclasses.fields(typ)] if dataclasses.is_dataclass(typ) else None
    for key in node:
        if known is not None and key not in known:
            close = difflib.get_close_matches(str(key), known, n=1)
            hint = f"; did you mean {prefix}{close[0]}?" if close else ""
            raise ConfigError(f"{prefix}{key}: unknown key (not in {typ.__name__}){hint}")
        child = node._get_node(key)
        if isinstance(child, DictConfig) and not child._is_missing() and not child._is_none():
            check_schema(child, f"{prefix}{key}.")


def _state(system: System, target, key: str) -> int:
    try:
        return system.state_index(target)
    except ValueError as err:
        raise ConfigError(f"{key}: {err}") from err


def build_objective(program: DictConfig, system: System) -> Objective:
    """The `Objective` described by the ``program`` group."""
    kind = program.objective
    if kind == "state":
        i = _state(system, program.target, "program.target")
        return TargetState(i, program.sense, name=system.state_names[i])
    if kind == "ratio":
        _require(program.denominator is not None, "program.denominator", "needed for a ratio")
        return Ratio(
            _state(system, program.target, "program.target"),
            _state(system, program.denominator, "program.denominator"),
            program.sense,
        )
    if kind == "target_point":
        _require(
            program.target_states is not None and program.target_values is not None,
            "program.target_states",
            "target_point needs target_states and target_values",
        )
        idx = [_state(system, s, "program.target_states") for s in program.target_states]
        _require(
            len(idx) == len(program.target_values),
            "program.target_values",
            "must have one value per entry of program.target_states",
        )
        return TargetPoint(idx, list(program.target_values))
    raise ConfigError(f"program.objective: unknown {kind!r} (known: state, ratio, target_point)")


def _build(node: DictConfig, key: str, partial: bool = False, convert: str = "all"):
    """Instantiate a config group (``partial``: as a factory); constructor errors become a
    `ConfigError` naming the key."""
    try:
        if partial:
            return instantiate(node, _convert_=convert, _partial_=True)
        return instantiate(node, _convert_=convert)
    except Exception as err:  # hydra wraps constructor errors
        cause = err.__cause__ or err
        msg = str(cause).splitlines()[0]
        raise ConfigError(msg if msg.startswith(f"{key}.") else f"{key}: {msg}") from err


@dataclass
class Validated:
    """What validation built, handed on to the job: the system, the objective, the data source
    (a measured file is read here, once), the estimator and the optimiser / scheduler
    factories."""

    system: System
    objective: Objective
    data_source: Callable[..., TrajectoryData]
    estimator: Estimator
    optimizer: Callable | None
    scheduler: Callable | None
    new_estimator: Callable[[], Estimator] | None = None  # ensembles: one more member
    members: int = 1
    bootstrap: bool = False


#: what the command line's precheck validated, by the job's config, for the job to reuse
_prechecked: dict[str, Validated] = {}


def precheck(cfg: DictConfig) -> None:
    """Validate a job before anything runs (the command line's first pass) and keep what was
    built, so that the job validates nothing twice and reads a data file once."""
    key = OmegaConf.to_yaml(cfg)
    _prechecked[key] = validate(cfg.copy())


def validate(cfg: DictConfig) -> Validated:
    """Validate the composed config before any work; raise `ConfigError` naming the key.

    Also fills the model sizes left as ``???`` from the system's dimensions. A job that the
    precheck validated reuses its system, objective and data; the estimator is built anew here
    (after the job's seed is set, so its initial weights follow the seed)."""
    done = _prechecked.pop(OmegaConf.to_yaml(cfg), None)
    if done is None:
        check_schema(cfg)
        system = _build(cfg.system, "system")
        _require(isinstance(system, System), "system._target_", "is not an ssprog System")
        _check_tracking(cfg)
        source = _check_data(cfg, system)
        _check_training(cfg)
        _check_program(cfg)
        _check_ensemble(cfg)
        _check_system_use(cfg, system)
    else:
        system, source = done.system, done.data_source
    _fill_sizes(cfg, system)
    node = estimator_node(cfg.model)
    estimator = _build(node, "model")  # constructors check their arguments, naming the key
    _require(
        isinstance(estimator, Estimator),
        "model._target_",
        f"{type(estimator).__name__} does not implement ssprog.models.contract.Estimator "
        "(iterative, prepare, fit, to_koopman)",
    )
    optimizer = _build(cfg.optimizer, "optimizer", convert="none") if cfg.optimizer else None
    scheduler = _build(cfg.scheduler, "scheduler", convert="none") if cfg.scheduler else None
    OmegaConf.resolve(cfg)
    objective = done.objective if done else build_objective(cfg.program, system)
    members = int(cfg.model.get("ensemble", 1))
    bootstrap = bool(cfg.model.get("bootstrap", False))
    _require(
        not bootstrap or members > 1,
        "model.bootstrap",
        "resamples the training data per ensemble member: set model.ensemble > 1",
    )
    _require(
        members == 1 or estimator.iterative or bootstrap,
        "model.bootstrap",
        f"{type(estimator).__name__} is fitted in closed form: its ensemble members "
        "differ only with model.bootstrap=true",
    )
    if members > 1:
        return Validated(
            system,
            objective,
            source,
            estimator,
            optimizer,
            scheduler,
            functools.partial(instantiate, node, _convert_="all"),
            members,
            bootstrap,
        )
    return Validated(system, objective, source, estimator, optimizer, scheduler)


#: keys of every model group that the job reads (`ssprog.config.schema.EnsembleKeys`)
ENSEMBLE_KEYS = ("ensemble", "bootstrap")


def estimator_node(model: DictConfig) -> DictConfig:
    """The model group without the job's ensemble keys: what the estimator is built from."""
    return OmegaConf.masked_copy(model, [k for k in model if k not in ENSEMBLE_KEYS])


def _check_ensemble(cfg: DictConfig) -> None:
    k = cfg.model.get("ensemble", 1)
    _require(k >= 1, "model.ensemble", f"must be >= 1 (1: one model), got {k}")
    _require(
        k == 1 or not cfg.get("resume"),
        "resume",
        "an ensemble run (model.ensemble > 1) cannot be resumed; run it again",
    )
    p = cfg.program
    _require(
        p.robust in ("mean", "lcb", "worst"),
        "program.robust",
        f"must be mean, lcb or worst, got {p.robust!r}",
    )
    _require(p.kappa >= 0, "program.kappa", f"must be >= 0, got {p.kappa}")
    _require(p.trust_width > 0, "program.trust_width", f"must be > 0, got {p.trust_width}")
    _require(
        0 <= p.trust_agree <= 1, "program.trust_agree", f"must be in [0, 1], got {p.trust_agree}"
    )


def _check_tracking(cfg: DictConfig) -> None:
    every = cfg.tracking.checkpoint_every_n_epochs
    _require(
        every >= 0,
        "tracking.checkpoint_every_n_epochs",
        f"must be >= 0 (0: only at the end), got {every}",
    )
    from ssprog.tracking import resolve_tracking_uri  # imports mlflow

    try:
        resolve_tracking_uri(cfg.tracking.tracking_uri)
    except ValueError as err:  # its message names tracking.tracking_uri
        raise ConfigError(str(err)) from err


def _loaded(data: TrajectoryData, system: System, seed: int) -> TrajectoryData:
    """The data source of a measured file: the trajectories read at validation."""
    return data


def _read_measured(cfg: DictConfig, system: System) -> Callable[..., TrajectoryData]:
    """Measured data: the file is read and checked before any work, once."""
    from ssprog.data.measured import DataFileError, read_trajectories_csv

    d, gen = cfg.dataset, cfg.dataset.generator
    try:
        data = read_trajectories_csv(system, **{k: v for k, v in gen.items() if k != "_target_"})
    except DataFileError as err:
        raise ConfigError(f"dataset.generator.path: {err}") from err
    _require(
        data.n_trajectories - d.n_val - d.n_test >= 1,
        "dataset.n_test",
        f"n_val={d.n_val} + n_test={d.n_test} leave no training trajectory out of "
        f"the {data.n_trajectories} in {gen.path}",
    )
    if "horizon" in cfg.model:
        _require(
            cfg.model.horizon <= data.n_steps,
            "model.horizon",
            f"{cfg.model.horizon} is longer than the trajectories in {gen.path} "
            f"({data.n_steps} transitions)",
        )
    return functools.partial(_loaded, data)


def _check_data(cfg: DictConfig, system: System) -> Callable[..., TrajectoryData]:
    """Check the dataset group; return its data source (a measured file is read here)."""
    d = cfg.dataset
    gen = d.generator
    source = _read_measured(cfg, system) if "path" in gen else None
    if "n_trajectories" in gen:
        _require(
            gen.n_trajectories >= 1,
            "dataset.generator.n_trajectories",
            f"must be >= 1, got {gen.n_trajectories}",
        )
        _require(
            d.n_val >= 0 and d.n_test >= 1,
            "dataset.n_test",
            f"need n_val >= 0 and n_test >= 1, got {d.n_val}, {d.n_test}",
        )
        _require(
            gen.n_trajectories - d.n_val - d.n_test >= 1,
            "dataset.n_test",
            f"n_val={d.n_val} + n_test={d.n_test} leave no training trajectory out of "
            f"{gen.n_trajectories}",
        )
    if "input_scale" in gen and "start" in gen:  # ramp_inputs
        from ssprog.data.generators import check_ramp_options

        try:
            check_ramp_options(system, gen.input_scale, gen.start)
        except ValueError as err:  # its message starts with the key
            raise ConfigError(str(err)) from err
    if "n_steps" in gen:
        _require(gen.n_steps >= 2, "dataset.generator.n_steps", f"must be >= 2, got {gen.n_steps}")
        if "horizon" in cfg.model:
            _require(
                cfg.model.horizon <= gen.n_steps - 1,
                "model.horizon",
                f"{cfg.model.horizon} is longer than the trajectories "
                f"({gen.n_steps - 1} transitions)",
            )
    _require(d.batch_size >= 1, "dataset.batch_size", f"must be >= 1, got {d.batch_size}")
    if source is None:
        source = _build(gen, "dataset.generator", partial=True)
    return source


def _check_training(cfg: DictConfig) -> None:
    if "horizon" in cfg.model:
        _require(cfg.model.horizon >= 1, "model.horizon", "must be >= 1")
    if cfg.optimizer is not None and "lr" in cfg.optimizer:
        _require(cfg.optimizer.lr > 0, "optimizer.lr", f"must be > 0, got {cfg.optimizer.lr}")
    _require(cfg.trainer.max_epochs >= 1, "trainer.max_epochs", "must be >= 1")
    _require(
        cfg.trainer.get("diverge_patience", 1) >= 1, "trainer.diverge_patience", "must be >= 1"
    )


def _check_program(cfg: DictConfig) -> None:
    v = cfg.program.verify
    _require(v.tol > 0, "program.verify.tol", f"must be > 0, got {v.tol}")
    _require(v.max_time > 0, "program.verify.max_time", f"must be > 0, got {v.max_time}")
    _require(v.true_grid >= 2, "program.verify.true_grid", "must be >= 2")
    _require(v.n_random >= 0, "program.verify.n_random", "must be >= 0")
    _require(cfg.program.n_grid >= 1, "program.n_grid", "must be >= 1")
    margin = cfg.program.get("stability_margin")
    _require(
        margin is None or 0 <= margin < 1,
        "program.stability_margin",
        f"must be in [0, 1) or null, got {margin}",
    )
    _require(cfg.program.get("newton_tol", 1.0) > 0, "program.newton_tol", "must be > 0")
    _require(cfg.program.get("newton_maxiter", 1) >= 1, "program.newton_maxiter", "must be >= 1")
    _require(
        cfg.program.sense in ("max", "min"),
        "program.sense",
        f"must be 'max' or 'min', got {cfg.program.sense!r}",
    )


def _fill_sizes(cfg: DictConfig, system: System) -> None:
    for key, value in (("n_states", system.n_states), ("n_inputs", system.n_inputs)):
        # `in` on a DictConfig is False for ??? values, hence keys()
        if key in cfg.model.keys() and OmegaConf.is_missing(cfg.model, key):  # noqa: SIM118
            cfg.model[key] = value  # mbrl-lib style: sizes left as ??? come from the system


def _check_system_use(cfg: DictConfig, system: System) -> None:
    gen = cfg.dataset.generator
    _require(
        not cfg.model.get("conserve", False) or system.conservation_laws() is not None,
        "model.conserve",
        f"system '{system.name}' has no conservation laws to keep",
    )
    _require(
        not gen.get("on_class", False) or system.conservation_laws() is not None,
        "dataset.generator.on_class",
        f"system '{system.name}' has no conservation laws, so no class to draw on",
    )
    if system.x0 is None:
        raise ConfigError("system.x0: a common initial state is needed for verification")
