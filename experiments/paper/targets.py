"""Paper Figs. 2 and 3 share one layout: train (or reuse) one model, program it for two target
states, verify each u* on the true ODE and draw the targets over time from system.x0."""

from __future__ import annotations

import json

import numpy as np
from common import (
    FIG_DIR,
    compose_job,
    get_or_train,
    parse_args,
    program_logged_model,
    run_programming,
    save_and_log,
    target_panels,
)
from hydra.utils import instantiate


def two_target_figure(
    doc: str,
    run_name: str,
    base: list[str],
    targets: tuple[str, str],
    n_steps: int,
    figure: str,
    n_random: int = 10,
    panels: tuple[str, str] | None = None,
) -> dict:
    """Train/reuse ``run_name`` (whose program targets ``targets[0]``), program the same
    model for ``targets[1]``, and write ``figure`` with both panels (left to right in the
    order ``panels``, default ``targets``)."""
    args = parse_args(doc)
    uri = args.tracking_uri
    run, overrides = get_or_train(
        uri,
        run_name,
        [*base, f"program.target={targets[0]}", *args.overrides],
        args.retrain,
        args.reuse_run,
    )
    first = run_programming(uri, run.info.run_id)
    first["run_id"] = run.info.run_id
    second = program_logged_model(uri, run, overrides, targets[1])
    system = instantiate(compose_job(overrides).system, _convert_="all")
    rng = np.random.default_rng(7)
    u_random = rng.uniform(system.input_low, system.input_high, (n_random, system.n_inputs))
    cases = [
        (t, system.state_index(t), np.asarray(r["u_star"], float))
        for t, r in zip(targets, (first, second), strict=True)
    ]
    order = list(panels or targets)
    cases.sort(key=lambda case: order.index(case[0]))
    fig, finals = target_panels(system, cases, u_random, n_steps)
    save_and_log(fig, figure, uri, [run.info.run_id, second["run_id"]])
    summary = {}
    for t, r in zip(targets, (first, second), strict=True):
        i = system.state_index(t)
        summary[t] = {
            "run_id": r["run_id"],
            "u_star": r["u_star"],
            "predicted_steady_state": r["predicted_steady_state"][i],
            "true_steady_state_at_u_star": r["true_steady_state_at_u_star"][i],
            "true_optimum_u": r["true_optimum_u"],
            "true_optimum_value": r["true_optimum_value"],
            "regret": r["regret"],
            **finals[t],
        }
    summary["test_multistep_rel_err"] = run.data.metrics.get("test_multistep_rel_err")
    (FIG_DIR / figure.replace(".png", ".json")).write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2))
    return summary
