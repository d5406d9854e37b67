"""deepDMD loss, KoopmanModel prediction, and the steady-state program on known answers."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ssprog.data import Standardizer
from ssprog.models.deepdmd import DeepKoopman
from ssprog.models.koopman import KoopmanModel
from ssprog.programming import (
    AssumptionViolation,
    Ratio,
    SteadyStateMap,
    TargetState,
    check_assumption2,
    solve_program,
)


def linear_model(A, B, bias=None):
    """A KoopmanModel with identity lifting (a linear system x+ = A x + B u (+ c))."""
    A, B = np.asarray(A, float), np.asarray(B, float)
    n, m = B.shape
    Ku = B if bias is None else np.hstack([B, np.asarray(bias, float)[:, None]])

    def lift_u(v):
        return v if bias is None else torch.cat([v, torch.ones_like(v[..., :1])], -1)

    return KoopmanModel(
        Kx=torch.tensor(A),
        Ku=torch.tensor(Ku),
        lift_x=lambda z: z,
        lift_u=lift_u,
        x_scaler=Standardizer.identity(n),
        u_scaler=Standardizer.identity(m),
        n_states=n,
        n_inputs=m,
    )


def test_deepdmd_is_state_inclusive_and_loss_has_all_terms():
    torch.manual_seed(0)
    net = DeepKoopman(
        3,
        2,
        n_lift_x=4,
        n_lift_u=3,
        width=8,
        depth=1,
        horizon=5,
        multistep_weight=0.5,
        lambda1=1e-3,
        lambda2=1e-4,
    )
    z = torch.randn(7, 6, 3)
    v = torch.randn(7, 5, 2)
    assert torch.equal(net.psi_x(z)[..., :3], z) and net.psi_x(z).shape[-1] == 7
    assert torch.equal(net.psi_u(v)[..., :2], v) and torch.all(net.psi_u(v)[..., -1] == 1)
    terms = net.loss(z, v)
    psi = net.psi_x(z)
    one = (psi[:, 1:] - (psi[:, :-1] @ net.Kx.T + net.psi_u(v) @ net.Ku.T)).pow(2).mean()
    multi = (net.rollout(z[:, 0], v) - z[:, 1:]).pow(2).mean()
    norms = sum(torch.linalg.matrix_norm(k, ord=2) for k in (net.Kx, net.Ku))
    l1 = sum(p.abs().sum() for n, p in net.named_parameters() if n.startswith("phi"))
    torch.testing.assert_close(terms["one_step"], one)
    torch.testing.assert_close(terms["multistep"], multi)
    torch.testing.assert_close(terms["loss"], one + 0.5 * multi + 1e-3 * norms + 1e-4 * l1)
    terms["loss"].backward()
    assert net.Kx.grad is not None and net.phi_x[0].weight.grad is not None


def test_to_koopman_predict_matches_network_rollout():
    torch.manual_seed(1)
    net = DeepKoopman(3, 2, n_lift_x=4, n_lift_u=3, width=8, depth=1)
    xs = Standardizer(np.array([1.0, 2.0, 3.0]), np.array([2.0, 1.0, 0.5]))
    us = Standardizer(np.array([5.0, 5.0]), np.array([3.0, 3.0]))
    km = net.to_koopman(xs, us)
    x0, U = np.random.default_rng(0).uniform(0, 5, (4, 3)), np.full((4, 10, 2), 4.0)
    pred = km.predict(x0, U)
    with torch.no_grad():
        ref = net.rollout(
            torch.tensor(xs.transform(x0), dtype=torch.float32),
            torch.tensor(us.transform(U), dtype=torch.float32),
        ).numpy()
    np.testing.assert_allclose(pred[:, 1:], xs.inverse(ref), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(pred[:, 0], x0)


def test_steady_state_of_a_linear_system_is_exact():
    A = np.array([[0.5, 0.1], [0.0, 0.8]])
    B = np.array([[1.0, 0.0], [0.5, 1.0]])
    ss = SteadyStateMap(linear_model(A, B))
    u = np.array([2.0, -1.0])
    np.testing.assert_allclose(ss.numpy(u), np.linalg.solve(np.eye(2) - A, B @ u))
    assert ss.relift_gap(torch.tensor(u)) < 1e-12


def test_program_on_linear_system_returns_the_known_vertex():
    """Linear steady state: the optimum of a linear objective is a box vertex (the paper)."""
    A = np.array([[0.5, 0.1], [0.0, 0.8]])
    B = np.array([[1.0, -2.0], [0.5, 1.0]])
    G = np.linalg.solve(np.eye(2) - A, B)  # x_e = G u
    bounds = [(0.0, 1.0), (0.0, 3.0)]
    res = solve_program(SteadyStateMap(linear_model(A, B)), TargetState(0), bounds)
    corners = np.array([[a, b] for a in (0, 1) for b in (0, 3)])
    best = corners[np.argmax(corners @ G[0])]
    np.testing.assert_allclose(res.u_star, best, atol=1e-9)
    assert res.at_vertex
    assert res.j_pred == pytest.approx(float(G[0] @ best))


def test_program_finds_interior_optimum_with_exact_gradients():
    """x_e = [u0 - (u0 - 1.5)^2 ...]: a lifting with a quadratic input observable."""
    A = np.zeros((1, 1))
    model = KoopmanModel(
        Kx=torch.tensor(A),
        Ku=torch.tensor([[3.0, -1.0]]),
        lift_x=lambda z: z,
        lift_u=lambda v: torch.cat([v, v**2], -1),
        x_scaler=Standardizer.identity(1),
        u_scaler=Standardizer.identity(1),
        n_states=1,
        n_inputs=1,
    )
    res = solve_program(SteadyStateMap(model), TargetState(0), [(0.0, 10.0)])
    np.testing.assert_allclose(res.u_star, [1.5], atol=1e-6)  # max of 3u - u^2
    assert res.active_bounds == [] and res.j_pred == pytest.approx(2.25)
    res = solve_program(SteadyStateMap(model), Ratio(0, 0), [(0.5, 2.0)])  # ratio ~ 1
    assert res.j_pred == pytest.approx(1.0, rel=1e-5)


def test_assumption2_reports_and_refuses():
    facts = check_assumption2(np.diag([0.5, -0.9]))
    assert facts["spectral_radius"] == pytest.approx(0.9)
    assert facts["eig_closest_to_1_real"] == pytest.approx(0.5)
    with pytest.raises(AssumptionViolation, match="I - Kx is singular"):
        check_assumption2(np.diag([1.0, 0.5]))
    with pytest.raises(AssumptionViolation, match="unstable"):
        check_assumption2(np.diag([1.2, 0.5]))
