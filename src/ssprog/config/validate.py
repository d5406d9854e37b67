"""Checks that need the system or cross-field knowledge; every error names its key."""

from __future__ import annotations

import dataclasses
import difflib
import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from hydra.utils import instantiate
from omegaconf import DictConfig, ListConfig, OmegaConf

from ssprog.config.errors import ConfigError
from ssprog.config.errors import require as _require
from ssprog.config.resources import available_memory, check_memory, check_trainer
from ssprog.config.values import ACCEPTS_INF, LOWER, UPPER, check_values
from ssprog.data.trajectories import TrajectoryData
from ssprog.models.contract import Estimator
from ssprog.programming.objectives import Objective, Ratio, TargetPoint, TargetState
from ssprog.programming.sampling import DESIGNS, is_power_of_two
from ssprog.programming.spec import ProgramSpec, build_spec
from ssprog.systems.base import System

__all__ = [
    "ACCEPTS_INF",
    "LOWER",
    "UPPER",
    "ConfigError",
    "Validated",
    "available_memory",
    "check_trainer",
    "check_values",
    "precheck",
    "validate",
]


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
        i = _state(system, program.target, "program.target")
        j = _state(system, program.denominator, "program.denominator")
        _require(
            i != j,
            "program.denominator",
            f"is the numerator program.target ({system.state_names[i]}): the ratio is 1 "
            "at every input",
        )
        return Ratio(i, j, program.sense)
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
    spec: ProgramSpec | None = None  # program.constraints / input_cost / fixed_inputs, if any
    sweep: tuple[int, np.ndarray] | None = None  # program.sweep_input: (input index, values)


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
        check_values(cfg)
        system = _build(cfg.system, "system")
        _require(isinstance(system, System), "system._target_", "is not an ssprog System")
        _check_tracking(cfg)
        check_memory(cfg, system)
        source = _check_data(cfg, system)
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
    if done is None and estimator.iterative:  # trained by Lightning: can this machine do it?
        check_trainer(cfg.trainer)
    optimizer = _build(cfg.optimizer, "optimizer", convert="none") if cfg.optimizer else None
    scheduler = _build(cfg.scheduler, "scheduler", convert="none") if cfg.scheduler else None
    OmegaConf.resolve(cfg)
    objective = done.objective if done else build_objective(cfg.program, system)
    spec = done.spec if done else program_spec(cfg.program, system)
    sweep = done.sweep if done else _sweep_input(cfg.program, system)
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
            spec,
            sweep,
        )
    return Validated(
        system, objective, source, estimator, optimizer, scheduler, spec=spec, sweep=sweep
    )


def _plain(node: Any) -> Any:
    """A config node as plain Python (lists, dicts, scalars)."""
    if isinstance(node, DictConfig | ListConfig):
        return OmegaConf.to_container(node, resolve=True)
    return node


def _numbers(values: Any, key: str) -> None:
    """Refuse a non-number among ``values`` (a list or a mapping's values), naming ``key``."""
    items = values.items() if isinstance(values, dict) else enumerate(values)
    for k, x in items:
        at = f".{k}" if isinstance(values, dict) else f"[{k}]"
        _require(
            isinstance(x, int | float) and not isinstance(x, bool),
            f"{key}{at}",
            f"must be a number, got {x!r}",
        )


def program_spec(program: DictConfig, system: System) -> ProgramSpec | None:
    """The ``program`` group's constraints, input cost and fixed inputs as a `ProgramSpec`
    (None where none is set: the program is the plain one)."""
    constraints = list(_plain(program.get("constraints")) or [])
    cost, fixed = _plain(program.get("input_cost")), _plain(program.get("fixed_inputs"))
    if not constraints and cost is None and not fixed:
        return None
    if cost is not None:
        _require(
            isinstance(cost, list | dict),
            "program.input_cost",
            f"must be a list of {system.n_inputs} weights (one per input) or a mapping "
            f"input -> weight, got {cost!r}",
        )
        _numbers(cost, "program.input_cost")
    if fixed is not None:
        _require(
            isinstance(fixed, dict),
            "program.fixed_inputs",
            f"must be a mapping input -> value, e.g. {{{system.input_names[0]}: 1.0}}, got "
            f"{fixed!r}",
        )
        _numbers(fixed, "program.fixed_inputs")
    try:
        return build_spec(
            system.state_names,
            system.input_names,
            system.input_bounds,
            constraints,
            cost,
            fixed,
        )
    except ValueError as err:  # its message starts with the key
        raise ConfigError(str(err)) from err


def _sweep_input(program: DictConfig, system: System) -> tuple[int, np.ndarray] | None:
    """``program.sweep_input``: the swept input's index and its values (n across its box, or
    the explicit ``values``), or None when ``input`` is null."""
    sw = program.get("sweep_input")
    if sw is None or sw.get("input") is None:
        return None
    names = list(system.input_names)
    _require(
        sw.input in names,
        "program.sweep_input.input",
        f"unknown input {sw.input!r} (inputs: {', '.join(names)})",
    )
    j = names.index(sw.input)
    held = _plain(program.get("fixed_inputs")) or {}
    _require(
        sw.input not in held,
        "program.sweep_input.input",
        f"{sw.input} is also in program.fixed_inputs; a swept input cannot be held",
    )
    lo, hi = system.input_bounds[j]
    if sw.get("values") is None:
        return j, np.linspace(lo, hi, int(sw.n))
    values = [float(x) for x in sw["values"]]
    _require(bool(values), "program.sweep_input.values", "must not be empty (or null: use n)")
    for i, x in enumerate(values):
        _require(
            lo <= x <= hi,
            f"program.sweep_input.values[{i}]",
            f"{x:g} is outside the input box of {sw.input}: [{lo:g}, {hi:g}]",
        )
    return j, np.array(values)


#: keys of every model group that the job reads (`ssprog.config.schema.EnsembleKeys`)
ENSEMBLE_KEYS = ("ensemble", "bootstrap", "ensemble_training")


def estimator_node(model: DictConfig) -> DictConfig:
    """The model group without the job's ensemble keys: what the estimator is built from."""
    return OmegaConf.masked_copy(model, [k for k in model if k not in ENSEMBLE_KEYS])


def _one_of(value: object, key: str, options: tuple[str, ...]) -> None:
    """``key`` must be one of ``options`` (the error names them: "must be a, b or c")."""
    names = f"{', '.join(options[:-1])} or {options[-1]}"
    _require(value in options, key, f"must be {names}, got {value!r}")


def _check_ensemble(cfg: DictConfig) -> None:
    k = cfg.model.get("ensemble", 1)
    _require(k >= 1, "model.ensemble", f"must be >= 1 (1: one model), got {k}")
    _one_of(
        cfg.model.get("ensemble_training", "batched"),
        "model.ensemble_training",
        ("batched", "sequential"),
    )
    _require(
        k == 1 or not cfg.get("resume"),
        "resume",
        "an ensemble run (model.ensemble > 1) cannot be resumed; run it again",
    )
    loop = cfg.trainer.get("loop", "lightning")
    _one_of(loop, "trainer.loop", ("lightning", "plain"))
    _require(
        loop == "lightning" or not cfg.get("resume"),
        "resume",
        "a trainer.loop=plain run cannot be resumed; run it again",
    )
    p = cfg.program
    _one_of(p.robust, "program.robust", ("mean", "lcb", "worst"))
    _one_of(p.get("refused_members", "fail"), "program.refused_members", ("fail", "drop"))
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
    name = cfg.tracking.experiment_name
    _require(
        bool(name and name.strip()), "tracking.experiment_name", f"must not be empty: {name!r}"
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
    _check_noise(cfg)
    source = _read_measured(cfg, system) if "path" in gen else None
    if "n_trajectories" in gen:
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
    if "x0_low" in gen and "x0_high" in gen:
        _check_box(gen, "x0_low", "x0_high", system.n_states)
    if "tau_low" in gen and "tau_high" in gen:
        _require(
            gen.tau_low <= gen.tau_high,
            "dataset.generator.tau_low",
            f"{gen.tau_low} is above dataset.generator.tau_high={gen.tau_high}",
        )
    if "n_steps" in gen and "horizon" in cfg.model:
        _require(
            cfg.model.horizon <= gen.n_steps - 1,
            "model.horizon",
            f"{cfg.model.horizon} is longer than the trajectories ({gen.n_steps - 1} transitions)",
        )
    if source is None:
        source = _build(gen, "dataset.generator", partial=True)
    return source


def _check_noise(cfg: DictConfig) -> None:
    """``dataset.noise`` / ``noise_kind``: a known kind; no noise on measured data (already
    noisy, and the test error would no longer be against a noise-free truth) nor with
    ``model.rest_weight`` (noisy trajectories never end at rest)."""
    from ssprog.data.noise import NOISE_KINDS

    d = cfg.dataset
    noise, kind = d.get("noise", 0.0), d.get("noise_kind", "relative")
    _require(
        kind in NOISE_KINDS,
        "dataset.noise_kind",
        f"must be one of {', '.join(NOISE_KINDS)}, got {kind!r}",
    )
    if not noise:
        return
    _require(
        "path" not in d.generator,
        "dataset.noise",
        f"{noise} adds simulated noise, but dataset=csv data are measured (already noisy, with "
        "no noise-free truth to test against): set dataset.noise=0",
    )
    _require(
        not cfg.model.get("rest_weight", 0),
        "dataset.noise",
        f"{noise}: noisy trajectories never end at rest, which model.rest_weight="
        f"{cfg.model.get('rest_weight')} fits: set model.rest_weight=0 or dataset.noise=0",
    )


def _per_state(value: Any, key: str, n: int) -> list[float]:
    """A scalar or one number per state, as ``n`` floats."""
    items = list(value) if isinstance(value, ListConfig) else [value]
    numbers = all(isinstance(x, int | float) and not isinstance(x, bool) for x in items)
    _require(
        numbers and len(items) in (1, n),
        key,
        f"must be a number or a list of {n} numbers (one per state), got {value}",
    )
    return [float(x) for x in items] * (n if len(items) == 1 else 1)


def _check_box(gen: DictConfig, low_key: str, high_key: str, n: int) -> None:
    """``gen``'s ``low_key`` <= ``high_key``, state by state."""
    pre = "dataset.generator."
    low = _per_state(gen[low_key], pre + low_key, n)
    high = _per_state(gen[high_key], pre + high_key, n)
    scalar = not isinstance(gen[low_key], ListConfig) and not isinstance(gen[high_key], ListConfig)
    for i, (lo, hi) in enumerate(zip(low, high, strict=True)):
        at = "" if scalar else f"[{i}]"
        if not lo <= hi:
            raise ConfigError(f"{pre}{low_key}{at}={lo} is above {pre}{high_key}{at}={hi}")


def _check_program(cfg: DictConfig) -> None:
    margin = cfg.program.get("stability_margin")
    _require(
        margin is None or 0 <= margin < 1,
        "program.stability_margin",
        f"must be in [0, 1) or null, got {margin}",
    )
    _require(
        cfg.program.sense in ("max", "min"),
        "program.sense",
        f"must be 'max' or 'min', got {cfg.program.sense!r}",
    )
    for key, design, n in (
        ("program.starts", cfg.program.starts, cfg.program.n_sobol),
        ("program.verify.design", cfg.program.verify.design, cfg.program.verify.n_sobol),
    ):
        _require(design in DESIGNS, key, f"must be one of {', '.join(DESIGNS)}, got {design!r}")
        n_key = key.rsplit(".", 1)[0] + ".n_sobol"
        _require(is_power_of_two(n), n_key, f"must be a power of two (a Sobol design), got {n}")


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
