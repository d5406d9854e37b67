"""Paper Fig. 1: 99-step prediction of the IFFL from a new initial condition, every state.

    python experiments/paper/fig1.py [--tracking-uri URI] [--retrain] [hydra overrides...]

Trains the default IFFL job through the pipeline (run ``paper-iffl-x3``) unless a finished run
of that name exists, then predicts 99 steps from an initial state and step input drawn anew
(not in the data set) and compares them with the true trajectory.
"""

from __future__ import annotations

import json

import numpy as np
from common import FIG_DIR, compose_job, get_or_train, parse_args, run_model, save_and_log
from hydra.utils import instantiate

from ssprog import plotting
from ssprog.simulate import rk4

RUN_NAME = "paper-iffl-x3"  # shared with fig2.py


def main() -> None:
    args = parse_args(__doc__.splitlines()[0])
    run, overrides = get_or_train(
        args.tracking_uri,
        RUN_NAME,
        ["program.target=x3", *args.overrides],
        args.retrain,
        args.reuse_run,
    )
    cfg = compose_job(overrides)
    system = instantiate(cfg.system, _convert_="all")
    gen = cfg.dataset.generator
    rng = np.random.default_rng(2024)  # not the data seed: a new initial condition and input
    x0 = rng.uniform(gen.x0_low, gen.x0_high, size=(1, system.n_states))
    u = rng.uniform(system.input_low, system.input_high, size=(1, system.n_inputs))
    n = 99
    true = rk4(system, x0, u, n, substeps=gen.get("substeps", 1))[0]
    pred = run_model(args.tracking_uri, run.info.run_id).predict(x0, np.repeat(u[:, None], n, 1))[0]
    err = float(np.linalg.norm(pred - true) / np.linalg.norm(true))
    t = np.arange(n + 1) * system.dt
    fig = plotting.prediction_figure(
        t,
        true,
        pred,
        system.state_names,
        f"IFFL, 99 steps from a new x0 (relative error {err:.2%})",
    )
    save_and_log(fig, "fig1_iffl_prediction.png", args.tracking_uri, [run.info.run_id])
    m = run.data.metrics
    facts = {
        "run_id": run.info.run_id,
        "new_x0": x0[0].tolist(),
        "u": u[0].tolist(),
        "rel_error_new_trajectory": err,
        "test_multistep_rel_err_mean": m.get("test_multistep_rel_err"),
        "test_multistep_rel_err_median": m.get("test_multistep_rel_err_median"),
        "test_multistep_rel_err_max": m.get("test_multistep_rel_err_max"),
    }
    (FIG_DIR / "fig1.json").write_text(json.dumps(facts, indent=2))
    print(json.dumps(facts, indent=2))


if __name__ == "__main__":
    main()
