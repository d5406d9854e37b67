"""``system.steady_state=root``: a short simulation, then batched Newton on f(x, u) = 0 (on the
conservation class), gives the steady states the long simulation gives, refuses a saddle the
trajectory creeps along, and finds the same true optimum."""

from __future__ import annotations

import numpy as np
import pytest

from ssprog.equilibria import newton_roots
from ssprog.programming.objectives import TargetState
from ssprog.simulate import simulate_to_steady_state
from ssprog.systems.base import System
from ssprog.systems.combinatorial_promoter import CombinatorialPromoter
from ssprog.systems.iffl import IFFL
from ssprog.verification import input_grid, true_optimum, true_steady_state

PROMOTER_X0 = [1.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0]


class Toggle(System):
    """dx/dt = 4/(1+y^2) + u0 - x, dy/dt = 4/(1+x^2) + u1 - y: bistable at u = 0 with a
    saddle on the diagonal, reached from (0, 0) along its stable manifold."""

    name = "toggle"
    state_names = ("x", "y")
    input_names = ("u0", "u1")
    default_params = {"a": 4.0}

    def rhs(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return self.params["a"] / (1 + x[..., ::-1] ** 2) + u - x


def iffl(method: str = "simulate") -> IFFL:
    return IFFL(input_low=0.0, input_high=10.0, dt=0.2, x0=[0.0] * 5, steady_state=method)


def test_newton_roots_match_the_simulated_steady_states() -> None:
    s = iffl()
    grid = input_grid(s.input_bounds, 11)
    sim = simulate_to_steady_state(s, s.x0, grid, tol=1e-11, max_time=2000.0)
    short = simulate_to_steady_state(s, s.x0, grid, tol=1e-11, max_time=2.0)
    roots = newton_roots(s, grid, short.x, tol=1e-12)
    assert sim.reached.all() and roots.converged.all()
    np.testing.assert_allclose(roots.x, sim.x, rtol=0, atol=1e-8 * np.abs(sim.x).max())


def test_root_mode_on_the_promoter_class_agrees_with_simulation() -> None:
    kw = dict(input_low=0.01, input_high=1.0, dt=25.0, max_step=0.1, x0=PROMOTER_X0)
    sim, root = (CombinatorialPromoter(**kw, steady_state=m) for m in ("simulate", "root"))
    grid = np.array([[0.01, 0.01], [0.3, 1.0], [1.0, 0.5]])
    a = true_steady_state(sim, grid, sim.x0, tol=1e-9, max_time=200.0)
    b = true_steady_state(root, grid, root.x0, tol=1e-9, max_time=200.0)
    assert a.stable.all() and b.stable.all()
    C = root.conservation_laws()
    np.testing.assert_allclose(b.x @ C.T, np.tile(C @ root.x0, (len(grid), 1)), atol=1e-10)
    np.testing.assert_allclose(b.x, a.x, rtol=0, atol=1e-5)


def test_root_mode_refuses_the_saddle_and_keeps_the_stable_states() -> None:
    t = Toggle(input_low=0.0, input_high=2.0, dt=0.1, x0=[0.0, 0.0], steady_state="root")
    u = np.zeros((3, 2))
    starts = np.array([[0.0, 0.0], [0.0, 5.0], [5.0, 0.0]])
    r = true_steady_state(t, u, t.x0, starts=starts)
    assert r.reached.all()
    assert r.stable.tolist() == [False, True, True]
    np.testing.assert_allclose(r.x[0], [1.3787967] * 2, atol=1e-5)  # x = 4 / (1 + x^2)
    assert r.x[1, 1] > 3 > r.x[1, 0] and r.x[2, 0] > 3 > r.x[2, 1]


def test_root_mode_finds_the_same_true_optimum() -> None:
    a, b = (
        true_optimum(iffl(m), TargetState(3), iffl().x0, n_grid=6, n_refine=1)
        for m in ("simulate", "root")
    )
    np.testing.assert_allclose(b.u, a.u, atol=1e-4)
    assert b.value == pytest.approx(a.value, rel=1e-7)


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"steady_state": "newton"}, "system.steady_state"),
        ({"settle_time": -1.0}, "system.settle_time"),
    ],
)
def test_bad_steady_state_settings_name_their_key(kwargs: dict, key: str) -> None:
    with pytest.raises(ValueError, match=key):
        IFFL(input_low=0.0, input_high=10.0, dt=0.2, **kwargs)
