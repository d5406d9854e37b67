"""The IFFL written as SBML against the built-in IFFL: dataset simulation time and agreement.

    python benchmarks/sbml_simulation.py [--trajectories 100] [--steps 100] [--repeats 3]

Simulates the default job's data design (``dataset=step_inputs``: random initial states in
[0, 10]^5, one random constant input per trajectory, ``substeps=2`` at dt 0.2) for the
built-in vectorised RK4 (`ssprog.systems.iffl.IFFL`), the translated SBML rhs on the same
RK4 (`ssprog.systems.sbml.SBMLSystem`, ``examples/models/iffl.xml``) and libroadrunner's
CVODE (``system.integrator=cvode``). Times are the best of ``--repeats`` runs in this process
(the roadrunner model is compiled before timing). Agreement: the largest absolute difference
over the largest magnitude of the trajectory, worst trajectory, against the built-in RK4 and
against a reference RK4 with 32 sub-steps per sample (h = 0.00625). Also times one rhs
evaluation at 10 000 points: the translated function against one roadrunner call per point
(the design choice in docs/sbml.md).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from ssprog.simulate import rk4, simulate
from ssprog.systems.iffl import IFFL
from ssprog.systems.sbml import SBMLSystem

FILE = Path(__file__).resolve().parents[1] / "examples" / "models" / "iffl.xml"
BOX = {"input_low": 0.0, "input_high": 10.0, "dt": 0.2}


def max_rel(a: np.ndarray, ref: np.ndarray) -> float:
    """Worst trajectory's max |a - ref| over its max |ref|."""
    scale = np.abs(ref).max(axis=(1, 2))
    return float((np.abs(a - ref).max(axis=(1, 2)) / np.maximum(scale, 1e-300)).max())


def best_time(fn, repeats: int) -> tuple[float, np.ndarray]:
    """(best wall time, result) of ``fn()`` over ``repeats`` calls."""
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def rhs_points(system: SBMLSystem, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The rhs by roadrunner, one point at a time (set the inputs and state, read the rates)."""
    rr = system.roadrunner()
    out = np.empty_like(x)
    for i in range(len(x)):
        for key, value in zip(system._input_keys, u[i], strict=True):
            rr.setValue(key, float(value))
        for key, value in zip(system._selections, x[i], strict=True):
            rr.setValue(key, float(value))
        out[i] = rr.model.getFloatingSpeciesConcentrationRates()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--trajectories", type=int, default=100)
    ap.add_argument("--steps", type=int, default=100, help="samples per trajectory")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    N, T = args.trajectories, args.steps - 1
    x0, u = rng.uniform(0, 10, (N, 5)), rng.uniform(0, 10, (N, 2))
    builtin = IFFL(**BOX, x0=[0.0] * 5)
    sbml = SBMLSystem(str(FILE), ["u0", "u1"], **BOX)
    cvode = SBMLSystem(str(FILE), ["u0", "u1"], **BOX, integrator="cvode")
    cvode.roadrunner()
    reference = rk4(builtin, x0, u, T, substeps=32)
    rows = [
        ("built-in IFFL, vectorised RK4", lambda: rk4(builtin, x0, u, T, substeps=2)),
        ("SBML, translated rhs, RK4", lambda: simulate(sbml, x0, u, T, substeps=2)),
        ("SBML, libroadrunner CVODE", lambda: simulate(cvode, x0, u, T)),
    ]
    results = {}
    print(f"{N} trajectories x {args.steps} samples, best of {args.repeats}")
    print("| path | time (s) | max rel. diff vs built-in RK4 | vs RK4 reference (h/16) |")
    print("|---|---|---|---|")
    for name, fn in rows:
        seconds, X = best_time(fn, args.repeats)
        results[name] = X
        base = results[rows[0][0]]
        print(f"| {name} | {seconds:.3f} | {max_rel(X, base):.1e} | {max_rel(X, reference):.1e} |")
    x, uu = rng.uniform(0, 10, (10_000, 5)), rng.uniform(0, 10, (10_000, 2))
    t_vec, f_vec = best_time(lambda: sbml.rhs(x, uu), args.repeats)
    t_rr, f_rr = best_time(lambda: rhs_points(cvode, x, uu), 1)
    diff = np.abs(f_vec - f_rr).max() / np.abs(f_rr).max()
    print(
        f"rhs at 10000 points: translated {t_vec * 1e3:.2f} ms, roadrunner per point "
        f"{t_rr * 1e3:.0f} ms (max rel. diff {diff:.1e})"
    )


if __name__ == "__main__":
    main()
