"""Wall time of the whole default ``ssprog`` job (simulate, train, evaluate, program, verify,
log), run as a user would, in a fresh temporary directory with its own sqlite store.

    python benchmarks/default_run.py [overrides ...]
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import mlflow

#: the metrics printed for each job
KEYS = (
    "time_data_s",
    "time_fit_s",
    "time_program_s",
    "time_verify_s",
    "test_multistep_rel_err",
    "regret",
    "epochs",
    "Kx_spectral_radius",
)


def run_once(overrides: list[str], src: Path | None = None) -> tuple[float, dict[str, float]]:
    """One ``python -m ssprog`` job in a fresh folder (the code under ``src`` when given, first
    on PYTHONPATH): its wall time and its metrics."""
    env = dict(os.environ)
    if src is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(src), env.get("PYTHONPATH", "")]).rstrip(":")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        proc = subprocess.run(
            [sys.executable, "-m", "ssprog", "trainer.enable_progress_bar=false", *overrides],
            cwd=tmp,
            capture_output=True,
            text=True,
            env=env,
        )
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            print(proc.stderr[-3000:])
            raise SystemExit(f"ssprog failed with exit code {proc.returncode}")
        client = mlflow.MlflowClient(f"sqlite:///{tmp}/mlflow.db")
        exp = client.get_experiment_by_name("ssprog")
        (run,) = client.search_runs([exp.experiment_id])
        if run.info.status != "FINISHED":
            raise SystemExit(f"ssprog run ended {run.info.status}")
        return wall, dict(run.data.metrics)


def main() -> None:
    overrides = sys.argv[1:]
    wall, m = run_once(overrides)
    print(f"overrides={overrides}")
    print(f"wall_seconds={wall:.1f}")
    for key in KEYS:
        if key in m:
            print(f"{key}={m[key]:.4g}")


if __name__ == "__main__":
    main()
