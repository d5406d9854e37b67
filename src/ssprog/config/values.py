"""Every number of a composed config checked at once: finite, and within the bounds of its key
(one table of bounds for every config group)."""

from __future__ import annotations

import math
import re
from collections.abc import Iterator
from typing import Any

from omegaconf import DictConfig, ListConfig

from ssprog.config.errors import ConfigError

#: float keys that may be infinite (inf: no limit, as null); NaN is refused everywhere
ACCEPTS_INF: frozenset[str] = frozenset({"search.timeout_s"})

#: lower bounds of numeric keys: (bound, strict: refused at the bound too). Keys are patterns:
#: list items as ``[]``, a system's parameters as ``system.params.*``; null values pass
LOWER: dict[str, tuple[float, bool]] = {
    "seed": (0, False),
    "torch_threads": (1, False),
    "system.dt": (0, True),
    "system.max_step": (0, True),
    "system.params.*": (0, False),  # rate constants, binding constants, decay rates
    "dataset.batch_size": (1, False),
    "dataset.n_val": (0, False),
    "dataset.noise": (0, False),  # 0: noise-free
    "dataset.generator.n_trajectories": (1, False),
    "dataset.generator.n_steps": (2, False),
    "dataset.generator.substeps": (1, False),
    "dataset.generator.n_unforced": (0, False),
    "dataset.generator.tau_low": (0, True),
    "dataset.generator.tau_high": (0, True),
    "dataset.generator.dt_rtol": (0, True),
    "model.width": (1, False),
    "model.depth": (0, False),  # 0: a linear lift
    "model.n_lift_x": (0, False),
    "model.n_lift_u": (0, False),
    "model.n_lift_xu": (1, False),
    "model.horizon": (1, False),
    "model.mixed_inputs": (1, False),
    "model.rank": (1, False),
    "model.multistep_weight": (0, False),
    "model.lambda1": (0, False),
    "model.lambda2": (0, False),
    "model.stability_weight": (0, False),
    "model.stability_radius": (0, True),
    "model.rest_tol": (0, True),
    "model.alpha": (0, False),
    "model.alpha_mixed": (0, False),
    "optimizer.lr": (0, True),
    "optimizer.weight_decay": (0, False),
    "scheduler.T_max": (1, False),
    "scheduler.eta_min": (0, False),
    "scheduler.factor": (0, True),
    "scheduler.patience": (0, False),
    "trainer.max_epochs": (1, False),
    "trainer.check_val_every_n_epoch": (1, False),
    "trainer.log_every_n_steps": (1, False),
    "trainer.early_stopping_patience": (0, False),  # 0: off, as null
    "trainer.diverge_patience": (1, False),
    "trainer.gradient_clip_val": (0, False),
    "program.n_grid": (1, False),
    "program.n_sobol": (1, False),
    "program.n_best": (1, False),
    "program.max_spectral_radius": (0, True),
    "program.newton_tol": (0, True),
    "program.newton_maxiter": (1, False),
    "program.kappa": (0, False),
    "program.trust_width": (0, True),
    "program.sweep_input.n": (2, False),
    "program.verify.tol": (0, True),
    "program.verify.max_time": (0, True),
    "program.verify.true_grid": (2, False),
    "program.verify.n_refine": (0, False),
    "program.verify.n_sobol": (1, False),
    "program.verify.seed": (0, False),
    "program.verify.n_random": (0, False),
    "program.verify.n_initial_states": (0, False),
    "loop.initial_trajectories": (1, False),
    "loop.max_rounds": (1, False),
    "loop.tol": (0, True),
    "loop.explore": (0, False),
    "loop.n_candidates": (1, False),
    "loop.n_val": (0, False),
    "loop.n_test": (1, False),
    "search.n_trials": (1, False),
    "search.timeout_s": (0, True),
    **{
        f"model.{group}[].{key}": bound
        for group in ("x_observables", "u_observables")
        for key, bound in (
            ("degree", (1, False)),
            ("n_centres", (1, False)),
            ("width", (0, True)),
            ("seed", (0, False)),
            ("K[]", (0, True)),
            ("hill", (0, True)),
        )
    },
}

#: upper bounds, as `LOWER` (numpy's and scikit-learn's seeds are 32-bit)
UPPER: dict[str, tuple[float, bool]] = {
    "seed": (2**32 - 1, False),
    "program.verify.seed": (2**32 - 1, False),
    "model.x_observables[].seed": (2**32 - 1, False),
    "model.u_observables[].seed": (2**32 - 1, False),
    "scheduler.factor": (1, True),
}


def _leaves(
    node: DictConfig | ListConfig, prefix: str = "", via: bool = False
) -> Iterator[tuple[str, Any, bool]]:
    """(dotted key, value, whether it is interpolated) of every set leaf under ``node``;
    ``???``, ``_target_``-like keys and interpolations that do not resolve are left out
    (their use reports them)."""
    listed = isinstance(node, ListConfig)
    for k in range(len(node)) if listed else list(node.keys()):
        if isinstance(k, str) and k.startswith("_"):
            continue
        key = f"{prefix}[{k}]" if listed else f"{prefix}.{k}" if prefix else str(k)
        child = node._get_node(k)
        if child is None or child._is_missing():
            continue
        if isinstance(child, DictConfig | ListConfig) and not child._is_interpolation():
            if not child._is_none():
                yield from _leaves(child, key, via)
            continue
        try:
            value = node[k]
        except Exception:  # an interpolation that does not resolve
            continue
        if isinstance(value, DictConfig | ListConfig):
            yield from _leaves(value, key, True)
        else:
            yield key, value, via or child._is_interpolation()


def _pattern(key: str) -> str:
    """A key as `LOWER` names it: list indices as ``[]``, system parameters as ``*``."""
    key = re.sub(r"\[\d+\]", "[]", key)
    return re.sub(r"^system\.params\.[^.]+$", "system.params.*", key)


def _bound(key: str, value: float, bound: tuple[float, bool] | None, below: bool) -> None:
    if bound is None:
        return
    limit, strict = bound
    bad = value < limit if below else value > limit
    if bad or (strict and value == limit):
        op = (">" if strict else ">=") if below else ("<" if strict else "<=")
        raise ConfigError(f"{key}: must be {op} {limit}, got {value}")


def check_values(cfg: DictConfig) -> None:
    """Refuse a non-finite float anywhere in ``cfg`` (inf only where `ACCEPTS_INF` allows)
    and a number outside the bounds of `LOWER` / `UPPER`; raise `ConfigError` naming the
    dotted key (a key set by interpolation is looked at last: its source is named first)."""
    for key, value, _ in sorted(_leaves(cfg), key=lambda leaf: leaf[2]):
        if isinstance(value, bool) or not isinstance(value, int | float):
            continue
        pattern = _pattern(key)
        if not math.isfinite(value) and not (math.isinf(value) and pattern in ACCEPTS_INF):
            raise ConfigError(f"{key}: must be a finite number, got {value}")
        _bound(key, value, LOWER.get(pattern), below=True)
        _bound(key, value, UPPER.get(pattern), below=False)
