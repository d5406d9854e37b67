"""The same 16-job sweep with Hydra's basic launcher (one job after another in one process) and
with the joblib launcher (``hydra/launcher=parallel``: 2 worker processes, 1 torch thread
each), timed in one run from a scratch directory; each sweep must end with 16 FINISHED
children under its one parent run.

    python benchmarks/sweep_joblib.py [--jobs 16] [--job default|short|tiny] [--rounds 1]
                                      [--workdir DIR] [--out result.json] [OVERRIDE ...]

``--job default`` (the default) sweeps the default IFFL job as a user runs it over ``seed``
(100 trajectories, deepDMD for up to 80 epochs, x3 program, true-ODE verification, figures;
~40 s each; the MLflow pyfunc copy of the model is not logged). ``--job short`` cuts it to 10
epochs (~9 s of real work per job), and ``--job tiny`` sweeps the seconds-long smoke job
(``experiment=tiny``): the shorter the jobs, the more the fixed costs weigh (start-up, the
stack's imports in every worker, the report).

``--rounds 2`` times the pair twice in the order basic, joblib, joblib, basic (each sweep in a
store of its own, created before it is timed): the speedup is then the ratio of the summed
wall times, which cancels a machine whose speed drifts linearly during the run (on a shared
host the same basic sweep of ``--job short`` has taken 148-247 s).

``parallel_ceiling`` (before and after the sweeps) runs a CPU-bound kernel of the jobs' own
work once alone and twice at once: 2 x alone / both is the most two workers can gain on this
machine (2.0 on two independent cores; less where the two vCPUs share a physical core or the
host is busy).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mlflow.tracking import MlflowClient

from ssprog.tracking import ensure_experiment

# a fixed piece of the jobs' own work (vectorised RK4 of the IFFL, numpy, one thread) used to
# measure what two processes on this machine can give: 2 x (time alone) / (time of two at once)
KERNEL = (
    "import time; import numpy as np; from ssprog.simulate import rk4; "
    "from ssprog.systems.iffl import IFFL; s = IFFL(dt=0.2); "
    "x0 = np.random.default_rng(0).uniform(0, 10, (400, 5)); t = time.perf_counter(); "
    "[rk4(s, x0, np.full((400, 2), 5.0), 1000, substeps=2) for _ in range({reps})]; "
    "print(time.perf_counter() - t)"
)


def parallel_ceiling(reps: int = 3) -> dict:
    """Throughput of two concurrent copies of a CPU-bound kernel relative to one: the best
    speedup two workers can reach here (2.0 on two independent cores)."""
    cmd = [sys.executable, "-c", KERNEL.replace("{reps}", str(reps))]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    alone = float(subprocess.run(cmd, capture_output=True, text=True, env=env, check=True).stdout)
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=env) for _ in range(2)]
    both = max(float(p.communicate()[0]) for p in procs)
    return {
        "kernel_alone_s": round(alone, 3),
        "kernel_two_at_once_s": round(both, 3),
        "ceiling": round(2 * alone / both, 3),
    }


JOBS = {
    "default": ["tracking.log_model=false"],
    "short": ["tracking.log_model=false", "trainer.max_epochs=10"],
    "tiny": ["experiment=tiny", "tracking.log_model=false"],
}
LAUNCHER_CLASS = {"basic": "BasicLauncher", "parallel": "JoblibLauncher"}  # parent's tag


def sweep(launcher: str, n_jobs: int, uri: str, workdir: Path, job: list[str]) -> dict:
    """Run one sweep as the ``ssprog`` console script; wall time and its parent's children."""
    cmd = [
        "ssprog",
        "-m",
        *job,
        f"seed=range({n_jobs})",
        f"hydra/launcher={launcher}",
        f"tracking.tracking_uri={uri}",
        f"hydra.sweep.dir={workdir / launcher}",
    ]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=workdir, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode:
        sys.exit(f"{launcher} sweep failed:\n{proc.stderr[-3000:]}")
    client = MlflowClient(uri)
    exp = client.get_experiment_by_name("ssprog")
    (parent,) = client.search_runs(
        [exp.experiment_id], f"tags.`hydra.launcher` = '{LAUNCHER_CLASS[launcher]}'"
    )
    kids = client.search_runs(
        [exp.experiment_id], f"tags.`mlflow.parentRunId` = '{parent.info.run_id}'"
    )
    return {
        "launcher": launcher,
        "wall_s": round(wall, 2),
        "parent": parent.info.run_id,
        "parent_status": client.get_run(parent.info.run_id).info.status,
        "children": len(kids),
        "children_finished": sum(k.info.status == "FINISHED" for k in kids),
        # first child start -> last child end: the jobs alone, without process/worker start-up
        "children_span_s": round(
            (max(k.info.end_time for k in kids) - min(k.info.start_time for k in kids)) / 1000, 2
        ),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=16)
    ap.add_argument("--job", choices=sorted(JOBS), default="default")
    ap.add_argument("--workdir", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--joblib-first", action="store_true", help="time the joblib sweep first")
    ap.add_argument(
        "--rounds",
        type=int,
        default=1,
        help="time the pair this many times, alternating the order (ABBA...)",
    )
    ap.add_argument("overrides", nargs="*", help="extra job overrides, e.g. trainer.max_epochs=20")
    args = ap.parse_args()
    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="ssprog-bench-"))
    first = ["parallel", "basic"] if args.joblib_first else ["basic", "parallel"]
    ceiling_before = parallel_ceiling()
    job = [*JOBS[args.job], *args.overrides]
    rounds = []
    for r in range(args.rounds):
        order = first if r % 2 == 0 else first[::-1]
        timed = {}
        for launcher in order:
            sub = workdir / f"round{r}" / launcher
            sub.mkdir(parents=True, exist_ok=True)
            uri = f"sqlite:///{sub.resolve() / 'mlflow.db'}"
            ensure_experiment(uri, "ssprog")  # the store exists before the sweep is timed
            timed[launcher] = sweep(launcher, args.jobs, uri, sub, job)
        rounds.append(
            {
                "order": order,
                "basic": timed["basic"],
                "joblib": timed["parallel"],
                "speedup": round(timed["basic"]["wall_s"] / timed["parallel"]["wall_s"], 3),
            }
        )

    def total(launcher: str, key: str) -> float:
        return sum(r[launcher][key] for r in rounds)

    result = {
        "jobs": args.jobs,
        "job_overrides": job,
        "rounds": rounds,
        "speedup": round(total("basic", "wall_s") / total("joblib", "wall_s"), 3),
        "speedup_jobs_only": round(
            total("basic", "children_span_s") / total("joblib", "children_span_s"), 3
        ),
        "target": 1.6,
        "workdir": str(workdir),
        # measured before and after the sweeps: the machine's load can change between
        "parallel_ceiling": [ceiling_before, parallel_ceiling()],
    }
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
