"""The data of a design-test-learn round and where its next experiments go: plain functions (no
MLflow, no Hydra). An experiment runs the true system from ``system.x0`` at one constant input;
a round's data are the base trajectories (fixed held-out part) plus every experiment so far."""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np
from scipy.stats import qmc

from ssprog.data.trajectories import Split, Standardizer, TrajectoryData, split_trajectories
from ssprog.models.koopman import KoopmanModel
from ssprog.programming.objectives import Objective
from ssprog.simulate import simulate
from ssprog.stages.data import PreparedData
from ssprog.stages.ensemble import member_maps
from ssprog.stages.program import ProgramSettings
from ssprog.systems.base import System

STRATEGIES = ("program", "random", "sobol")
#: a candidate closer than this fraction of the box diagonal to a tried input is not proposed
MIN_DISTANCE = 0.01


def experiments(
    system: System, inputs: np.ndarray, n_steps: int, substeps: int = 1, segments: int = 1
) -> TrajectoryData:
    """The true system from ``system.x0`` under each constant input (k, m), simulated as the
    training data are (``system.integrator``; RK4 with ``substeps``, more where the system sets
    ``max_step``). An experiment runs ``segments`` x (``n_steps`` - 1) steps and is recorded as
    ``segments`` trajectories of ``n_steps`` samples, each starting where the one before ended
    (experiment j's segments are trajectories j * segments ... j * segments + segments - 1)."""
    u = np.asarray(inputs, float).reshape(-1, system.n_inputs)
    x0 = np.repeat(np.asarray(system.x0, float)[None], len(u), axis=0)
    T = n_steps - 1
    X = simulate(system, x0, u, segments * T, substeps=substeps)
    X = np.stack([X[:, j * T : (j + 1) * T + 1] for j in range(segments)], axis=1)
    X = X.reshape(len(u) * segments, n_steps, system.n_states)
    U = np.repeat(np.repeat(u, segments, axis=0)[:, None], T, axis=1)
    return TrajectoryData(X, U, system.dt, system.state_names, system.input_names)


def concat(a: TrajectoryData, b: TrajectoryData) -> TrajectoryData:
    """The trajectories of ``a`` then those of ``b``."""
    X, U = np.concatenate([a.X, b.X]), np.concatenate([a.U, b.U])
    return TrajectoryData(X, U, a.dt, a.state_names, a.input_names)


def grown_split(n_total: int, n_base: int, n_val: int, n_test: int, seed: int) -> Split:
    """The split of the first ``n_base`` trajectories by ``seed`` (fixed held-out part), every
    later trajectory (an experiment, a measurement) added to the training part."""
    base = split_trajectories(n_base, n_val, n_test, seed=seed)
    train = np.concatenate([base.train, np.arange(n_base, n_total)])
    return Split(train=train, val=base.val, test=base.test)


def round_data(
    data: TrajectoryData, n_base: int, n_val: int, n_test: int, seed: int
) -> PreparedData:
    """A round's `PreparedData`: `grown_split` of ``data``, scalers fitted on its training part."""
    split = grown_split(data.n_trajectories, n_base, n_val, n_test, seed)
    train, val, test = (data.subset(i) for i in (split.train, split.val, split.test))
    return PreparedData(
        train, val, test, split, Standardizer.fit(train.X), Standardizer.fit(train.U)
    )


def sobol_inputs(
    system: System,
    n: int,
    seed: int,
    skip: int = 0,
    box: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Points ``skip .. skip + n - 1`` of a scrambled Sobol sequence (``seed``) in ``box``
    (low, high; default: the input box)."""
    low, high = box if box is not None else (system.input_low, system.input_high)
    with warnings.catch_warnings():  # balance warnings for counts that are not powers of 2
        warnings.simplefilter("ignore", UserWarning)
        pts = qmc.Sobol(system.n_inputs, scramble=True, seed=seed).random(skip + n)[skip:]
    return qmc.scale(pts, low, high)


def local_box(system: System, center: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """The part of the input box within ``radius`` x (each input's range) of ``center``: a
    trust region around u*; ``radius >= 1`` gives the whole box."""
    span = radius * (system.input_high - system.input_low)
    c = np.asarray(center, float).reshape(system.n_inputs)
    return np.maximum(system.input_low, c - span), np.minimum(system.input_high, c + span)


def random_inputs(system: System, n: int, seed: int, round_: int) -> np.ndarray:
    """``n`` uniform inputs in the box, drawn from (``seed``, ``round_``)."""
    rng = np.random.default_rng([seed, round_])
    return rng.uniform(system.input_low, system.input_high, size=(n, system.n_inputs))


def objective_spread(
    models: Sequence[KoopmanModel],
    system: System,
    objective: Objective,
    settings: ProgramSettings,
    candidates: np.ndarray,
) -> np.ndarray:
    """The std over the members of the predicted objective at each candidate (N,); candidates
    where a member predicts no finite steady state count as the widest spread (inf). The
    members are those the program uses (`ssprog.stages.ensemble.member_maps`)."""
    ens = member_maps(models, system, settings)[0]
    J = np.asarray(objective.value(ens.numpy(candidates)), float)  # (K, N)
    spread = J.std(0)
    spread[~np.isfinite(J).all(0)] = np.inf
    return spread


def most_disputed(
    candidates: np.ndarray, spread: np.ndarray, k: int, tried: np.ndarray, system: System
) -> np.ndarray:
    """The ``k`` candidates of largest ``spread``, skipping those within `MIN_DISTANCE` of the
    box diagonal of an input already ``tried`` (m-columns) or already chosen."""
    diag = float(np.linalg.norm(system.input_high - system.input_low))
    chosen: list[np.ndarray] = []
    taken = [np.asarray(t, float) for t in np.asarray(tried, float).reshape(-1, system.n_inputs)]
    for i in np.argsort(-spread, kind="stable"):
        if len(chosen) == k:
            break
        c = candidates[i]
        if all(np.linalg.norm(c - t) > MIN_DISTANCE * diag for t in taken):
            chosen.append(c)
            taken.append(c)
    return np.asarray(chosen, float).reshape(-1, system.n_inputs)


def n_new(explore: int) -> int:
    """Experiments added per round, the same for every strategy: u* plus ``explore``."""
    return 1 + explore


def baseline_inputs(system: System, strategy: str, n: int, seed: int, round_: int) -> np.ndarray:
    """The ``random`` / ``sobol`` baselines' inputs of round ``round_`` (a continued Sobol
    sequence: round r takes its points r n .. (r + 1) n - 1)."""
    if strategy == "random":
        return random_inputs(system, n, seed, round_)
    if strategy == "sobol":
        return sobol_inputs(system, n, seed + 1, skip=round_ * n)
    raise ValueError(f"loop.strategy: must be one of {list(STRATEGIES)}, got {strategy!r}")
