"""One source of defaults: the callables a config instantiates (``_target_``) take the config's
defaults, so a job and a direct call of the same constructor mean the same thing.

For every schema dataclass with a ``_target_`` (or whose ``_target_`` a YAML sets) and every
base YAML of a config group, each keyword default of the target's signature must equal
(a) the schema field's default and (b) the value the composed group gives, and every key of a
targeted node must be a parameter of its target. ``???`` (MISSING) and interpolations
(``${.n_inputs}``) are skipped. Deliberate differences are listed below with their reasons;
an entry that is no longer needed fails too, so the lists stay short and true. Presets
(a YAML extending another YAML of its group, e.g. ``model/deepdmd_tiny``) and the experiment
presets (``experiment/*``, global overrides) override on purpose and are not compared.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import pytest
import yaml
from conftest import CONF_DIR, compose_config
from hydra.utils import get_object
from omegaconf import DictConfig, ListConfig, OmegaConf

from ssprog.config import schema
from ssprog.config.validate import ENSEMBLE_KEYS
from ssprog.models.dictionaries import RBF, Hill, Polynomial
from ssprog.systems.base import System

HYDRA_KEYS = {"_target_", "_partial_", "_convert_", "_recursive_", "_args_"}
TARGET_GROUPS = ("system", "dataset", "model", "optimizer", "scheduler", "search")

# (where the signature is defined, parameter) -> why the config deliberately differs
DELIBERATE: dict[tuple[str, str], str] = {
    **{
        ("ssprog.systems.base.System", name): (
            "System.__init__ is shared by every system class: its box, step, x0 and RK4 limit "
            "are generic placeholders; each system YAML gives that system's own values (the "
            "schema leaves input_low, input_high and dt MISSING, so a config must set them)"
        )
        for name in ("input_low", "input_high", "dt", "x0", "max_step")
    },
    ("ssprog.systems.base.System", "steady_state"): (
        "a system built in code keeps the plain simulation (the schema's default too); the "
        "IFFL and promoter YAMLs choose root solving, which finds the same true optimum ~10x "
        "sooner (benchmarks/README.md)"
    ),
    ("ssprog.systems.base.System", "integrator"): (
        "a system built in code simulates with RK4; the promoter YAML chooses bdf (stiff: "
        "its data ~100x sooner at 6.7e-8 from RK4, benchmarks/README.md)"
    ),
    ("torch.optim.adam.Adam", "lr"): (
        "torch's default (1e-3) is torch's; the project's step, tuned on the IFFL, is 1e-2"
    ),
    ("torch.optim.adamw.AdamW", "lr"): (
        "torch's default (1e-3) is torch's; optimizer/adamw.yaml uses 3e-3 (the schema "
        "inherits Adam's 1e-2)"
    ),
    ("torch.optim.adamw.AdamW", "weight_decay"): (
        "torch's default (1e-2) is torch's; the project's AdamW decays by 1e-4"
    ),
    ("torch.optim.lr_scheduler.ReduceLROnPlateau", "factor"): (
        "torch's default (0.1) is torch's; the project halves the step on a plateau"
    ),
    ("optuna.samplers._tpe.sampler.TPESampler", "seed"): (
        "optuna's default (None) is unseeded; a study is seeded so that a rerun proposes the "
        "same trials"
    ),
    ("optuna.pruners._median.MedianPruner", "n_startup_trials"): (
        "optuna's default (5); the project's searches are short (4, search/tiny.yaml: 2)"
    ),
    ("optuna.pruners._median.MedianPruner", "n_warmup_steps"): (
        "optuna's default (0); the schema waits 2 epochs before pruning a deepDMD trial"
    ),
}

# group/name -> why this YAML (which extends another YAML of its group) overrides on purpose
PRESETS: dict[str, str] = {
    "dataset/step_inputs_tiny": "the smoke job's small data (experiment=tiny)",
    "model/deepdmd_tiny": "the smoke job's small net (experiment=tiny)",
    "model/deepdmd_sep_ux": "the bilinear form of deepDMD, a model choice",
    "model/edmdc_bilinear": "a dictionary / mixed-form variant of EDMDc",
    "model/edmdc_bilinear_hill": "a dictionary chosen by cross-validation (selection.py)",
    "model/edmdc_bilinear_univariate": "a dictionary chosen by cross-validation (selection.py)",
    "model/edmdc_hermite": "a dictionary variant of EDMDc (Hermite polynomials)",
    "model/edmdc_rbf": "a dictionary variant of EDMDc (RBFs)",
    "model/edmdc_univariate": "a dictionary chosen by cross-validation (selection.py)",
}

# group schema without a _target_ -> (its keys that no constructor takes, why)
CONFIG_ONLY: dict[type, tuple[set[str], str]] = {
    schema.DatasetConfig: (
        {"n_val", "n_test", "batch_size", "noise", "noise_kind"},
        "the trajectory-wise split, the batch size and the measurement noise, read by the "
        "pipeline beside `generator`",
    ),
    schema.SearchConfig: (
        {
            "study_name",
            "storage",
            "n_trials",
            "timeout_s",
            "metric",
            "direction",
            "prune_on",
            "overrides",
            "space",
        },
        "ssprog-search's study settings, read by ssprog.sweeps.search; only `sampler` and "
        "`pruner` are instantiated",
    ),
}

# YAML files outside TARGET_GROUPS that contain a _target_ -> why they are not compared
NOT_COMPARED: dict[str, str] = {
    "config.yaml": "hydra.callbacks.sweep_tracking sets no keys: SweepTracking runs on its own "
    "signature's defaults, so there is nothing to drift",
    "hydra/launcher/parallel.yaml": "Hydra's joblib launcher plugin: its keys follow the "
    "plugin's own config, not a constructor of ours",
}

# ObservableConfig: one schema for several feature maps (dispatched on `kind`)
FEATURE_MAPS = (Polynomial, RBF, Hill)
OBSERVABLE_CONFIG_ONLY = {"kind": "selects the feature map (ssprog.models.dictionaries)"}


def owner(target: Any) -> str:
    """Where ``target``'s signature is defined (a class's ``__init__`` may be inherited)."""
    fn = target.__init__ if isinstance(target, type) else target
    return f"{fn.__module__}.{fn.__qualname__.removesuffix('.__init__')}"


def targeted_nodes(node: Any, path: str) -> Iterator[tuple[str, DictConfig]]:
    """Every node with a ``_target_`` key (set or MISSING) at or below ``node``."""
    if not isinstance(node, DictConfig | ListConfig) or node._is_missing() or node._is_none():
        return
    # `key in node` is False where the value is MISSING (SystemConfig._target_): ask the keys
    if isinstance(node, DictConfig) and "_target_" in node.keys():  # noqa: SIM118
        yield path, node
    keys = node.keys() if isinstance(node, DictConfig) else range(len(node))
    for key in keys:
        yield from targeted_nodes(node._get_node(key), f"{path}.{key}")


def observable(spec: Mapping) -> dict:
    """One feature-map spec with the schema's defaults filled in (as composition does)."""
    merged = OmegaConf.merge(OmegaConf.structured(schema.ObservableConfig), dict(spec))
    return OmegaConf.to_container(merged)


def normalise(target: Any, name: str, value: Any) -> Any:
    """The value the constructor effectively uses, in plain lists and dicts."""
    if name in ("x_observables", "u_observables"):
        value = [observable(spec) for spec in value]
    if name == "params" and isinstance(target, type) and issubclass(target, System):
        value = {**target.default_params, **(value or {})}  # as System.__init__ merges them
    if isinstance(value, Mapping):
        return {k: normalise(None, "", v) for k, v in value.items()}
    if isinstance(value, Sequence) and not isinstance(value, str):
        return [normalise(None, "", v) for v in value]
    return value


def same(a: Any, b: Any) -> bool:
    """Equal values; a bool equals only a bool (``True == 1`` is not agreement)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, bool) or isinstance(b, bool):
        return type(a) is type(b) and a == b
    return a == b


Finding = tuple[tuple[str, str], str]  # ((signature owner, parameter), message)


def disagreements(target_path: str, node: DictConfig, where: str) -> list[Finding]:
    """Keys of ``node`` that ``target_path`` does not take, and defaults that differ."""
    target = get_object(target_path)
    params = inspect.signature(target).parameters
    takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
    plain = OmegaConf.to_container(node, resolve=False)
    out: list[Finding] = []
    job_keys = ENSEMBLE_KEYS if target.__module__.startswith("ssprog.models") else ()
    for key in node:
        if key in HYDRA_KEYS or key in job_keys:  # read by the job, not the estimator
            continue
        param = params.get(key)
        if param is None:
            if not takes_any:
                out.append(((owner(target), key), f"{where}.{key}: {owner(target)} has no {key}"))
            continue
        if param.default is inspect.Parameter.empty:
            continue
        if OmegaConf.is_missing(node, key) or OmegaConf.is_interpolation(node, key):
            continue
        config = normalise(target, key, plain[key])
        code = normalise(target, key, param.default)
        if not same(config, code):
            out.append(
                (
                    (owner(target), key),
                    f"{where}.{key} = {config!r}, but {owner(target)}({key}={code!r})",
                )
            )
    return out


def yaml_cases() -> list[tuple[str, str]]:
    return [
        (group, p.stem)
        for group in TARGET_GROUPS
        for p in sorted((CONF_DIR / group).glob("*.yaml"))
        if f"{group}/{p.stem}" not in PRESETS
    ]


@functools.cache
def yaml_targets(group: str, name: str) -> tuple[tuple[str, DictConfig], ...]:
    cfg = compose_config([f"{group}={name}"])
    return tuple(targeted_nodes(cfg._get_node(group), group))


@functools.cache
def yaml_findings(group: str, name: str) -> tuple[Finding, ...]:
    where = f"{group}/{name}.yaml: "
    return tuple(
        finding
        for path, node in yaml_targets(group, name)
        for finding in disagreements(node._target_, node, where + path)
    )


@functools.cache
def targets_by_schema() -> dict[type, set[str]]:
    """The targets the compared YAMLs give each schema dataclass (for a MISSING _target_)."""
    out: dict[type, set[str]] = {}
    for case in yaml_cases():
        for _, node in yaml_targets(*case):
            out.setdefault(OmegaConf.get_type(node), set()).add(node._target_)
    return out


SCHEMAS = [
    cls
    for _, cls in inspect.getmembers(schema, inspect.isclass)
    if dataclasses.is_dataclass(cls) and cls.__module__ == schema.__name__
]


def schema_targets(cls: type) -> list[tuple[str, DictConfig]]:
    return list(targeted_nodes(OmegaConf.structured(cls), cls.__name__))


TARGETED_SCHEMAS = [cls for cls in SCHEMAS if schema_targets(cls)]
WRAPPERS = [
    cls
    for cls in TARGETED_SCHEMAS
    if "_target_" not in {f.name for f in dataclasses.fields(cls)} and cls is not schema.Config
]


@functools.cache
def schema_findings(cls: type) -> tuple[Finding, ...]:
    out: list[Finding] = []
    for path, node in schema_targets(cls):
        if OmegaConf.is_missing(node, "_target_"):
            targets = sorted(targets_by_schema().get(OmegaConf.get_type(node), ()))
            if not targets:
                out.append((("", ""), f"{path}: _target_ is MISSING and no YAML sets it"))
        else:
            targets = [node._target_]
        for target in targets:
            out += disagreements(target, node, path)
    return tuple(out)


def _check(findings: Sequence[Finding]) -> None:
    problems = [message for key, message in findings if key not in DELIBERATE]
    assert not problems, "defaults disagree:\n" + "\n".join(problems)


@pytest.mark.parametrize("cls", TARGETED_SCHEMAS, ids=lambda c: c.__name__)
def test_schema_defaults_are_the_constructor_defaults(cls):
    _check(schema_findings(cls))


@pytest.mark.parametrize(("group", "name"), yaml_cases(), ids=lambda v: str(v))
def test_base_yaml_values_are_the_constructor_defaults(group, name):
    _check(yaml_findings(group, name))


@pytest.mark.parametrize("cls", WRAPPERS, ids=lambda c: c.__name__)
def test_keys_beside_the_targeted_ones_are_listed_as_config_only(cls):
    targeted = {path.split(".")[1] for path, _ in schema_targets(cls)}
    rest = {f.name for f in dataclasses.fields(cls)} - targeted
    listed = [keys for base, (keys, _) in CONFIG_ONLY.items() if issubclass(cls, base)]
    assert listed, f"{cls.__name__}: list its config-only keys {sorted(rest)} in CONFIG_ONLY"
    assert rest == listed[0], f"{cls.__name__}: config-only keys {sorted(rest)}"


def test_observable_defaults_are_the_feature_maps_defaults():
    spec = OmegaConf.structured(schema.ObservableConfig)
    problems = []
    for key in spec:
        if key in OBSERVABLE_CONFIG_ONLY:
            continue
        maps = [m for m in FEATURE_MAPS if key in inspect.signature(m).parameters]
        if not maps:
            problems.append(f"ObservableConfig.{key}: no feature map takes it")
        for m in maps:
            code = normalise(None, key, inspect.signature(m).parameters[key].default)
            config = normalise(None, key, OmegaConf.to_container(spec)[key])
            if not same(config, code):
                problems.append(f"ObservableConfig.{key} = {config!r}, but {owner(m)}({code!r})")
    assert not problems, "\n".join(problems)


def test_the_comparison_sees_every_instantiated_callable():
    """A guard on the walk itself: these targets are compared on both sides."""
    schema_set = {
        node._target_
        for cls in TARGETED_SCHEMAS
        for _, node in schema_targets(cls)
        if not OmegaConf.is_missing(node, "_target_")
    }
    yaml_set = {node._target_ for case in yaml_cases() for _, node in yaml_targets(*case)}
    expected = {
        "ssprog.models.deepdmd.DeepKoopman",
        "ssprog.models.dmdc.DMDc",
        "ssprog.models.edmdc.EDMDc",
        "ssprog.data.generators.step_inputs",
        "ssprog.data.generators.ramp_inputs",
        "ssprog.data.measured.read_trajectories_csv",
        "torch.optim.Adam",
        "torch.optim.AdamW",
        "torch.optim.lr_scheduler.CosineAnnealingLR",
        "torch.optim.lr_scheduler.ReduceLROnPlateau",
    }
    assert expected <= schema_set and expected <= yaml_set
    assert {
        "ssprog.systems.iffl.IFFL",
        "ssprog.systems.combinatorial_promoter.CombinatorialPromoter",
    } <= targets_by_schema()[schema.SystemConfig]


def test_every_deliberate_difference_is_still_needed():
    found = {key for cls in TARGETED_SCHEMAS for key, _ in schema_findings(cls)}
    found |= {key for case in yaml_cases() for key, _ in yaml_findings(*case)}
    stale = sorted(set(DELIBERATE) - found)
    assert not stale, f"DELIBERATE entries that no longer differ (remove them): {stale}"


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_presets_extend_another_yaml(preset):
    """Only a preset can be left out: a base YAML (one that extends a schema) is compared."""
    path = CONF_DIR / f"{preset}.yaml"
    defaults = yaml.safe_load(path.read_text())["defaults"]
    parents = [d for d in defaults if isinstance(d, str) and d != "_self_"]
    assert parents and all((path.parent / f"{p}.yaml").is_file() for p in parents), parents


def test_yaml_with_a_target_outside_the_compared_groups_is_listed():
    unlisted = []
    for path in sorted(CONF_DIR.rglob("*.yaml")):
        rel = path.relative_to(CONF_DIR).as_posix()
        if rel.split("/")[0] in TARGET_GROUPS or "_target_" not in path.read_text():
            continue
        if rel not in NOT_COMPARED:
            unlisted.append(rel)
    assert not unlisted, f"compare these or list them in NOT_COMPARED: {unlisted}"
    assert all((CONF_DIR / rel).is_file() for rel in NOT_COMPARED)
