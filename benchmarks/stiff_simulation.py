"""The promoter's dataset with RK4 against the stiff path, side by side, and their agreement.

    python benchmarks/stiff_simulation.py [--trajectories 80] [--steps 1000] [--method bdf]
        [--reference 80] [OVERRIDE ...]

Generates the ``experiment=promoter`` dataset (its generator and system, OVERRIDEs applied)
once with ``system.integrator=rk4`` and once with the stiff integrator, times both in this
run, and compares both with a tight per-trajectory reference (``solve_ivp`` Radau, rtol 1e-10,
atol 1e-12, on the first ``--reference`` trajectories). Relative errors: the largest absolute
difference over the largest magnitude (``max_rel``), and per state over that state's largest
magnitude (``max_rel_per_state``). Also prints, per integrator, how many trajectories end at
rest and how far the conserved totals drift.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from hydra import compose, initialize_config_module
from hydra.utils import instantiate
from omegaconf import OmegaConf
from scipy.integrate import solve_ivp

import ssprog.config.schema  # noqa: F401  (registers the config schemas)
import ssprog.data.generators as generators
from ssprog.data.trajectories import TrajectoryData
from ssprog.systems.base import System


def reference(system: System, x0: np.ndarray, u, n_steps: int, rtol: float = 1e-10):
    """Each trajectory alone, Radau at ``rtol``, the input signal evaluated in the solver."""
    t_eval = np.arange(n_steps + 1) * system.dt
    out = []
    for i, xi in enumerate(x0):

        def ui(t: float, i: int = i) -> np.ndarray:
            return u(t)[i] if callable(u) else np.asarray(u)[i]

        sol = solve_ivp(
            lambda t, x, ui=ui: system.rhs(x, ui(t)),
            (0, t_eval[-1]),
            xi,
            method="Radau",
            t_eval=t_eval,
            rtol=rtol,
            atol=rtol * 1e-2,
            jac=lambda t, x, ui=ui: system.jacobian(x, ui(t)),
        )
        assert sol.success, sol.message
        out.append(sol.y.T)
    return np.stack(out)


def errors(a: np.ndarray, ref: np.ndarray) -> tuple[float, float]:
    """(max_rel, max_rel_per_state) of ``a`` against ``ref`` (N, T + 1, n)."""
    diff = np.abs(a - ref)
    scale = np.abs(ref).max(axis=(0, 1))
    return float(diff.max() / np.abs(ref).max()), float((diff.max(axis=(0, 1)) / scale).max())


def data_facts(system: System, data: TrajectoryData) -> str:
    """What the promoter job reads from its data: the trajectories that end at rest (model
    ``rest_weight``) and the drift of the conserved totals (``conserve``)."""
    try:
        rest = len(data.rest_states()[0])
    except ValueError:  # none at rest
        rest = 0
    C = system.conservation_laws()
    drift = np.nan if C is None else np.abs((data.X - data.X[:, :1]) @ C.T).max()
    return f"at_rest={rest}/{data.n_trajectories} totals_drift={drift:.1e}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--trajectories", type=int, default=None, help="default: the preset's")
    ap.add_argument("--steps", type=int, default=None, help="default: the preset's")
    ap.add_argument("--method", default="bdf", choices=("bdf", "radau"))
    ap.add_argument("--reference", type=int, default=80, help="trajectories to check (0: none)")
    ap.add_argument("--skip-rk4", action="store_true", help="time only the stiff path")
    ap.add_argument("overrides", nargs="*")
    args = ap.parse_args()
    with initialize_config_module("ssprog.conf", version_base="1.3"):
        cfg = compose("config", overrides=["experiment=promoter", *args.overrides])
    gen = OmegaConf.to_container(cfg.dataset.generator)
    target = gen.pop("_target_")
    if args.trajectories:
        gen["n_trajectories"] = args.trajectories
    if args.steps:
        gen["n_steps"] = args.steps
    generate = getattr(generators, target.rsplit(".", 1)[1])
    calls = []
    real = generators.simulate

    def recording(system, x0, u, n_steps, **kw):
        calls.append((x0, u, n_steps))
        return real(system, x0, u, n_steps, **kw)

    generators.simulate = recording
    data, times, facts = {}, {}, {}
    for integrator in ("rk4", args.method):
        if integrator == "rk4" and args.skip_rk4:
            continue
        system = instantiate(cfg.system, integrator=integrator, _convert_="all")
        t0 = time.perf_counter()
        traj = generate(system, seed=cfg.seed, **gen)
        times[integrator] = time.perf_counter() - t0
        data[integrator] = traj.X
        facts[integrator] = data_facts(system, traj)
    generators.simulate = real
    print(
        f"trajectories={gen['n_trajectories']} steps={gen['n_steps']} dt={system.dt} "
        f"max_step={system.max_step} method={args.method}"
    )
    for name, seconds in times.items():
        print(f"{name}_s={seconds:.2f} {facts[name]}")
    if "rk4" in times:
        print(f"speedup={times['rk4'] / times[args.method]:.1f}x")
        rel, per_state = errors(data[args.method], data["rk4"])
        print(f"{args.method}_vs_rk4: max_rel={rel:.2e} max_rel_per_state={per_state:.2e}")
    k = min(args.reference, gen["n_trajectories"])
    if k:
        x0, u, n_steps = calls[-1]
        t0 = time.perf_counter()
        ref = reference(system, x0[:k], u, n_steps)
        print(f"reference_s={time.perf_counter() - t0:.2f} (Radau rtol 1e-10, {k} trajectories)")
        for name, X in data.items():
            rel, per_state = errors(X[:k], ref)
            print(f"{name}_vs_reference: max_rel={rel:.2e} max_rel_per_state={per_state:.2e}")


if __name__ == "__main__":
    main()
