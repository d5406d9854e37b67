"""True optima shared by the jobs of one process (a Hydra sweep, a reused joblib worker, an
experiment script): the same system, objective and verification settings give the same
optimum, so it is computed once per process and reused, never stored on disk."""

from __future__ import annotations

import json
from collections import OrderedDict

from omegaconf import DictConfig, OmegaConf

from ssprog.programming.objectives import Objective
from ssprog.programming.spec import ProgramSpec
from ssprog.stages.program import Programmed
from ssprog.stages.verify import Verified, VerifySettings, verify_u_star
from ssprog.systems.base import System
from ssprog.verification import TrueOptimum, true_optimum

MAX_ENTRIES = 16
_OBJECTIVE_KEYS = ("objective", "target", "denominator", "target_values", "target_states", "sense")
_VERIFY_KEYS = ("tol", "max_time", "true_grid", "n_refine", "design", "n_sobol", "seed")
_SPEC_KEYS = ("constraints", "input_cost", "fixed_inputs")
_cache: OrderedDict[str, TrueOptimum] = OrderedDict()


def optimum_key(cfg: DictConfig) -> str:
    """What the true optimum depends on: the whole system group, the objective keys of the
    program group and the verification settings that shape the search."""
    p = OmegaConf.to_container(cfg.program, resolve=True)
    key = {
        "system": OmegaConf.to_container(cfg.system, resolve=True),
        "objective": {k: p.get(k) for k in _OBJECTIVE_KEYS},
        "verify": {k: p["verify"][k] for k in _VERIFY_KEYS},
    }
    spec = {k: p[k] for k in _SPEC_KEYS if p.get(k)}  # constraints, cost, fixed inputs: if set
    if spec:
        key["spec"] = spec
    return json.dumps(key, sort_keys=True, default=str)


def shared_true_optimum(
    cfg: DictConfig, system: System, objective: Objective, spec: ProgramSpec | None = None
) -> tuple[TrueOptimum, bool]:
    """The true optimum for the job ``cfg`` (its ``system``, ``objective`` and ``spec`` built
    from it) and whether it came from this process's cache."""
    key = optimum_key(cfg)
    if key in _cache:
        _cache.move_to_end(key)
        return _cache[key], True
    vc = cfg.program.verify
    opt = true_optimum(
        system,
        objective,
        system.x0,
        n_grid=vc.true_grid,
        n_refine=vc.n_refine,
        tol=vc.tol,
        max_time=vc.max_time,
        spec=spec,
        design=vc.design,
        n_sobol=vc.n_sobol,
        seed=vc.seed,
    )
    _cache[key] = opt
    while len(_cache) > MAX_ENTRIES:
        _cache.popitem(last=False)
    return opt, False


def verify_job(
    cfg: DictConfig,
    system: System,
    objective: Objective,
    programmed: Programmed,
    settings: VerifySettings,
    spec: ProgramSpec | None = None,
) -> Verified:
    """The verification stage for the job ``cfg``, its true optimum from this process's cache."""
    return verify_u_star(
        system,
        objective,
        programmed,
        lambda: shared_true_optimum(cfg, system, objective, spec),
        settings,
        cfg.seed,
        spec,
    )


def clear() -> None:
    """Forget every cached optimum."""
    _cache.clear()
