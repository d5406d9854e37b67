"""The true optimum is computed once per process and reused by jobs that share the system,
objective and verification settings (`ssprog.optimum_cache`)."""

from __future__ import annotations

import mlflow
import numpy as np
import pytest
from conftest import compose_config

from ssprog import optimum_cache
from ssprog.config.validate import build_objective, validate
from ssprog.pipeline import run_job
from ssprog.verification import true_optimum


def test_key_follows_system_objective_and_verification_not_the_model_or_seed():
    base = ["experiment=tiny"]
    key = optimum_cache.optimum_key
    same = [["seed=3"], ["model.width=8"], ["program.n_grid=5"], ["program.verify.n_random=2"]]
    for extra in same:
        assert key(compose_config([*base, *extra])) == key(compose_config(base)), extra
    other = [
        ["program.target=x0"],
        ["program.sense=min"],
        ["system.params.k4=2.5"],
        ["system.input_high=[5,10]"],
        ["program.verify.true_grid=13"],
        ["program.objective=ratio", "program.denominator=x2"],
    ]
    for extra in other:
        assert key(compose_config([*base, *extra])) != key(compose_config(base)), extra


def test_cached_optimum_is_the_computed_one():
    optimum_cache.clear()
    cfg = compose_config(["experiment=tiny", "program.verify.n_refine=1"])
    v = validate(cfg)
    obj = build_objective(cfg.program, v.system)
    first, hit1 = optimum_cache.shared_true_optimum(cfg, v.system, obj)
    again, hit2 = optimum_cache.shared_true_optimum(cfg, v.system, obj)
    vc = cfg.program.verify
    fresh = true_optimum(
        v.system,
        obj,
        v.system.x0,
        n_grid=vc.true_grid,
        n_refine=1,
        tol=vc.tol,
        max_time=vc.max_time,
    )
    assert (hit1, hit2) == (False, True) and again is first
    assert np.array_equal(first.u, fresh.u) and first.value == fresh.value


@pytest.mark.slow
def test_second_job_reuses_the_optimum_and_a_changed_system_does_not(tiny, store):
    optimum_cache.clear()
    for extra in ([], ["seed=1"], ["system.params.k4=2.5"]):
        run_job(compose_config([*tiny, *extra]))
    client = mlflow.MlflowClient(store)
    runs = client.search_runs(
        [client.get_experiment_by_name("ssprog").experiment_id],
        order_by=["attributes.start_time ASC"],
    )
    assert [r.data.tags["true_optimum"] for r in runs] == [
        "computed",
        "from this process's cache",
        "computed",
    ]
    m = [r.data.metrics for r in runs]
    assert m[1]["true_optimum_value"] == m[0]["true_optimum_value"]
    assert m[2]["true_optimum_value"] != m[0]["true_optimum_value"]
