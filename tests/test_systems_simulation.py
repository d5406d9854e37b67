"""The IFFL system and the RK4 integrator."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ssprog.simulate import rk4, simulate_to_steady_state
from ssprog.systems import IFFL


@pytest.fixture
def iffl():
    return IFFL(input_low=0.0, input_high=10.0, dt=0.2)


def test_iffl_dimensions_names_and_defaults(iffl):
    assert (iffl.n_states, iffl.n_inputs) == (5, 2)
    assert iffl.state_names == ("x0", "x1", "x2", "x3", "x4")
    assert iffl.params["Kd4"] == 5.0 and iffl.params["delta0"] == 0.5
    assert iffl.input_bounds == [(0.0, 10.0), (0.0, 10.0)]


def test_iffl_rhs_matches_the_paper_equations(iffl):
    x, u = np.array([1.0, 2.0, 3.0, 4.0, 5.0]), np.array([6.0, 7.0])
    p = iffl.params
    expected = [
        p["k0"] * 6 / (1 + 7 / p["Kd4"]) - p["delta0"] * 1,
        p["k1"] * 7 / (1 + 1 / p["Kd1"]) - p["delta1"] * 2,
        p["k2"] * 2 + p["k3"] * 6 - p["delta2"] * 3,
        p["k4"] * 7 / (1 + 3 / p["Kd2"]) - p["delta3"] * 4,
        p["k5"] * 6 / (1 + 4 / p["Kd3"]) - p["delta4"] * 5,
    ]
    np.testing.assert_allclose(iffl.rhs(x, u), expected)
    batch = iffl.rhs(np.tile(x, (3, 4, 1)), np.tile(u, (3, 4, 1)))
    assert batch.shape == (3, 4, 5)


def test_unknown_parameter_and_bad_box_are_named():
    with pytest.raises(ValueError, match="system.params.k9"):
        IFFL(params={"k9": 1.0})
    with pytest.raises(ValueError, match=r"system.input_low\[1\]"):
        IFFL(input_low=[0, 5], input_high=[10, 1])
    with pytest.raises(ValueError, match="system.dt"):
        IFFL(dt=0.0)


def test_state_index_by_name_and_number(iffl):
    assert iffl.state_index("x3") == 3 and iffl.state_index(4) == 4 and iffl.state_index("2") == 2
    for bad in ("x7", 5, -1, "foo"):
        with pytest.raises(ValueError, match="unknown target state"):
            iffl.state_index(bad)


@pytest.mark.parametrize("substeps", [1, 2])
def test_rk4_agrees_with_solve_ivp(iffl, substeps):
    """Dataset-style draws; with 2 sub-steps (the dataset default) the largest deviation over
    whole trajectories stays below 1e-4 of the trajectory's scale."""
    rng = np.random.default_rng(3)
    x0, u = rng.uniform(0, 10, (20, 5)), rng.uniform(0, 10, (20, 2))
    ours = rk4(iffl, x0, u, n_steps=99, substeps=substeps)
    t = np.arange(100) * iffl.dt
    worst = 0.0
    for i in range(20):
        ref = solve_ivp(
            lambda _t, x, ui=u[i]: iffl.rhs(x, ui),
            (0, t[-1]),
            x0[i],
            t_eval=t,
            rtol=1e-8,
            atol=1e-10,
        ).y.T
        worst = max(worst, np.abs(ours[i] - ref).max() / np.abs(ref).max())
    assert worst < (1e-4 if substeps == 2 else 1e-3)


def test_rk4_time_varying_input_and_substeps(iffl):
    x0 = np.ones((2, 5))

    def ramp(t):
        return np.array([[10 * (1 - np.exp(-t)), 5.0], [2.0, 10 * t / (1 + t)]])

    coarse = rk4(iffl, x0, ramp, 50, substeps=1)
    fine = rk4(iffl, x0, ramp, 50, substeps=4)
    ref = solve_ivp(
        lambda t, x: iffl.rhs(x, ramp(t)[0]),
        (0, 10),
        x0[0],
        t_eval=np.arange(51) * 0.2,
        rtol=1e-10,
        atol=1e-12,
    ).y.T
    assert np.abs(fine[0] - ref).max() < np.abs(coarse[0] - ref).max()
    np.testing.assert_allclose(fine[0], ref, rtol=1e-5, atol=1e-7)
    zoh = rk4(iffl, x0, np.tile([[[3.0, 4.0]]], (2, 50, 1)), 50)
    const = rk4(iffl, x0, np.array([3.0, 4.0]), 50)
    np.testing.assert_allclose(zoh, const)


def test_steady_state_matches_closed_form(iffl):
    u = np.array([[10.0, 2.0], [3.0, 4.0]])
    res = simulate_to_steady_state(iffl, np.zeros(5), u, tol=1e-10)
    assert res.reached.all() and res.physical.all()
    p = iffl.params
    x0 = p["k0"] * u[:, 0] / (1 + u[:, 1] / p["Kd4"]) / p["delta0"]
    x1 = p["k1"] * u[:, 1] / (1 + x0 / p["Kd1"]) / p["delta1"]
    x2 = (p["k2"] * x1 + p["k3"] * u[:, 0]) / p["delta2"]
    x3 = p["k4"] * u[:, 1] / (1 + x2 / p["Kd2"]) / p["delta3"]
    x4 = p["k5"] * u[:, 0] / (1 + x3 / p["Kd3"]) / p["delta4"]
    np.testing.assert_allclose(res.x, np.stack([x0, x1, x2, x3, x4], 1), rtol=1e-7)
