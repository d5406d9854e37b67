"""deepDMD with fixed EDMD dictionaries beside its networks (model.x_observables, u_observables)."""

from __future__ import annotations

import mlflow
import numpy as np
import pytest
import torch
from conftest import compose_config

from ssprog.data import Standardizer
from ssprog.models.deepdmd import DeepKoopman
from ssprog.models.serialize import load_estimator, save_model
from ssprog.pipeline import run_job

HILL = [{"kind": "hill", "K": [1.0, 10.0]}]
MONO = [{"kind": "monomials", "degree": 2}]


def fitted_net() -> tuple[DeepKoopman, Standardizer, Standardizer]:
    torch.manual_seed(0)
    net = DeepKoopman(
        3, 2, n_lift_x=4, n_lift_u=3, width=8, depth=1, x_observables=HILL, u_observables=MONO
    )
    xs = Standardizer(np.array([1.0, 2.0, 3.0]), np.array([2.0, 1.0, 0.5]))
    us = Standardizer(np.array([5.0, 5.0]), np.array([3.0, 3.0]))
    rng = np.random.default_rng(0)
    net.fit_observables(rng.normal(size=(4, 6, 3)), rng.normal(size=(4, 5, 2)), xs, us)
    return net, xs, us


def test_fixed_features_sit_between_the_state_and_the_network_features():
    net, xs, _ = fitted_net()
    assert (net.nl, net.ml) == (3 + 6 + 4, 2 + 3 + 3 + 1)
    z = torch.tensor([[0.5, -3.0, 1.0]], dtype=torch.float32)  # x1 = -1 is clipped to 0
    x = np.clip(xs.inverse(z.numpy().astype(float)), 0, None)[0]
    hill = [K / (K + xi) for xi in x for K in (1.0, 10.0)]
    psi = net.psi_x(z)[0].detach()
    torch.testing.assert_close(psi[:3], z[0])
    np.testing.assert_allclose(psi[3:9].numpy(), hill, rtol=1e-6)
    torch.testing.assert_close(psi[9:], net.phi_x(z)[0].detach())
    v = torch.tensor([[2.0, -0.5]])
    pu = net.psi_u(v)[0].detach()
    np.testing.assert_allclose(sorted(pu[2:5].tolist()), sorted([4.0, -1.0, 0.25]))
    torch.testing.assert_close(pu[5:8], net.phi_u(v)[0].detach())
    assert float(pu[-1]) == 1.0


def test_unfitted_dictionaries_are_refused_and_default_models_need_no_fit():
    net = DeepKoopman(3, 2, n_lift_x=4, n_lift_u=3, width=8, depth=1, x_observables=HILL)
    with pytest.raises(RuntimeError, match="fit_observables"):
        net.loss(torch.zeros(2, 3, 3), torch.zeros(2, 2, 2))
    plain = DeepKoopman(3, 2, n_lift_x=4, n_lift_u=3, width=8, depth=1)
    assert "observables_fitted" not in plain.state_dict()  # old model files stay loadable
    plain.loss(torch.zeros(2, 3, 3), torch.zeros(2, 2, 2))


def test_bad_dictionary_spec_names_the_key():
    with pytest.raises(ValueError, match=r"model\.u_observables\[0\]\.kind"):
        DeepKoopman(3, 2, u_observables=[{"kind": "splines"}])


def test_saved_model_keeps_the_fitted_dictionary(tmp_path):
    net, xs, us = fitted_net()
    kwargs = {
        "n_states": 3,
        "n_inputs": 2,
        "n_lift_x": 4,
        "n_lift_u": 3,
        "width": 8,
        "depth": 1,
        "x_observables": HILL,
        "u_observables": MONO,
    }
    save_model(net, xs, us, tmp_path / "m.pt", kwargs)
    again, xs2, us2 = load_estimator(tmp_path / "m.pt")
    z = torch.randn(5, 3)
    torch.testing.assert_close(again.psi_x(z), net.psi_x(z))
    x0, U = np.ones((2, 3)), np.full((2, 4, 2), 3.0)
    np.testing.assert_allclose(
        again.to_koopman(xs2, us2).predict(x0, U), net.to_koopman(xs, us).predict(x0, U)
    )


@pytest.mark.slow
def test_tiny_pipeline_trains_and_programs_with_fixed_dictionaries(tiny, store, tmp_path):
    err = run_job(
        compose_config(
            [
                *tiny,
                "model.mixed=sep_ux",
                "tracking.log_model=false",
                "model.x_observables=[{kind:hill,K:[1.0]}]",
                "model.u_observables=[{kind:monomials,degree:3}]",
            ]
        )
    )
    assert np.isfinite(err)
    client = mlflow.MlflowClient(store)
    (run,) = client.search_runs([client.get_experiment_by_name("ssprog").experiment_id])
    assert run.info.status == "FINISHED" and np.isfinite(run.data.metrics["regret"])
    path = mlflow.artifacts.download_artifacts(
        run_id=run.info.run_id,
        artifact_path="model/koopman.pt",
        tracking_uri=store,
        dst_path=str(tmp_path),
    )
    blob = torch.load(path, weights_only=True)
    state = blob["state"]
    assert bool(state["observables_fitted"])  # Hill fitted to the physical units of the data
    np.testing.assert_allclose(state["dictionary.parts.0.std"].numpy(), blob["x_scaler"]["std"])
    assert state["Ku"].shape[1] == 2 + 7 + 2 + 1  # v, its monomials of degree 2-3, phi_u, 1
