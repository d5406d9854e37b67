"""Mixed state-input terms: each steady-state form against hand-built models with known
equilibria, the stability constraint, non-convergence, and a tiny sep_ux pipeline run."""

from __future__ import annotations

import json

import mlflow
import numpy as np
import pytest
import torch
from conftest import compose_config
from hydra.utils import instantiate
from scipy.optimize import brentq

from ssprog.config.validate import ConfigError, estimator_node, validate
from ssprog.data import Standardizer
from ssprog.models.deepdmd import DeepKoopman, spectral_bound
from ssprog.models.koopman import KoopmanModel
from ssprog.pipeline import run_job
from ssprog.programming import TargetState, solve_program
from ssprog.programming.steady_state import NotConverged, SteadyStateMap

T = torch.float64


def scalar_model(form: str, Kx, Ku, Kxu, lift_x=None, lift_xu=None) -> KoopmanModel:
    """A 1-state, 1-input model with psi_u(v) = [v, 1] and identity scalers."""
    one = Standardizer.identity(1)
    return KoopmanModel(
        Kx=torch.tensor(Kx, dtype=T),
        Ku=torch.tensor(Ku, dtype=T),
        Kxu=torch.tensor(Kxu, dtype=T),
        lift_x=lift_x or (lambda z: z),
        lift_u=lambda v: torch.cat([v, torch.ones_like(v)], -1),
        lift_xu=lift_xu,
        x_scaler=one,
        u_scaler=one,
        n_states=1,
        n_inputs=1,
        mixed=form,
    )


def bilinear() -> KoopmanModel:
    """x+ = 0.5 x + 0.1 u x + u: x_e = u / (0.5 - 0.1 u), a pole at u = 5."""
    return scalar_model("sep_ux", [[0.5]], [[1.0, 0.0]], [[0.1, 0.0]])


def quadratic(sign: float) -> KoopmanModel:
    """sep_xu with psi_x = [z, z^2]: z+ = 0.5 z + sign 0.05 z^2 u + u (M_x on the re-lifted
    state); the second observable is predicted as 0, so its re-lift gap is z_e^2."""
    Kxu = np.zeros((2, 4))  # columns: z*v, z*1, z^2*v, z^2*1
    Kxu[0, 2] = sign * 0.05
    return scalar_model(
        "sep_xu",
        [[0.5, 0.0], [0.0, 0.0]],
        [[1.0, 0.0], [0.0, 0.0]],
        Kxu,
        lift_x=lambda z: torch.cat([z, z**2], -1),
    )


def full_tanh() -> KoopmanModel:
    """full: z+ = 0.5 z + 0.25 tanh(z + u) + 0.1."""
    return scalar_model(
        "full", [[0.5]], [[0.0, 0.1]], [[0.25]], lift_xu=lambda z, v: torch.tanh(z + v)
    )


def test_sep_ux_equilibrium_is_the_bilinear_formula():
    ss = SteadyStateMap(bilinear())
    u = np.array([[0.0], [2.0], [4.0]])
    np.testing.assert_allclose(ss.numpy(u)[:, 0], u[:, 0] / (0.5 - 0.1 * u[:, 0]), rtol=1e-12)
    ut = torch.tensor([2.0], dtype=T, requires_grad=True)
    (g,) = torch.autograd.grad(ss(ut).sum(), ut)
    assert float(g) == pytest.approx(0.5 / (0.5 - 0.2) ** 2, rel=1e-10)
    assert float(ss.spectral_radius(torch.tensor([2.0]))) == pytest.approx(0.7)


def test_stability_constraint_is_active_when_needed():
    ss = SteadyStateMap(bilinear())
    # without the constraint the optimiser runs into the pole of (I - A(u))^{-1} at u = 5
    free = solve_program(ss, TargetState(0), [(0.0, 10.0)], n_grid=11)
    assert free.x_pred[0] > 1e3 and abs(free.u_star[0] - 5.0) < 0.01
    # rho(A(u)) = 0.5 + 0.1 u <= 0.9 caps u at 4, where x_e = 40
    res = solve_program(ss, TargetState(0), [(0.0, 10.0)], constraints=ss.constraints(0.1))
    np.testing.assert_allclose(res.u_star, [4.0], atol=1e-6)
    assert res.x_pred[0] == pytest.approx(40.0, rel=1e-5)
    rep = ss.solution_report(res.u_star, 0.1)
    assert rep["stability_constraint_active"] == 1.0
    assert rep["spectral_radius_at_u_star"] == pytest.approx(0.9, abs=1e-7)
    # inside a box where the model is stable everywhere the constraint is slack
    res = solve_program(ss, TargetState(0), [(0.0, 3.0)], constraints=ss.constraints(0.1))
    np.testing.assert_allclose(res.u_star, [3.0])
    rep = ss.solution_report(res.u_star, 0.1)
    assert rep["stability_constraint_active"] == 0.0
    assert rep["stability_constraint_slack"] == pytest.approx(0.1)
    assert ss.constraints(None) == []


def test_sep_xu_implicit_equilibrium_and_its_gradient():
    model = quadratic(-1.0)
    ss = SteadyStateMap(model)
    v = 2.0  # 0.05 v z^2 + 0.5 z - v = 0
    z_e = (-0.5 + np.sqrt(0.25 + 0.2 * v**2)) / (0.1 * v)
    ut = torch.tensor([v], dtype=T, requires_grad=True)
    x = ss(ut)
    (g,) = torch.autograd.grad(x.sum(), ut)
    assert float(x) == pytest.approx(z_e, rel=1e-12)
    assert float(g) == pytest.approx((1 - 0.05 * z_e**2) / (0.5 + 0.1 * v * z_e), rel=1e-10)
    # the model's own dynamics settle there, and the re-lift gap is the unpredicted z^2
    rollout = model.predict(np.zeros((1, 1)), np.full((1, 300, 1), v))
    assert rollout[0, -1, 0] == pytest.approx(z_e, rel=1e-10)
    assert ss.relift_gap(torch.tensor([v])) == pytest.approx(z_e**2, rel=1e-10)
    facts = ss.implicit_facts(np.array([v]))
    assert facts["newton_converged"] == 1.0 and facts["newton_residual"] < 1e-10
    # linearisation d z+/dz = 0.5 - 0.1 u z at the equilibrium (the z^2 row is 0)
    assert float(ss.spectral_radius(torch.tensor([v]))) == pytest.approx(
        abs(0.5 - 0.1 * v * z_e), rel=1e-8
    )
    u = torch.tensor([[0.5], [1.0], [3.0]], dtype=T, requires_grad=True)
    assert torch.autograd.gradcheck(ss, (u,))
    assert torch.autograd.gradcheck(ss.spectral_radius, (u[1].detach().requires_grad_(),))


def test_full_implicit_equilibrium_matches_a_scalar_root():
    ss = SteadyStateMap(full_tanh())

    def root(u):
        return brentq(lambda z: 0.5 * z - 0.25 * np.tanh(z + u) - 0.1, -10, 10, xtol=1e-14)

    ut = torch.tensor([1.3], dtype=T, requires_grad=True)
    x = ss(ut)
    (g,) = torch.autograd.grad(x.sum(), ut)
    z = root(1.3)
    s2 = 1 / np.cosh(z + 1.3) ** 2
    assert float(x) == pytest.approx(z, abs=1e-12)
    assert float(g) == pytest.approx(0.25 * s2 / (0.5 - 0.25 * s2), rel=1e-9)
    assert float(ss.spectral_radius(torch.tensor([1.3]))) == pytest.approx(0.5 + 0.25 * s2)
    facts = ss.implicit_facts(np.array([1.3]))
    assert facts["implicit_dG_dz_norm"] < 1  # a contraction: the root is unique
    np.testing.assert_allclose(
        ss.numpy(np.array([[0.0], [5.0]]))[:, 0], [root(0.0), root(5.0)], atol=1e-12
    )


def test_implicit_solve_reports_non_convergence():
    ss = SteadyStateMap(quadratic(+1.0))  # 0.05 u z^2 - 0.5 z + u = 0: no root for u > 1.118
    with pytest.raises(NotConverged, match=r"sep_xu.*did not converge at u=\[2.0\]"):
        ss(torch.tensor([2.0]))
    batch = ss.numpy(np.array([[0.5], [2.0]]))
    assert np.isfinite(batch[0]).all() and np.isnan(batch[1]).all()
    assert ss.implicit_facts(np.array([2.0]))["newton_converged"] == 0.0
    ss_few = SteadyStateMap(quadratic(-1.0), newton_maxiter=1)  # converges, but not in 1 step
    with pytest.raises(NotConverged, match="after 1 Newton steps"):
        ss_few(torch.tensor([2.0]))


@pytest.mark.parametrize(
    "form,k", [("sep_ux", None), ("sep_ux", 2), ("sep_xu", None), ("sep_xu", 3), ("full", None)]
)
def test_network_steady_state_is_a_fixed_point_of_its_step(form, k):
    torch.manual_seed(0)
    net = DeepKoopman(3, 2, n_lift_x=4, n_lift_u=3, width=8, depth=1, mixed=form, mixed_inputs=k)
    with torch.no_grad():
        net.Kx.mul_(0.5)
        net.Ku.normal_(0, 0.3)
        net.Kxu.normal_(0, 0.02)
    km = net.to_koopman(
        Standardizer(np.ones(3), 2 * np.ones(3)), Standardizer(np.full(2, 5.0), np.full(2, 3.0))
    )
    ss = SteadyStateMap(km)
    u = torch.tensor([[1.0, 2.0], [7.0, 4.0]], dtype=T)
    psi = ss.lifted(u)
    psi_next = km.step(psi, km.u_scaler.transform(u))
    torch.testing.assert_close(psi_next, psi, atol=1e-9, rtol=0)
    # the float64 model predicts what the float32 network rolls out
    z0, v = torch.randn(2, 3), torch.randn(2, 4, 2)
    with torch.no_grad():
        ref = net.rollout(z0, v).double()
    pred = torch.as_tensor(
        km.x_scaler.transform(
            km.predict(
                km.x_scaler.inverse(z0.double().numpy()), km.u_scaler.inverse(v.double().numpy())
            )
        )
    )
    torch.testing.assert_close(pred[:, 1:], ref, atol=1e-4, rtol=1e-4)


def test_stability_penalty_bounds_the_bilinear_spectral_radius():
    torch.manual_seed(0)
    A = torch.randn(6, 9, 9, dtype=T) / 4
    rho = torch.linalg.eigvals(A).abs().amax(-1)
    bound = spectral_bound(A, squarings=8)
    assert torch.all(bound >= rho - 1e-9) and torch.all(bound <= 1.05 * rho)
    net = DeepKoopman(
        3,
        2,
        n_lift_x=2,
        n_lift_u=2,
        width=8,
        depth=1,
        mixed="sep_ux",
        mixed_inputs=2,
        horizon=3,
        stability_weight=1.0,
        stability_radius=0.97,
    )
    z, v = torch.randn(4, 4, 3), 3 * torch.randn(4, 3, 2)
    assert float(net.loss(z, v)["stability"]) == 0.0  # Kxu = 0: A = Kx = 0.9 I + noise
    with torch.no_grad():
        net.Kxu.normal_(0, 0.3)
    penalty = net.loss(z, v)["stability"]
    assert float(penalty) > 0
    penalty.backward()
    with torch.no_grad():
        net.Kxu -= 1e-3 * net.Kxu.grad / net.Kxu.grad.norm()
    assert float(net.loss(z, v)["stability"]) < float(penalty)
    with pytest.raises(ValueError, match="model.stability_weight"):
        DeepKoopman(3, 2, mixed="full", stability_weight=1.0)


def test_plain_mixed_override_gets_the_stable_bilinear_defaults():
    """`model.mixed=sep_ux` on the default model: u itself in the products and the rho(A(u))
    penalty on (the settings without which it diverged); the additive model has neither."""
    for overrides, weight in (([], 0.0), (["model.mixed=sep_ux"], 10.0)):
        cfg = compose_config(overrides)
        validate(cfg)
        net = instantiate(estimator_node(cfg.model), _convert_="all")
        assert net.stability_weight == weight
        if weight:
            assert net.mixed_inputs == 2 and net.Kxu.shape == (net.nl, 2 * net.nl)
    assert DeepKoopman(3, 2, mixed="sep_ux", stability_weight=0.0).stability_weight == 0.0


def test_program_keys_are_validated(tiny):
    with pytest.raises(ConfigError, match="program.stability_margin"):
        validate(compose_config([*tiny, "program.stability_margin=1.5"]))
    with pytest.raises(ValueError, match="model.mixed_inputs"):
        DeepKoopman(3, 2, n_lift_u=3, mixed="sep_ux", mixed_inputs=9)


@pytest.mark.slow
def test_tiny_pipeline_with_sep_ux_logs_stability_and_consistency(tiny, store, tmp_path):
    err = run_job(
        compose_config(
            [*tiny, "model.mixed=sep_ux", "model.mixed_inputs=2", "tracking.log_model=false"]
        )
    )
    assert np.isfinite(err)
    client = mlflow.MlflowClient(store)
    (run,) = client.search_runs([client.get_experiment_by_name("ssprog").experiment_id])
    m = run.data.metrics
    assert run.info.status == "FINISHED" and run.data.params["model.mixed"] == "sep_ux"
    assert m["spectral_radius_at_u_star"] <= 1 - 0.01 + 1e-8
    assert m["stability_constraint_slack"] >= -1e-8 and np.isfinite(m["relift_gap"])
    path = mlflow.artifacts.download_artifacts(
        run_id=run.info.run_id,
        artifact_path="programming.json",
        tracking_uri=store,
        dst_path=str(tmp_path),
    )
    with open(path) as fh:
        prog = json.load(fh)
    assert prog["status"] == "ok" and "spectral_radius_at_u_star" in prog
    assert all("relift_gap" in s for s in prog["starts"])
