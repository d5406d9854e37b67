"""Compose and validate every job of a command line before anything runs, so that bad input
fails at once with one line naming the key (Hydra's own composition errors span many lines,
and in a sweep they would surface only when the bad job is reached)."""

from __future__ import annotations

import copy
import itertools
from collections.abc import Iterator, Sequence
from pathlib import Path

from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.errors import MissingConfigException
from omegaconf import DictConfig, OmegaConf

MULTIRUN_FLAGS = ("-m", "--multirun")
MAX_CHECKED_JOBS = 256


def one_line(err: BaseException) -> str:
    """A single-line description of a configuration error, naming the key when known."""
    seen: BaseException | None = err
    while seen is not None:
        if isinstance(seen, MissingConfigException) and seen.missing_cfg_file:
            group, _, name = seen.missing_cfg_file.rpartition("/")
            options = [o for o in seen.options or () if not o.endswith("_schema")]
            known = f" (available: {', '.join(options)})" if options else ""
            return f"{group or 'config'}: unknown option {name!r}{known}"
        full_key = getattr(seen, "full_key", None)
        if full_key:
            return f"{full_key}: {str(seen).splitlines()[0]}"
        seen = seen.__cause__ or seen.__context__
    return " ".join(str(err).split())


def job_overrides(
    overrides: Sequence[str], multirun: bool, max_jobs: int = MAX_CHECKED_JOBS
) -> list[list[str]]:
    """The override lists of the jobs a command line launches: choice and range sweeps are
    expanded (at most ``max_jobs`` combinations); sweeps that cannot be enumerated here
    (intervals, globs) are left to their defaults."""
    if not multirun:
        return [list(overrides)]
    fixed: list[str] = []
    sweeps: list[list[str]] = []
    for ov in OverridesParser.create().parse_overrides(list(overrides)):
        if not ov.is_sweep_override():
            fixed.append(ov.input_line or "")
            continue
        try:
            values = list(ov.sweep_string_iterator())
        except Exception:  # interval / glob sweeps: not enumerable without the sweeper
            continue
        sweeps.append([f"{ov.get_key_element()}={v}" for v in values])
    combos = itertools.islice(itertools.product(*sweeps), max_jobs)
    return [fixed + list(c) for c in combos]


def split_values(job: Sequence[str], conf_dir: Path) -> tuple[tuple[str, ...], list[tuple]]:
    """A job's overrides as (those that shape the config tree: config-group choices, ``+`` /
    ``~`` / ``++``, packages, ``hydra.*``) and the plain ``key=value`` assignments after them."""
    shaping: list[str] = []
    values: list[tuple] = []
    for ov in OverridesParser.create().parse_overrides(list(job)):
        key = ov.key_or_group
        group = key.startswith("hydra") or (conf_dir / key.replace(".", "/")).is_dir()
        plain = not (
            ov.is_add() or ov.is_delete() or ov.is_force_add() or group or ov.package is not None
        )
        if plain:
            values.append((key, ov.value()))
        else:
            shaping.append(ov.input_line or "")
    return tuple(shaping), values


def compose_jobs(
    jobs: Sequence[Sequence[str]], conf_dir: Path, config_name: str = "config"
) -> Iterator[DictConfig]:
    """The composed config of each job (inside an initialised Hydra). Sweeps share work: the
    tree is composed once per distinct set of shaping overrides and the plain ``key=value``
    sweeps are assigned on a copy (struct and schema types checked as Hydra does); a job whose
    assignment fails is composed by Hydra itself, for its error message. A single job is
    always composed by Hydra."""
    trees: dict[tuple[str, ...], DictConfig] = {}
    for job in jobs:
        if len(jobs) == 1:
            yield compose(config_name=config_name, overrides=list(job))
            continue
        shaping, values = split_values(job, conf_dir)
        if shaping not in trees:
            trees[shaping] = compose(config_name=config_name, overrides=list(shaping))
        cfg = copy.deepcopy(trees[shaping])
        try:
            for key, value in values:
                OmegaConf.update(cfg, key, value, merge=False)
        except Exception:
            cfg = compose(config_name=config_name, overrides=list(job))
        yield cfg


def first_error(argv: Sequence[str], conf_dir: Path, config_name: str = "config") -> str | None:
    """The first problem of the jobs ``argv`` would launch, as one line; None if all compose
    and validate. Command lines with Hydra flags other than ``-m`` are left to Hydra."""
    args = [a for a in argv if a not in MULTIRUN_FLAGS]
    if any(a.startswith("-") for a in args):
        return None
    multirun = len(args) < len(argv)
    try:
        jobs = job_overrides(args, multirun)
    except Exception as err:  # override syntax
        return one_line(err)
    where = [f"job {i} ({' '.join(job)}): " if len(jobs) > 1 else "" for i, job in enumerate(jobs)]
    cfgs = []
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(conf_dir), version_base="1.3"):
        composed = compose_jobs(jobs, conf_dir, config_name)
        for prefix in where:
            try:
                cfgs.append(next(composed))
            except Exception as err:
                return f"{prefix}{one_line(err)}"
    from ssprog.config.validate import ConfigError, validate  # imports torch: only now

    for prefix, cfg in zip(where, cfgs, strict=True):
        try:
            validate(cfg)
        except ConfigError as err:
            return f"{prefix}{one_line(err)}"
    return None
