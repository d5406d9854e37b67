"""Three or more inputs: the time and regret of the whole job, and the time of the true
optimum's search alone, at m = 2, 3, 4 inducers on the same circuit (`experiment=dual_iffl`:
two IFFLs sharing a reporter; ``system=dual_iffl2`` / ``dual_iffl3`` hold u2, u3 / u3).

    python benchmarks/many_inputs.py [--m 2,3,4] [--no-jobs] [--reference] [OVERRIDE ...]

Each whole job runs as a user would (``python -m ssprog``) in a fresh temporary directory with
its own store. The true optimum's search runs in this process with the job's
``program.verify`` settings (``design: auto``: the 41^2 grid at m = 2, 2048 Sobol points and
SLSQP on implicit-function gradients at m = 3, 4). ``--reference`` also runs, once, a dense
reference search at m = 4: the old method (a 15^4 grid, L-BFGS-B on finite differences from
its best point) and 2^15 Sobol points refined from their 8 best, and prints how far the
default search's optimum is from each. Results: benchmarks/many_inputs.md.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import mlflow

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from conftest import compose_config  # noqa: E402

from ssprog.config.validate import build_objective, validate  # noqa: E402
from ssprog.stages.verify import VerifySettings  # noqa: E402
from ssprog.verification import true_optimum  # noqa: E402

SYSTEMS = {2: "dual_iffl2", 3: "dual_iffl3", 4: "dual_iffl"}


def overrides_for(m: int, extra: list[str]) -> list[str]:
    """The job's overrides at m inputs."""
    return ["experiment=dual_iffl", f"system={SYSTEMS[m]}", *extra]


def search(m: int, extra: list[str], **changes) -> tuple[float, object]:
    """Seconds and result of the true optimum's search at m inputs (``changes``: keyword
    arguments of `true_optimum` that replace the job's)."""
    cfg = compose_config(overrides_for(m, extra))
    v = validate(cfg)
    kwargs = VerifySettings.from_mapping(cfg.program.verify).search() | changes
    objective = build_objective(cfg.program, v.system)
    t0 = time.perf_counter()
    opt = true_optimum(v.system, objective, v.system.x0, **kwargs)
    return time.perf_counter() - t0, opt


def whole_job(m: int, extra: list[str]) -> dict[str, float | str]:
    """Wall time and metrics of one job at m inputs."""
    args = [*overrides_for(m, extra), "trainer.enable_progress_bar=false"]
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        proc = subprocess.run(
            [sys.executable, "-m", "ssprog", *args], cwd=tmp, capture_output=True, text=True
        )
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            print(proc.stderr[-3000:])
            raise SystemExit(f"ssprog {' '.join(args)} failed ({proc.returncode})")
        client = mlflow.MlflowClient(f"sqlite:///{tmp}/mlflow.db")
        (run,) = client.search_runs([client.get_experiment_by_name("ssprog").experiment_id])
        out: dict[str, float | str] = {"wall_s": wall, "status": run.info.status}
        out |= run.data.metrics
        return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--m", default="2,3,4", help="comma-separated input counts (2, 3, 4)")
    parser.add_argument("--no-jobs", action="store_true", help="the searches alone")
    parser.add_argument("--reference", action="store_true", help="the dense m = 4 reference")
    args, extra = parser.parse_known_args()
    print(f"overrides={extra}")
    found = {}
    for m in [int(k) for k in args.m.split(",")]:
        seconds, opt = search(m, extra)
        found[m] = opt
        print(
            f"m={m} search: {seconds:.1f} s over {len(opt.grid_u)} points, optimum "
            f"{opt.value:.10g} at u={[round(float(x), 5) for x in opt.u]}"
        )
        if args.no_jobs:
            continue
        job = whole_job(m, extra)
        keys = ("time_data_s", "time_fit_s", "time_program_s", "time_verify_s")
        times = ", ".join(f"{k}={job[k]:.1f}" for k in keys if k in job)
        u_star = [round(float(job[f"u_star_{j}"]), 4) for j in range(m) if f"u_star_{j}" in job]
        print(
            f"m={m} job: {job['status']} wall {job['wall_s']:.1f} s ({times}); test error "
            f"{job.get('test_multistep_rel_err', float('nan')):.4g}, regret "
            f"{job.get('regret', float('nan')):.4%}, u*={u_star}, true optimum "
            f"{job.get('true_optimum_value', float('nan')):.10g}"
        )
    if args.reference:
        references = {
            "15^4 grid + L-BFGS-B (old search)": {"design": "grid", "n_grid": 15, "n_refine": 1},
            "2^15 Sobol + SLSQP from 8": {"design": "sobol", "n_sobol": 2**15, "n_refine": 8},
        }
        for name, changes in references.items():
            seconds, ref = search(4, extra, **changes)
            line = f"reference m=4 {name}: {seconds:.1f} s, optimum {ref.value:.10g} at u="
            line += f"{[round(float(x), 5) for x in ref.u]}"
            if 4 in found:
                gap = (ref.value - found[4].value) / abs(ref.value)
                line += f"; default search's optimum lower by {gap:.2e} relative"
            print(line)


if __name__ == "__main__":
    main()
