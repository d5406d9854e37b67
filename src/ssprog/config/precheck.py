"""Compose and validate every job of a command line before anything runs, so that bad input
fails at once with one line naming the key (Hydra's own composition errors span many lines,
and in a sweep they would surface only when the bad job is reached)."""

from __future__ import annotations

import contextlib
import copy
import itertools
import os
from collections.abc import Iterator, Sequence
from pathlib import Path

from hydra import compose, version
from hydra._internal.hydra import Hydra
from hydra._internal.utils import create_config_search_path
from hydra.core.config_search_path import SearchPathQuery
from hydra.core.global_hydra import GlobalHydra
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.errors import MissingConfigException
from hydra.initialize import get_gh_backup, restore_gh_from_backup
from omegaconf import DictConfig, OmegaConf

MULTIRUN_FLAGS = ("-m", "--multirun")
CONFIG_DIR_FLAGS = ("--config-dir", "-cd")
MAX_CHECKED_JOBS = 256

ConfDirs = Path | Sequence[Path]  # the package's tree, then any folders added with --config-dir


def _dirs(conf_dir: ConfDirs) -> list[Path]:
    return [Path(conf_dir)] if isinstance(conf_dir, str | os.PathLike) else list(conf_dir)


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


def split_values(job: Sequence[str], conf_dir: ConfDirs) -> tuple[tuple[str, ...], list[tuple]]:
    """A job's overrides as (those that shape the config tree: config-group choices, ``+`` /
    ``~`` / ``++``, packages, ``hydra.*``) and the plain ``key=value`` assignments after them.
    ``conf_dir`` is the config folder, or the folders searched (a group in any of them)."""
    dirs = _dirs(conf_dir)
    shaping: list[str] = []
    values: list[tuple] = []
    for ov in OverridesParser.create().parse_overrides(list(job)):
        key = ov.key_or_group
        group = key.startswith("hydra") or any((d / key.replace(".", "/")).is_dir() for d in dirs)
        plain = not (
            ov.is_add() or ov.is_delete() or ov.is_force_add() or group or ov.package is not None
        )
        if plain:
            values.append((key, ov.value()))
        else:
            shaping.append(ov.input_line or "")
    return tuple(shaping), values


def compose_jobs(
    jobs: Sequence[Sequence[str]], conf_dir: ConfDirs, config_name: str = "config"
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


def config_dir_option(argv: Sequence[str]) -> tuple[list[str], str | None]:
    """``argv`` without Hydra's ``--config-dir DIR`` / ``-cd DIR`` (also ``--config-dir=DIR``),
    and that DIR (the last one given, as Hydra takes it; None if absent). A flag without a
    value is left in ``argv``, for Hydra to report."""
    rest: list[str] = []
    found: str | None = None
    i = 0
    while i < len(argv):
        arg = argv[i]
        flag, eq, value = arg.partition("=")
        if flag in CONFIG_DIR_FLAGS and (eq or i + 1 < len(argv)):
            found = value if eq else argv[i + 1]
            i += 1 if eq else 2
            continue
        rest.append(arg)
        i += 1
    return rest, found


@contextlib.contextmanager
def initialize_search_path(conf_dir: Path, extra_dir: str | None = None) -> Iterator[None]:
    """Hydra initialised with the search path the apps get: ``conf_dir`` as the primary config
    folder and ``extra_dir`` added behind it as ``--config-dir`` adds it (so the package's own
    files win, and new files or groups in ``extra_dir`` are found). Like
    ``initialize_config_dir``: Hydra must not be initialised yet, and the previous state is
    restored on exit."""
    backup = get_gh_backup()
    version.setbase("1.3")  # as the apps' hydra.main(version_base="1.3")
    try:
        search_path = create_config_search_path(str(conf_dir))
        if extra_dir is not None:
            search_path.prepend(  # exactly what hydra.main does with --config-dir
                provider="command-line",
                path=f"file://{os.path.abspath(extra_dir)}",
                anchor=SearchPathQuery(provider="schema"),
            )
        Hydra.create_main_hydra2(task_name="app", config_search_path=search_path)
        yield
    finally:
        restore_gh_from_backup(backup)


def first_error(argv: Sequence[str], conf_dir: Path, config_name: str = "config") -> str | None:
    """The first problem of the jobs ``argv`` would launch, as one line; None if all compose
    and validate. ``--config-dir DIR`` / ``-cd DIR`` adds DIR to the search path as Hydra does;
    command lines with other Hydra flags than these and ``-m`` are left to Hydra."""
    argv, extra_dir = config_dir_option(argv)
    if extra_dir is not None and not os.path.isdir(extra_dir):
        return f"--config-dir: {os.path.abspath(extra_dir)!r} is not a directory"
    args = [a for a in argv if a not in MULTIRUN_FLAGS]
    if any(a.startswith("-") for a in args):
        return None
    multirun = len(args) < len(argv)
    try:
        jobs = job_overrides(args, multirun)
    except Exception as err:  # override syntax
        return one_line(err)
    where = [f"job {i} ({' '.join(job)}): " if len(jobs) > 1 else "" for i, job in enumerate(jobs)]
    dirs = [Path(conf_dir)] + ([Path(os.path.abspath(extra_dir))] if extra_dir else [])
    cfgs = []
    GlobalHydra.instance().clear()
    with initialize_search_path(Path(conf_dir), extra_dir):
        composed = compose_jobs(jobs, dirs, config_name)
        for prefix in where:
            try:
                cfgs.append(next(composed))
            except Exception as err:
                return f"{prefix}{one_line(err)}"
    from ssprog.config.validate import ConfigError, precheck  # imports torch: only now

    for prefix, cfg in zip(where, cfgs, strict=True):
        try:
            precheck(cfg)  # kept for the job: validated once
        except ConfigError as err:
            return f"{prefix}{one_line(err)}"
    return None
