"""The verification's true optimum with ``system.steady_state=simulate`` against ``root``
(short simulation, then batched Newton on f(x, u) = 0), side by side in one run (order A B B A
per round): wall time, the optimum found and how far the two disagree.

    python benchmarks/true_steady_states.py [--system promoter|iffl] [--integrator rk4|bdf]
        [--rounds 1]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from ssprog.programming.objectives import TargetState
from ssprog.systems.combinatorial_promoter import CombinatorialPromoter
from ssprog.systems.iffl import IFFL
from ssprog.verification import true_optimum

#: the job's verification settings per system (the promoter's from ``experiment=promoter``)
SETTINGS = {
    "promoter": {"target": 6, "n_grid": 21, "n_refine": 2, "max_time": 200.0},
    "iffl": {"target": 3, "n_grid": 41, "n_refine": 3, "max_time": 1000.0},
}


def build(name: str, method: str, integrator: str):
    """The system as its config builds it, with the given steady-state method."""
    if name == "promoter":
        x0 = [1.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0]
        return CombinatorialPromoter(
            input_low=0.01, input_high=1.0, dt=25.0, max_step=0.1, x0=x0,
            steady_state=method, integrator=integrator,
        )  # fmt: skip
    return IFFL(input_low=0.0, input_high=10.0, dt=0.2, x0=[0.0] * 5, steady_state=method,
                integrator=integrator)  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--system", choices=sorted(SETTINGS), default="promoter")
    parser.add_argument("--integrator", default="rk4", help="for the root method's settling")
    parser.add_argument("--rounds", type=int, default=1)
    args = parser.parse_args()
    s = SETTINGS[args.system]
    times: dict[str, list[float]] = {"simulate": [], "root": []}
    found = {}
    for method in ["simulate", "root", "root", "simulate"] * args.rounds:
        system = build(args.system, method, "rk4" if method == "simulate" else args.integrator)
        t0 = time.perf_counter()
        opt = true_optimum(
            system, TargetState(s["target"]), system.x0, n_grid=s["n_grid"],
            n_refine=s["n_refine"], max_time=s["max_time"],
        )  # fmt: skip
        times[method].append(time.perf_counter() - t0)
        found[method] = opt
        print(f"{method:8s} {times[method][-1]:7.1f} s  u={np.round(opt.u, 6).tolist()} "
              f"value={opt.value:.10g}", flush=True)  # fmt: skip
    a, b = found["simulate"], found["root"]
    grid_diff = np.abs(a.grid_x - b.grid_x)[a.grid_ok & b.grid_ok].max() / np.abs(a.grid_x).max()
    print(
        f"stable grid points: simulate {a.grid_ok.sum()}, root {b.grid_ok.sum()} of "
        f"{len(a.grid_ok)}; largest grid-state difference {grid_diff:.2g} (relative)"
    )
    print(f"optimum value difference {abs(a.value - b.value) / abs(a.value):.2g} (relative)")
    print(f"speedup (simulate / root): {sum(times['simulate']) / sum(times['root']):.2f}x")


if __name__ == "__main__":
    main()
