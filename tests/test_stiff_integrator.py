"""The stiff path (`ssprog.simulate.stiff`, ``system.integrator=bdf|radau``) against exact and
tight references, under constant, zero-order-hold and callable inputs; RK4 stays the default."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import compose_config
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from ssprog.config.validate import ConfigError, validate
from ssprog.data.generators import ramp_inputs, step_inputs
from ssprog.simulate import rk4, simulate, stiff
from ssprog.systems import IFFL
from ssprog.systems.base import System
from ssprog.systems.combinatorial_promoter import CombinatorialPromoter

PROMOTER_X0 = [1.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0]
TIGHT = 1e-5  # relative agreement the stiff path must reach


class StiffLinear(System):
    """dx/dt = A x + B u with eigenvalues -1 and -2000 (RK4 needs h < 1.4e-3)."""

    name = "stiff_linear"
    state_names = ("a", "b")
    input_names = ("u",)
    A = np.array([[-1.0, 1.0], [0.0, -2000.0]])
    B = np.array([[0.0], [2000.0]])

    def rhs(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return x @ self.A.T + u @ self.B.T


def exact_zoh(system: StiffLinear, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
    """The exact samples of the linear system under a zero-order-hold input (N, T, m)."""
    n, m = system.B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = system.A, system.B
    E = expm(M * system.dt)
    out = [x0]
    for k in range(U.shape[1]):
        out.append(out[-1] @ E[:n, :n].T + U[:, k] @ E[:n, n:].T)
    return np.stack(out, axis=1)


def rel_per_state(a: np.ndarray, ref: np.ndarray) -> float:
    """Largest difference per state over that state's largest magnitude."""
    scale = np.maximum(np.abs(ref).max(axis=(0, 1)), 1e-12)
    return float((np.abs(a - ref).max(axis=(0, 1)) / scale).max())


def reference(system: System, x0: np.ndarray, u, n_steps: int) -> np.ndarray:
    """Each trajectory alone with solve_ivp LSODA at rtol 1e-10 (u: (N, m) or u(t) -> (N, m))."""
    t_eval = np.arange(n_steps + 1) * system.dt
    out = []
    for i, xi in enumerate(x0):

        def f(t, x, i=i):
            return system.rhs(x, (u(t) if callable(u) else u)[i])

        def jac(t, x, i=i):
            return system.jacobian(x, (u(t) if callable(u) else u)[i])

        sol = solve_ivp(f, (0, t_eval[-1]), xi, "LSODA", t_eval, rtol=1e-10, atol=1e-12, jac=jac)
        out.append(sol.y.T)
    return np.stack(out)


def test_finite_difference_jacobian_is_the_matrix_of_a_linear_system():
    system = StiffLinear(dt=0.5)
    x = np.random.default_rng(0).normal(size=(3, 4, 2))
    J = system.jacobian(x, np.ones((3, 4, 1)))
    assert J.shape == (3, 4, 2, 2)
    np.testing.assert_allclose(J, np.broadcast_to(system.A, J.shape), rtol=1e-8, atol=1e-6)


def test_jacobian_of_the_promoter_matches_a_directional_derivative():
    system = CombinatorialPromoter(input_low=0.01, dt=25.0)
    rng = np.random.default_rng(1)
    x, u, v = rng.uniform(0, 1, (5, 11)), rng.uniform(0, 1, (5, 2)), rng.normal(size=(5, 11))
    eps = 1e-6  # mass action is quadratic: central differences are exact up to rounding
    fd = (system.rhs(x + eps * v, u) - system.rhs(x - eps * v, u)) / (2 * eps)
    np.testing.assert_allclose(np.einsum("bij,bj->bi", system.jacobian(x, u), v), fd, atol=1e-8)


@pytest.mark.parametrize("method", ["bdf", "radau"])
def test_zero_order_hold_intervals_each_get_their_own_input(method):
    system = StiffLinear(dt=0.5)
    rng = np.random.default_rng(2)
    x0, U = rng.uniform(0, 1, (4, 2)), rng.uniform(0, 1, (4, 12, 1))
    U[:, 3:6] = U[:, 3:4]  # held over several intervals: one solve for those
    exact = exact_zoh(system, x0, U)
    assert rel_per_state(stiff(system, x0, U, 12, method=method), exact) < TIGHT
    # a constant input (N, m) is the sequence that never changes
    const = stiff(system, x0, U[:, 0], 12, method=method)
    assert rel_per_state(const, exact_zoh(system, x0, np.repeat(U[:, :1], 12, 1))) < TIGHT


def test_zero_order_hold_matches_rk4_up_to_its_error():
    system = IFFL(input_low=0.0, input_high=10.0, dt=0.2)
    rng = np.random.default_rng(3)
    x0, U = rng.uniform(0, 10, (5, 5)), rng.uniform(0, 10, (5, 30, 2))
    fine = rk4(system, x0, U, 30, substeps=20)  # RK4 error ~1e-10 at h = 0.01
    assert rel_per_state(stiff(system, x0, U, 30), fine) < TIGHT


def test_promoter_under_a_ramp_matches_a_tight_reference():
    system = CombinatorialPromoter(input_low=0.01, dt=25.0, x0=PROMOTER_X0)
    rng = np.random.default_rng(4)
    x0 = rng.uniform(0, 1.5, (3, 11))
    lo, hi, tau = rng.uniform(0.01, 0.3, (3, 2)), rng.uniform(0.5, 1, (3, 2)), 50.0

    def u(t: float) -> np.ndarray:
        return lo + (hi - lo) * -np.expm1(-t / tau)

    ref = reference(system, x0, u, 4)
    for method in ("bdf", "radau"):
        assert rel_per_state(stiff(system, x0, u, 4, method=method), ref) < TIGHT, method
    assert rel_per_state(rk4(system, x0, u, 4, substeps=250), ref) < TIGHT


def test_simulate_follows_the_system_integrator_and_rk4_stays_the_default():
    box = {"input_low": 0.0, "input_high": 10.0, "dt": 0.2}
    x0, u = np.full((2, 5), 1.0), np.array([[1.0, 2.0], [5.0, 0.5]])
    assert IFFL(**box).integrator == "rk4"
    assert np.array_equal(
        simulate(IFFL(**box), x0, u, 10, substeps=2), rk4(IFFL(**box), x0, u, 10, substeps=2)
    )
    bdf = simulate(IFFL(**box, integrator="bdf"), x0, u, 10)
    assert rel_per_state(bdf, reference(IFFL(**box), x0, u, 10)) < TIGHT


@pytest.mark.parametrize("generator", [step_inputs, ramp_inputs])
def test_generators_simulate_with_the_system_integrator(generator):
    box = {"input_low": 0.0, "input_high": 10.0, "dt": 0.2}
    kw = {"n_trajectories": 4, "n_steps": 20, "x0_low": 0.0, "x0_high": 5.0, "seed": 0}
    if generator is ramp_inputs:
        kw.update(tau_low=0.5, tau_high=2.0, substeps=4)
    a = generator(IFFL(**box), **kw)
    b = generator(IFFL(**box, integrator="bdf"), **kw)
    np.testing.assert_array_equal(a.U, b.U)
    assert rel_per_state(b.X, a.X) < TIGHT


def test_unknown_integrator_is_refused_naming_the_key():
    with pytest.raises(ValueError, match="system.integrator: must be one of"):
        IFFL(integrator="euler")
    with pytest.raises(ConfigError, match="system.integrator: must be one of"):
        validate(compose_config(["system.integrator=euler"]))


@pytest.mark.parametrize(
    ("overrides", "integrator"),
    [([], "rk4"), (["system=combinatorial_promoter"], "bdf"), (["experiment=promoter"], "bdf")],
)
def test_rk4_stays_the_iffl_default_and_the_promoter_simulates_with_bdf(overrides, integrator):
    assert compose_config(overrides).system.integrator == integrator


@pytest.mark.parametrize("method", ["bdf", "radau"])
def test_no_trajectories_give_an_empty_result(method):
    system = IFFL(input_low=0.0, input_high=10.0)
    out = stiff(system, np.empty((0, 5)), np.empty((0, 2)), 3, method=method)
    assert out.shape == (0, 4, 5)
