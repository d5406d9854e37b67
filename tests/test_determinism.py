"""Same config + seed on CPU: the same metrics, the same u*, the same weights, run to run."""

from __future__ import annotations

import tempfile

import mlflow
import pytest
import torch
from conftest import compose_config
from runstate import FAST, load_json, runs

from ssprog.pipeline import run_job

pytestmark = pytest.mark.slow  # whole jobs


def _weights(store: str, run_id: str) -> dict[str, torch.Tensor]:
    with tempfile.TemporaryDirectory() as tmp:
        path = mlflow.artifacts.download_artifacts(
            run_id=run_id, artifact_path="model/koopman.pt", tracking_uri=store, dst_path=tmp
        )
        return torch.load(path, weights_only=True)["state"]


def test_two_runs_with_the_same_seed_agree_exactly(tiny, store):
    # a 3-epoch model may be unstable; that refusal is tested elsewhere, here we want a u*
    for _ in range(2):
        run_job(compose_config([*tiny, *FAST, "seed=3", "program.max_spectral_radius=10"]))
    first, second = sorted(runs(store), key=lambda r: r.info.start_time)
    assert first.info.status == second.info.status == "FINISHED"
    # wall-clock timings are the only metrics allowed to differ
    m1, m2 = (
        {k: v for k, v in r.data.metrics.items() if not k.startswith("time_")}
        for r in (first, second)
    )
    assert {
        "train_loss",
        "val_multistep_rel_err",
        "test_multistep_rel_err",
        "regret",
        "u_star_0",
        "u_star_1",
    } <= set(m1)
    assert m1 == m2  # exact equality, not a tolerance
    p1, p2 = (load_json(store, r.info.run_id, "programming.json") for r in (first, second))
    assert p1["u_star"] == p2["u_star"] and p1["regret"] == p2["regret"]
    w1, w2 = (_weights(store, r.info.run_id) for r in (first, second))
    assert w1.keys() == w2.keys() and all(torch.equal(w1[k], w2[k]) for k in w1)
    # the per-epoch history too
    client = mlflow.MlflowClient(store)
    h1, h2 = (
        [(m.step, m.value) for m in client.get_metric_history(r.info.run_id, "train_loss")]
        for r in (first, second)
    )
    assert h1 == h2 and len(h1) == 3


def test_promoter_gradients_on_two_threads_repeat_exactly(monkeypatch):
    """With two torch threads, whole promoter jobs gave another model each run (test error 4.35 /
    3.06 / 2.76%, 17 December 2026) until a job's reset selected deterministic kernels; the
    varying order shows in whole jobs under load, not reliably in one step, so the flag itself
    is checked too."""
    from hydra.utils import instantiate

    from ssprog.config.validate import estimator_node, validate
    from ssprog.models.ensemble import GroupedDeepKoopman
    from ssprog.stages.data import prepare_data
    from ssprog.tracking import reset_global_state
    from ssprog.training.ensemble import _batches

    cfg = compose_config(["experiment=promoter"])  # its data: 3 s
    v = validate(cfg)
    data = prepare_data(v.data_source, v.system, cfg.dataset.n_val, cfg.dataset.n_test, 0)
    threads = torch.get_num_threads()
    try:
        torch.use_deterministic_algorithms(False)
        reset_global_state(0, 2)
        assert torch.are_deterministic_algorithms_enabled() and torch.get_num_threads() == 2
        net = instantiate(estimator_node(cfg.model), _convert_="all")
        net.prepare(data.train, data.x_scaler, data.u_scaler, v.system)
        grouped = GroupedDeepKoopman([net], share_lifts=True)
        batches = _batches([data.train], data.x_scaler, data.u_scaler, net.horizon, 512, [0], None)
        z, u = next(iter(batches[0]))
        grads = []
        for _ in range(4):
            grouped.zero_grad(set_to_none=True)
            grouped.loss_terms(z[None], u[None])["loss"].sum().backward()
            grads.append(
                torch.cat([p.grad.flatten() for p in grouped.parameters() if p.grad is not None])
            )
        assert all(torch.equal(grads[0], g) for g in grads[1:])
    finally:
        torch.set_num_threads(threads)
        torch.use_deterministic_algorithms(False)
