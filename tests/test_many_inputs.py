"""Three or more inputs (issue 20): Sobol designs for the multistart and the true optimum, the
implicit-function gradient of the true steady state, the 4-inducer circuit, and the grid
kept as the default for m <= 2."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import compose_config
from hydra.utils import instantiate
from scipy.optimize import minimize

from ssprog.config.errors import ConfigError
from ssprog.config.validate import _check_program as check_program
from ssprog.config.validate import build_objective, validate
from ssprog.equilibria import class_spectrum, solve_on_class, steady_state_sensitivity
from ssprog.programming.objectives import TargetState
from ssprog.programming.sampling import Sampling, grid_points, resolve_design, sobol_points
from ssprog.programming.solve import start_points
from ssprog.stages.program import ProgramSettings
from ssprog.stages.verify import VerifySettings
from ssprog.systems.dual_iffl import DualIFFL
from ssprog.verification import input_grid, true_optimum

BOX4 = [(0.0, 10.0), (1.0, 2.0), (-3.0, 3.0), (5.0, 5.5)]


def test_sobol_points_are_reproducible_per_seed_inside_the_box_and_a_power_of_two():
    a, b, c = (sobol_points(BOX4, 256, seed) for seed in (7, 7, 8))
    lo, hi = np.array(BOX4).T
    assert a.shape == (256, 4) and np.array_equal(a, b) and not np.allclose(a, c)
    assert np.all((a >= lo) & (a <= hi))
    # space-filling: every quarter of every axis holds a quarter of the points
    quarter = np.floor((a - lo) / (hi - lo) * 4).clip(0, 3)
    assert all(np.array_equal(np.bincount(q.astype(int), minlength=4), [64] * 4) for q in quarter.T)
    with pytest.raises(ValueError, match="power of two"):
        sobol_points(BOX4, 1000, 0)


def test_sobol_starts_are_reproducible_per_seed_and_inside_the_box():
    def loss(U):
        return np.sum((U - 0.3) ** 2, axis=1)

    box = BOX4[:3]
    starts = [start_points(box, loss, 11, 3, sampling=Sampling("auto", 64, s)) for s in (1, 1, 2)]
    lo, hi = np.array(box).T
    assert np.array_equal(starts[0], starts[1]) and not np.array_equal(starts[0], starts[2])
    assert np.all((starts[0] >= lo) & (starts[0] <= hi))
    assert len(starts[0]) == 2**3 + 1 + 3  # corners, centre, the 3 best Sobol points
    best = sobol_points(box, 64, 1)[np.argsort(loss(sobol_points(box, 64, 1)))[:3]]
    assert all(any(np.allclose(p, s) for s in starts[0]) for p in best)


def test_default_two_input_path_still_uses_the_grid():
    cfg = compose_config([])  # the default IFFL job
    system = instantiate(cfg.system)
    ps = ProgramSettings.from_mapping(cfg.program, cfg.seed)
    vs = VerifySettings.from_mapping(cfg.program.verify)
    assert resolve_design(ps.starts, 2) == resolve_design(vs.design, 2) == "grid"
    box = system.input_bounds

    def loss(U):
        return (U[:, 0] - 2.3) ** 2 + np.sin(U[:, 1])

    # the old starts: the 4 corners, the centre and the 3 best of the 11^2 grid
    axes = [np.linspace(lo, hi, 11) for lo, hi in box]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 2)
    old = [*[np.array([a, b]) for a in box[0] for b in box[1]], np.mean(box, axis=1)]
    old = np.unique(np.round(np.array(old + list(grid[np.argsort(loss(grid))[:3]])), 12), axis=0)
    assert np.array_equal(start_points(box, loss, 11, 3, sampling=ps.sampling), old)
    objective = build_objective(cfg.program, system)
    opt = true_optimum(system, objective, system.x0, n_grid=5, n_refine=0, design=vs.design)
    assert np.array_equal(opt.grid_u, input_grid(box, 5)) and np.array_equal(
        input_grid(box, 5), grid_points(box, 5)
    )
    four = compose_config(["experiment=dual_iffl"])
    assert resolve_design(four.program.starts, 4) == resolve_design(four.program.verify.design, 4)
    assert resolve_design(four.program.starts, 4) == "sobol"


@pytest.mark.parametrize("preset", [[], ["experiment=promoter"]], ids=["iffl", "promoter"])
def test_implicit_function_gradient_matches_finite_differences(preset):
    s = instantiate(compose_config(preset).system)
    u = s.input_low + np.array([0.35, 0.6]) * (s.input_high - s.input_low)
    C = s.conservation_laws()
    totals = None if C is None else C @ s.x0
    x = solve_on_class(s, u, s.x0, totals)  # an attracting equilibrium on the class of x0
    assert np.abs(s.rhs(x, u)).max() < 1e-12 and class_spectrum(s, x, u).real.max() < 0
    S = steady_state_sensitivity(s, x, u)
    h = 1e-5 * (s.input_high - s.input_low)
    fd = np.column_stack(
        [
            (solve_on_class(s, u + dh, x, totals) - solve_on_class(s, u - dh, x, totals))
            / (2 * dh[j])
            for j, dh in enumerate(np.diag(h))
        ]
    )
    assert S.shape == (s.n_states, 2)
    np.testing.assert_allclose(S, fd, atol=1e-6 * np.abs(fd).max())
    if C is not None:  # the totals do not move with u
        np.testing.assert_allclose(C @ S, 0, atol=1e-9)


def _closed_form(system: DualIFFL, u: np.ndarray) -> np.ndarray:
    """The circuit's steady state by back substitution (it is feed-forward)."""
    p, u = system.params, np.array(system.inducers(np.asarray(u, float)))
    out = []
    for a, b, sfx in ((u[0], u[1], ""), (u[2], u[3], "b")):
        y0 = p["k0" + sfx] * a / (1 + b / p["Kd4" + sfx]) / p["delta0"]
        y1 = p["k1" + sfx] * b / (1 + y0 / p["Kd1" + sfx]) / p["delta1"]
        y2 = (p["k2" + sfx] * y1 + p["k3" + sfx] * a) / p["delta2"]
        y3 = p["k4" + sfx] * b / (1 + y2 / p["Kd2" + sfx]) / p["delta3"]
        out += [y0, y1, y2, y3]
    drive = out[3] / (p["Kr"] + out[3]) + out[7] / (p["Kr"] + out[7])
    out.append(p["kr"] * drive / (1 + (out[2] + out[6]) / p["Kb"]) / p["delta_r"])
    return np.array(out)


def test_sobol_true_optimum_at_four_inputs_matches_a_closed_form_reference():
    m = 4
    system = DualIFFL(input_low=0.0, input_high=10.0, dt=0.2, x0=np.zeros(9))
    objective = TargetState(8)
    box = system.input_bounds
    # reference: the closed-form steady state (checked against rhs = 0), maximised from many
    # starts by L-BFGS-B
    starts = np.random.default_rng(0).uniform(0, 10, (12, m))
    assert np.abs(system.rhs(_closed_form(system, starts[0]), starts[0])).max() < 1e-12
    ref = min(
        (minimize(lambda u: -_closed_form(system, u)[8], u0, bounds=box, method="L-BFGS-B")
         for u0 in starts),
        key=lambda r: r.fun,
    )  # fmt: skip
    opt = true_optimum(system, objective, system.x0, n_refine=2, design="auto", n_sobol=256)
    assert opt.grid_u.shape == (256, m)  # the Sobol design, not a 41^m grid
    assert abs(opt.value + ref.fun) <= 1e-7 * abs(ref.fun)
    np.testing.assert_allclose(opt.u, ref.x, atol=1e-3)
    assert opt.value >= objective.value(opt.grid_x[opt.grid_ok]).max()


def test_bad_design_keys_are_named():
    with pytest.raises(ConfigError, match="program.starts: must be one of auto, grid, sobol"):
        validate(compose_config(["program.starts=lhs"]))  # through validate, before any work
    for extra, text in (
        (["program.verify.design=dense"], "program.verify.design: must be one of"),
        (["program.n_sobol=1000"], "program.n_sobol: must be a power of two"),
        (["program.verify.n_sobol=3"], "program.verify.n_sobol: must be a power of two"),
    ):
        with pytest.raises(ConfigError, match=text):
            check_program(compose_config(extra))
