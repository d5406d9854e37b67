"""The model of a finished run against the true IFFL along a line of the input box: the
predicted and true steady states of x3 and x4 at a fixed u1 for u0 in [0, U0_MAX] (why a
constrained or swept program's u* lands where it does).

    python experiments/constraints/model_vs_true.py sqlite:///mlflow.db RUN_NAME [U1 [U0_MAX]]
"""

from __future__ import annotations

import sys

import mlflow
import numpy as np
from hydra.utils import instantiate

from ssprog.comparison import job_config, job_model
from ssprog.programming.steady_state import SteadyStateMap
from ssprog.verification import true_steady_state


def main(uri: str, run_name: str, u1: float = 10.0, u0_max: float = 3.0) -> None:
    client = mlflow.MlflowClient(uri)
    exp = client.get_experiment_by_name("ssprog").experiment_id
    (run,) = client.search_runs([exp], f"attributes.run_name = '{run_name}'")
    model = job_model(uri, run.info.run_id)
    system = instantiate(job_config(uri, run.info.run_id).system)
    u0 = np.linspace(0.0, u0_max, 13)
    U = np.stack([u0, np.full_like(u0, u1)], -1)
    pred = SteadyStateMap(model).numpy(U)
    true = true_steady_state(system, U, system.x0, polish=True).x
    print(f"u1 = {u1:g}\nu0     x4 model  x4 true   x3 model  x3 true")
    for k in range(len(u0)):
        print(
            f"{u0[k]:4.2f}   {pred[k, 4]:.4f}    {true[k, 4]:.4f}    {pred[k, 3]:.4f}    "
            f"{true[k, 3]:.4f}"
        )


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], *map(float, sys.argv[3:5]))
