"""Vectorised RK4 against scipy's solve_ivp on the paper's IFFL dataset size.

    python benchmarks/simulation.py [--trajectories 100] [--steps 99]

Prints wall times and their ratio (measured in one run) and the largest relative difference.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.integrate import solve_ivp

from ssprog.simulate import rk4
from ssprog.systems import IFFL


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--trajectories", type=int, default=100)
    ap.add_argument("--steps", type=int, default=99)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--substeps", type=int, default=2)
    args = ap.parse_args()
    system = IFFL(input_low=0, input_high=10, dt=0.2)
    rng = np.random.default_rng(0)
    x0 = rng.uniform(0, 10, (args.trajectories, 5))
    u = rng.uniform(0, 10, (args.trajectories, 2))
    t_eval = np.arange(args.steps + 1) * system.dt

    def ours():
        return rk4(system, x0, u, args.steps, substeps=args.substeps)

    def scipy_ref():
        return np.stack(
            [
                solve_ivp(
                    lambda _t, x, ui=ui: system.rhs(x, ui),
                    (0, t_eval[-1]),
                    xi,
                    t_eval=t_eval,
                    rtol=1e-8,
                    atol=1e-10,
                ).y.T
                for xi, ui in zip(x0, u, strict=True)
            ]
        )

    times = {}
    for name, fn in (("rk4_vectorised", ours), ("solve_ivp_loop", scipy_ref)):
        best = np.inf
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            out = fn()
            best = min(best, time.perf_counter() - t0)
        times[name] = (best, out)
    a, b = times["rk4_vectorised"][1], times["solve_ivp_loop"][1]
    rel = np.abs(a - b).max() / np.abs(b).max()
    print(f"trajectories={args.trajectories} steps={args.steps} substeps={args.substeps}")
    print(f"rk4_vectorised_s={times['rk4_vectorised'][0]:.4f}")
    print(f"solve_ivp_loop_s={times['solve_ivp_loop'][0]:.4f}")
    print(f"speedup={times['solve_ivp_loop'][0] / times['rk4_vectorised'][0]:.1f}x")
    print(f"max_rel_difference={rel:.2e}")


if __name__ == "__main__":
    main()
