"""Property tests (hypothesis) for the core numerics: RK4's order, DMDc's exactness on linear
systems, the fixed-point equation at every steady-state solution, and leak-free splits."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

from ssprog.data.batches import windows
from ssprog.data.trajectories import Standardizer, TrajectoryData, split_trajectories
from ssprog.models.dmdc import DMDc
from ssprog.models.koopman import KoopmanModel, mixed_features
from ssprog.programming.steady_state import NotConverged, SteadyStateMap
from ssprog.simulate import rk4
from ssprog.systems.base import System
from ssprog.systems.iffl import IFFL

SETTINGS = settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
seeds = st.integers(0, 2**32 - 1)


class Linear(System):
    """dx/dt = A x + B u."""

    state_names = ("a", "b", "c")
    input_names = ("u0", "u1")

    def __init__(self, A: np.ndarray, B: np.ndarray, dt: float) -> None:
        super().__init__(dt=dt)
        self.A, self.B = A, B

    def rhs(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return x @ self.A.T + u @ self.B.T


def _order(err_h: float, err_h2: float) -> float:
    return float(np.log2(err_h / err_h2))


# ---- RK4 is fourth order ---------------------------------------------------------------------


@SETTINGS
@given(seed=seeds, dt=st.floats(0.1, 0.4))
def test_rk4_is_fourth_order_on_a_linear_system(seed, dt):
    """Against the exact solution: halving the step divides the error by ~16."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(3, 3))
    A -= (np.abs(np.linalg.eigvals(A)).max() + 0.5) * np.eye(3)  # stable
    B, x0, u = rng.normal(size=(3, 2)), rng.normal(size=3), rng.normal(size=2)
    sys_, n = Linear(A, B, dt), 5
    T = n * dt
    exact = expm(A * T) @ x0 + np.linalg.solve(A, (expm(A * T) - np.eye(3)) @ B @ u)
    e1, e2 = (
        np.abs(rk4(sys_, x0[None], u[None], n, substeps=k)[0, -1] - exact).max() for k in (4, 8)
    )
    assert 3.6 < _order(e1, e2) < 4.4, (e1, e2)


@settings(max_examples=10, deadline=None)
@given(seed=seeds, dt=st.floats(0.1, 0.4))
def test_rk4_is_fourth_order_on_the_iffl(seed, dt):
    """The paper's nonlinear system (8 random states and inputs per example), against an
    8x finer RK4 solution. The order is that of the worst error over the batch, at 8 and 16
    substeps: a single trajectory whose h^4 error constant happens to be tiny shows its h^5
    term instead, and 4 substeps are not yet asymptotic (seen: 4.54 for one trajectory of
    eight; batch orders 3.54-4.16 at 4 / 8 substeps, 3.83-4.07 at 8 / 16, over 800 cases)."""
    rng = np.random.default_rng(seed)
    system = IFFL(input_low=[0, 0], input_high=[10, 10], dt=dt)
    x0, u = rng.uniform(0, 10, (8, 5)), rng.uniform(0, 10, (8, 2))
    ref = rk4(system, x0, u, 5, substeps=128)[:, -1]
    e1, e2 = (np.abs(rk4(system, x0, u, 5, substeps=k)[:, -1] - ref).max() for k in (8, 16))
    assert 3.6 < _order(e1, e2) < 4.4, (e1, e2)


# ---- DMDc is exact on linear systems -----------------------------------------------------------


@SETTINGS
@given(seed=seeds, n=st.integers(1, 5), m=st.integers(1, 3), affine=st.booleans())
def test_dmdc_is_exact_on_linear_systems(seed, n, m, affine):
    """x+ = A x + B u (+ c): DMDc recovers A, B (c) and predicts the trajectories exactly."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    A *= rng.uniform(0.1, 0.95) / np.abs(np.linalg.eigvals(A)).max()
    B, c = rng.normal(size=(n, m)), (rng.normal(size=n) if affine else np.zeros(n))
    N, T = 4, 3 * (n + m + 1)
    U = rng.uniform(-1, 1, (N, T, m))
    X = np.empty((N, T + 1, n))
    X[:, 0] = rng.uniform(-1, 1, (N, n))
    for k in range(T):
        X[:, k + 1] = X[:, k] @ A.T + U[:, k] @ B.T + c
    data = TrajectoryData(
        X, U, 1.0, tuple(f"x{i}" for i in range(n)), tuple(f"u{j}" for j in range(m))
    )
    est = DMDc(n, m, affine=affine)
    facts = est.fit(data)
    assert facts["fit_rel_residual"] < 1e-10
    tol = 1e-8 * (1 + np.abs(X).max())
    assert np.allclose(est.A.numpy(), A, atol=1e-7) and np.allclose(est.B.numpy(), B, atol=1e-7)
    assert np.allclose(est.c.numpy(), c, atol=1e-7)
    model = est.to_koopman(Standardizer.fit(X), Standardizer.fit(U))
    assert np.abs(model.predict(X[:, 0], U) - X).max() < tol


# ---- every steady-state solution satisfies psi = A psi + b ----------------------------------


def _random_model(seed: int, form: str) -> KoopmanModel:
    """A stable lifted model with state-inclusive lifts; mixed terms small (contractive)."""
    g = torch.Generator().manual_seed(seed)

    def rand(*shape, scale=1.0):
        return scale * torch.randn(*shape, generator=g, dtype=torch.float64)

    n, m, nl = 3, 2, 5
    Wx, Wu, Wxu = rand(n, nl - n), rand(m, 1), rand(n + m, 3)
    Kx = rand(nl, nl)
    Kx *= 0.7 / torch.linalg.eigvals(Kx).abs().max()
    n_u = m + 2
    n_xu = {"sep_ux": n_u * nl, "sep_xu": nl * n_u, "full": 3}.get(form)
    return KoopmanModel(
        Kx=Kx,
        Ku=rand(nl, n_u),
        lift_x=lambda z: torch.cat([z, torch.tanh(z @ Wx)], -1),
        lift_u=lambda v: torch.cat([v, torch.ones_like(v[..., :1]), torch.sin(v @ Wu)], -1),
        x_scaler=Standardizer(np.full(n, 2.0), np.full(n, 3.0)),
        u_scaler=Standardizer(np.full(m, 5.0), np.full(m, 2.0)),
        n_states=n,
        n_inputs=m,
        mixed=form,
        Kxu=None if n_xu is None else rand(nl, n_xu, scale=0.03),
        lift_xu=(lambda z, v: torch.tanh(torch.cat([z, v], -1) @ Wxu)) if form == "full" else None,
    )


def _mixed_at(model: KoopmanModel, psi: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """K_xu psi_xu at a lifted state psi, as each form defines its equilibrium."""
    if model.mixed == "none":
        return torch.zeros_like(psi)
    pu, z = model.lift_u(v), psi[..., : model.n_states]
    if model.mixed == "sep_ux":  # state-linear: the propagated lifted state
        feats = mixed_features("sep_ux", psi, pu)
    elif model.mixed == "sep_xu":  # on the re-lifted state psi_x(z_e)
        feats = mixed_features("sep_xu", model.lift_x(z), pu)
    else:
        feats = model.lift_xu(z, v)
    return feats @ model.Kxu.T


@pytest.mark.parametrize("form", ["none", "sep_ux", "sep_xu", "full"])
@settings(max_examples=20, deadline=None)
@given(seed=seeds, u=st.lists(st.floats(0.0, 10.0), min_size=2, max_size=2))
def test_steady_state_satisfies_the_fixed_point_equation(form, seed, u):
    model = _random_model(seed, form)
    ss = SteadyStateMap(model)
    u_t = torch.tensor(u, dtype=torch.float64)
    try:
        psi = ss.lifted(u_t)
    except NotConverged:  # an implicit map that is not a contraction here (rare for these
        assume(False)  # random models; Unsatisfiable if all are): non-convergence has its tests
    v = model.u_scaler.transform(u_t)
    rhs = psi @ model.Kx.T + _mixed_at(model, psi, v) + model.lift_u(v) @ model.Ku.T
    assert torch.isfinite(psi).all()
    assert (psi - rhs).abs().max() < 1e-9 * (1 + psi.abs().max())
    # and the physical steady state is the state part of psi, unscaled
    assert torch.allclose(ss(u_t), model.x_scaler.inverse(psi[: model.n_states]))


# ---- the trajectory split never leaks ----------------------------------------------------------


@SETTINGS
@given(n=st.integers(2, 300), frac_val=st.floats(0, 0.5), frac_test=st.floats(0, 0.5), seed=seeds)
def test_split_is_a_disjoint_cover_and_windows_stay_inside_train(n, frac_val, frac_test, seed):
    n_val, n_test = int(frac_val * (n - 1)), int(frac_test * (n - 1))
    if n - n_val - n_test < 1:
        n_test = n - 1 - n_val
    s = split_trajectories(n, n_val, n_test, seed=seed)
    parts = [set(s.train.tolist()), set(s.val.tolist()), set(s.test.tolist())]
    assert [len(p) for p in parts] == [n - n_val - n_test, n_val, n_test]
    assert not (parts[0] & parts[1] or parts[0] & parts[2] or parts[1] & parts[2])
    assert set().union(*parts) == set(range(n))
    # trajectory i carries its id in every sample: training windows hold train ids only
    T = 6
    X = np.broadcast_to(np.arange(n, dtype=float)[:, None, None], (n, T + 1, 1)).copy()
    data = TrajectoryData(X, np.zeros((n, T, 1)), 1.0, ("id",), ("u",))
    xs, _ = windows(data.subset(s.train), 3)
    assert set(np.unique(xs).astype(int).tolist()) == parts[0]
    assert set(np.unique(data.subset(s.test).X).astype(int).tolist()) == parts[2]
    # the same seed always gives the same split
    again = split_trajectories(n, n_val, n_test, seed=seed)
    assert np.array_equal(again.train, s.train) and np.array_equal(again.test, s.test)
