"""The ``loop`` config group, checked with errors that name the key."""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
from dataclasses import dataclass
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from ssprog.config.validate import ConfigError, check_schema
from ssprog.stages.design import STRATEGIES


def _require(ok: bool, key: str, msg: str) -> None:
    if not ok:
        raise ConfigError(f"loop.{key}: {msg}")


@dataclass(frozen=True)
class LoopSettings:
    """The checked ``loop`` group (`ssprog.config.schema.LoopConfig`)."""

    initial_trajectories: int
    max_rounds: int
    tol: float
    explore: int
    explore_radius: float
    strategy: str
    n_candidates: int
    experiment_segments: int
    next: str | None
    n_val: int
    n_test: int
    resume: str | None

    @property
    def measured(self) -> bool:
        """One round per call, the next design written to ``next`` (measured data)."""
        return self.next is not None


def loop_settings(cfg: DictConfig) -> LoopSettings:
    """The checked loop settings of a composed config; `ConfigError` naming the key."""
    if cfg.get("loop") is None:
        raise ConfigError("loop: no loop settings (choose loop=default)")
    check_schema(cfg.loop, "loop.")
    values = OmegaConf.to_container(cfg.loop, resolve=True)
    known = [f.name for f in dataclasses.fields(LoopSettings)]
    for key in values:
        close = difflib.get_close_matches(str(key), known, n=1)
        hint = f"; did you mean loop.{close[0]}?" if close else ""
        _require(key in known, str(key), f"unknown key (not in LoopConfig){hint}")
    s = LoopSettings(**values)
    _require(
        s.initial_trajectories >= 1,
        "initial_trajectories",
        f"must be >= 1, got {s.initial_trajectories}",
    )
    _require(s.max_rounds >= 1, "max_rounds", f"must be >= 1, got {s.max_rounds}")
    _require(s.tol > 0, "tol", f"must be > 0, got {s.tol}")
    _require(s.explore >= 0, "explore", f"must be >= 0, got {s.explore}")
    _require(
        0 < s.explore_radius <= 1,
        "explore_radius",
        f"must be in (0, 1] (a fraction of each input's range), got {s.explore_radius}",
    )
    _require(
        s.strategy in STRATEGIES,
        "strategy",
        f"must be one of {list(STRATEGIES)}, got {s.strategy!r}",
    )
    _require(
        s.n_candidates >= max(s.explore, 1),
        "n_candidates",
        f"must be >= max(explore, 1), got {s.n_candidates}",
    )
    _require(
        s.experiment_segments >= 1,
        "experiment_segments",
        f"must be >= 1, got {s.experiment_segments}",
    )
    _require(s.n_val >= 0, "n_val", f"must be >= 0, got {s.n_val}")
    _require(s.n_test >= 1, "n_test", f"must be >= 1, got {s.n_test}")
    if s.next is not None:
        _require(s.next.endswith(".csv"), "next", f"must be a .csv path, got {s.next!r}")
        folder = Path(s.next).expanduser().resolve().parent
        _require(folder.is_dir(), "next", f"folder {folder} does not exist")
    measured = "path" in cfg.dataset.generator
    _require(
        not measured or s.next is not None,
        "next",
        "measured data (dataset=csv) need loop.next: the file the next design is written to",
    )
    _require(
        not measured or s.experiment_segments == 1,
        "experiment_segments",
        f"applies to simulated experiments; with measured data (dataset=csv) your measurements "
        f"are the experiments, got {s.experiment_segments}",
    )
    if cfg.dataset.get("noise", 0):  # the rounds' data (stages.design) are noise-free
        raise ConfigError(
            f"dataset.noise: {cfg.dataset.noise}: ssprog-loop does not add measurement noise "
            "to its rounds' data yet; set dataset.noise=0"
        )
    k = cfg.model.get("ensemble", 1)
    if k < 2:
        raise ConfigError(
            f"model.ensemble: the loop needs an ensemble (>= 2 members: their spread picks the "
            f"experiments and their interval width stops the loop), got {k}"
        )
    return s


#: keys that do not change what a loop's rounds compute: a loop continued with more rounds, a
#: looser stop rule, other threads or another progress bar is the same loop
NOT_IN_KEY = {"loop": ("resume", "max_rounds", "tol"), "trainer": ("enable_progress_bar",)}


#: options added after loops were run, left out of the key at their defaults
LATER_KEYS = {("loop", "experiment_segments"): 1, ("program", "refused_members"): "fail"}


def loop_key(cfg: DictConfig) -> str:
    """What identifies a loop: a hash of its config without `NOT_IN_KEY` and ``torch_threads``
    (a rerun of the same command, or one with more rounds, finds the same parent run)."""
    c = OmegaConf.to_container(cfg, resolve=False)
    for group, keys in NOT_IN_KEY.items():
        c[group] = {k: v for k, v in c[group].items() if k not in keys}
    for (group, key), default in LATER_KEYS.items():  # at their defaults: the keys of before
        if c.get(group, {}).get(key, default) == default:
            c.get(group, {}).pop(key, None)
    for key in ("torch_threads", "hydra", "report"):  # report: how a sweep ranks its children
        c.pop(key, None)
    return hashlib.sha1(OmegaConf.to_yaml(OmegaConf.create(c)).encode()).hexdigest()[:12]
