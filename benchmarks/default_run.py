"""Wall time of the whole default ``ssprog`` job (simulate, train, evaluate, program, verify,
log), run as a user would, in a fresh temporary directory with its own sqlite store.

    python benchmarks/default_run.py [overrides ...]
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time

import mlflow


def main() -> None:
    overrides = sys.argv[1:]
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        proc = subprocess.run(
            [sys.executable, "-m", "ssprog", "trainer.enable_progress_bar=false", *overrides],
            cwd=tmp,
            capture_output=True,
            text=True,
        )
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            print(proc.stderr[-3000:])
            raise SystemExit(f"ssprog failed with exit code {proc.returncode}")
        client = mlflow.MlflowClient(f"sqlite:///{tmp}/mlflow.db")
        exp = client.get_experiment_by_name("ssprog")
        (run,) = client.search_runs([exp.experiment_id])
        m = run.data.metrics
        print(f"overrides={overrides}")
        print(f"wall_seconds={wall:.1f} status={run.info.status}")
        for key in (
            "time_data_s",
            "time_fit_s",
            "time_program_s",
            "time_verify_s",
            "test_multistep_rel_err",
            "regret",
            "epochs",
            "Kx_spectral_radius",
        ):
            if key in m:
                print(f"{key}={m[key]:.4g}")


if __name__ == "__main__":
    main()
