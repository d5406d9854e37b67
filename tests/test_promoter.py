"""The combinatorial promoter: conservation, steady states of the corrected and printed forms,
ramp-input data, Koopman steady states on a conservation class, and a pipeline run."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import mlflow
import numpy as np
import pytest
import torch
from conftest import compose_config

from ssprog.comparison import job_model, program_target
from ssprog.data.generators import ramp_inputs
from ssprog.data.trajectories import Standardizer
from ssprog.equilibria import class_spectrum
from ssprog.models.koopman import KoopmanModel
from ssprog.pipeline import run_job
from ssprog.programming.conservation import ClassSteadyStateMap
from ssprog.programming.steady_state import AssumptionViolation, SteadyStateMap
from ssprog.simulate import rk4
from ssprog.systems.combinatorial_promoter import (
    CombinatorialPromoter,
    CombinatorialPromoterPrinted,
)
from ssprog.verification import NoSteadyState, steady_state_or_raise, true_steady_state

BOX = {"input_low": [0.01, 0.01], "input_high": [1.0, 1.0], "dt": 5.0, "max_step": 0.1}
X0 = np.array([1.0, 1.0, 0, 0, 1.0, 0, 0, 0, 1.0, 0, 0])
U_TEST = np.array([[0.01, 0.01], [1.0, 1.0], [0.3, 0.8], [0.9, 0.05]])
PROMOTER_TINY = [
    "experiment=promoter",
    "dataset.generator.n_trajectories=10",
    "dataset.generator.n_steps=25",
    "dataset.n_val=2",
    "dataset.n_test=2",
    "model.n_lift_x=4",
    "model.n_lift_u=2",
    "model.width=16",
    "model.depth=1",
    "model.horizon=5",
    "trainer=tiny",
    "program.n_grid=3",
    "program.verify.true_grid=3",
    "program.verify.n_refine=0",
    "program.verify.n_random=2",
    "program.verify.max_time=50",
    "system.dt=5.0",  # dt 5: fewer RK4 sub-steps than the preset
    "tracking.log_model=false",
    "torch_threads=1",
    "model.rest_tol=0.05",  # 25 samples at dt 5 do not reach the preset's 1e-6 rest test
]


@pytest.mark.parametrize("cls", [CombinatorialPromoter, CombinatorialPromoterPrinted])
def test_conservation_laws_hold_along_trajectories(cls):
    system = cls(**BOX)
    C = system.conservation_laws()
    rng = np.random.default_rng(0)
    x0 = rng.uniform(0, 2, size=(6, 11))
    assert np.abs(system.rhs(x0, rng.uniform(0.01, 1, (6, 2))) @ C.T).max() < 1e-12
    # x0 in [0, 0.5]: RNAP total <= 1 keeps x9 <= k8f / delta, so the printed x10 stays >= 0
    data = ramp_inputs(system, 6, 40, 0.0, 0.5, tau_low=20, tau_high=200, seed=1)
    totals = data.X @ C.T
    assert np.abs(totals - totals[:, :1]).max() < 1e-9
    assert np.ptp(totals[:, 0], axis=0).min() > 0.1  # the classes differ between trajectories


def test_ramp_inputs_are_monotone_continuous_and_inside_the_box():
    system = CombinatorialPromoter(**BOX)
    data = ramp_inputs(system, 5, 30, 0.0, 1.0, tau_low=10, tau_high=100, seed=3)
    assert data.X.shape == (5, 30, 11) and data.U.shape == (5, 29, 2)
    assert np.all(np.diff(data.U, axis=1) >= 0)
    assert np.all((data.U > 0.01) & (data.U < 1.0))
    assert np.all(np.diff(data.U, axis=1).max(axis=1) > 0)  # they do rise
    with pytest.raises(ValueError, match="tau_low"):
        ramp_inputs(system, 5, 30, tau_low=0.0)


def test_corrected_model_reaches_an_attracting_steady_state_on_its_class():
    system = CombinatorialPromoter(**BOX)
    res = true_steady_state(system, U_TEST, X0, tol=1e-9, max_time=50.0)
    assert res.reached.all() and res.physical.all()
    C = system.conservation_laws()
    for u, x in zip(U_TEST, res.x, strict=True):
        assert np.abs(system.rhs(x, u)).max() < 1e-9 * (1 + x.max())
        assert np.allclose(C @ x, C @ X0, atol=1e-9)
        assert class_spectrum(system, x, u).real.max() < 0  # hyperbolic, attracting
    # the trajectory from x0 really goes there (u = (1, 1): ~250 time units per e-fold)
    traj = rk4(system, X0[None], U_TEST[1:2], 200)[0]
    dist = np.linalg.norm(traj - res.x[1], axis=1)
    assert dist[-1] < dist[0] / 20 and np.all(np.diff(dist[100:]) < 0)


def test_printed_model_is_detected_as_not_reaching_a_steady_state():
    system = CombinatorialPromoterPrinted(**BOX)
    res = true_steady_state(system, U_TEST, X0, tol=1e-9, max_time=50.0)
    assert not res.reached.any()
    with pytest.raises(NoSteadyState, match="no steady state reached"):
        steady_state_or_raise(system, U_TEST[2], X0, tol=1e-9, max_time=50.0)
    late = rk4(system, X0[None], U_TEST[2:3], 120)[0]
    assert late[-1, 10] > late[60, 10] + 0.3  # x10 keeps growing (~0.002 per time unit)


def _conserving_linear_model() -> tuple[KoopmanModel, np.ndarray, np.ndarray]:
    """x+ = A x + B u with x0 + x1 conserved (A has an exact eigenvalue 1), identity lifts."""
    A = np.array([[0.7, 0.2, 0.0], [0.3, 0.8, 0.0], [0.1, 0.0, 0.5]])
    B = np.array([[0.05, 0.0], [-0.05, 0.0], [0.0, 0.4]])
    ku = np.hstack([B, np.zeros((3, 1))])  # the constant input observable
    lift_u = lambda v: torch.cat([v, torch.ones_like(v[..., :1])], -1)  # noqa: E731
    model = KoopmanModel(
        Kx=torch.as_tensor(A),
        Ku=torch.as_tensor(ku),
        lift_x=lambda z: z,
        lift_u=lift_u,
        x_scaler=Standardizer.identity(3),
        u_scaler=Standardizer.identity(2),
        n_states=3,
        n_inputs=2,
    )
    return model, np.array([[1.0, 1.0, 0.0]]), np.array([[0.6, 0.7, 0.8]])


def test_class_steady_state_of_a_conserving_model():
    model, C, x0 = _conserving_linear_model()
    with pytest.raises(AssumptionViolation, match="Assumption 2"):
        SteadyStateMap(model).check_assumptions()
    ss = ClassSteadyStateMap(model, C, x0[0])
    facts = ss.check_assumptions()
    assert facts["conservation_leak_Kx"] < 1e-12 and facts["class_spectral_radius"] < 1
    u = np.array([[0.5, 2.0], [3.0, 1.0]])
    pred = ss.numpy(u)
    x = np.repeat(x0, 2, 0)
    for _ in range(3000):  # iterate the model itself to its fixed point
        x = x @ model.Kx.numpy().T + u @ model.Ku.numpy()[:, :2].T
    assert np.allclose(pred, x, atol=1e-10)
    assert np.allclose(pred @ C.T, (x0 @ C.T).repeat(2, 0))
    ut = torch.tensor([0.5, 2.0], dtype=torch.float64, requires_grad=True)
    ss(ut)[2].backward()  # x2 = 0.2 x0 + 0.8 u1 and x0 = 0.4 (x0 + x1) + 0.1 u0
    assert torch.allclose(ut.grad, torch.tensor([0.02, 0.8], dtype=torch.float64))


def test_class_steady_state_of_a_conserving_bilinear_model():
    """sep_ux: x+ = (A + u0 B0) x + B u keeps x0 + x1; solved on the class = iterated."""
    model, C, x0 = _conserving_linear_model()
    B0 = np.array([[-0.1, 0.05, 0.0], [0.1, -0.05, 0.0], [0.0, 0.0, 0.2]])
    kxu = np.hstack([B0, np.zeros((3, 6))])  # u-major blocks: u0, u1, constant
    bil = KoopmanModel(
        Kx=model.Kx,
        Ku=model.Ku,
        Kxu=torch.as_tensor(kxu),
        mixed="sep_ux",
        lift_x=model.lift_x,
        lift_u=model.lift_u,
        x_scaler=model.x_scaler,
        u_scaler=model.u_scaler,
        n_states=3,
        n_inputs=2,
    )
    ss = ClassSteadyStateMap(bil, C, x0[0])
    assert ss.check_assumptions()["conservation_leak_Kx"] < 1e-12
    u = np.array([[0.5, 2.0], [1.5, 1.0]])
    pred = ss.numpy(u)
    x = np.repeat(x0, 2, 0)
    A, ku = bil.Kx.numpy(), bil.Ku.numpy()[:, :2]
    for _ in range(3000):
        x = np.einsum("bij,bj->bi", A + u[:, :1, None] * B0, x) + u @ ku.T
    assert np.allclose(pred, x, atol=1e-10)
    rho = ss.class_spectral_radius(torch.as_tensor(u)).numpy()
    assert np.all(rho < 1) and not np.allclose(rho[0], rho[1])  # depends on u
    (g,) = ss.constraints(0.01)
    assert np.allclose(g(torch.as_tensor(u[0])).numpy(), 0.99 - rho[0])
    assert ClassSteadyStateMap(model, C, x0[0]).constraints(0.01) == []
    ut = torch.tensor([0.5, 2.0], dtype=torch.float64, requires_grad=True)
    ss(ut)[2].backward()  # differentiable through A(u)
    eps = 1e-6
    fd = (ss.numpy(np.array([[0.5 + eps, 2.0]]))[0, 2] - pred[0, 2]) / eps
    assert abs(ut.grad[0].item() - fd) < 1e-4


@pytest.mark.slow
def test_tiny_pipeline_on_the_printed_model_fails_with_no_steady_state(store):
    cfg = compose_config(
        [*PROMOTER_TINY, "system=combinatorial_promoter_printed", f"tracking.tracking_uri={store}"]
    )
    with pytest.raises(NoSteadyState, match="no steady state reached"):
        run_job(cfg)
    client = mlflow.MlflowClient(store)
    (run,) = client.search_runs([client.get_experiment_by_name("ssprog").experiment_id])
    assert run.info.status == "FAILED"
    assert "no steady state reached" in run.data.tags["error"]
    assert "regret" not in run.data.metrics


@pytest.mark.slow
@pytest.mark.parametrize("loop", ["lightning", "plain"])
def test_tiny_pipeline_on_the_corrected_model_reports_a_regret(store, tmp_path, caplog, loop):
    """Also in the plain loop, which takes the preset's conserve and rest_weight terms."""
    cfg = compose_config([*PROMOTER_TINY, f"tracking.tracking_uri={store}", f"trainer.loop={loop}"])
    with caplog.at_level(logging.INFO, logger="ssprog"):
        run_job(cfg)
    if loop == "plain":  # trained in the plain loop, not handed back to Lightning
        assert "trained by Lightning" not in caplog.text
    client = mlflow.MlflowClient(store)
    (run,) = client.search_runs([client.get_experiment_by_name("ssprog").experiment_id])
    assert run.info.status == "FINISHED"
    m = run.data.metrics
    assert np.isfinite(m["regret"]) and m["regret"] >= -1e-6
    assert m["Kx_class_spectral_radius"] < 1
    # the side-by-side experiments' "program + verify" is the pipeline's own (on the class)
    logged = json.loads(
        Path(
            client.download_artifacts(run.info.run_id, "programming.json", str(tmp_path))
        ).read_text()
    )
    again = program_target(cfg, job_model(store, run.info.run_id), "x6")
    assert again["u_star"] == logged["u_star"]
    assert again["regret"] == logged["regret"] == m["regret"]


def test_on_class_initial_states_carry_the_totals_of_x0():
    """on_class draws keep the non-pivot species' draws and solve one species per law from the
    totals of system.x0; a box whose other species exceed a total is refused, naming the key."""
    system = CombinatorialPromoter(**BOX, x0=[1.0, 1.0, 0, 0, 1.0, 0, 0, 0, 1.0, 0, 0])
    low = [0.5, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0]
    high = [1.5, 20.0, 0.2, 0.2, 1.5, 0.2, 0.2, 0.2, 1.5, 0.2, 0.2]
    kw = dict(n_trajectories=50, n_steps=2, x0_low=low, x0_high=high, seed=3)
    free, on = ramp_inputs(system, **kw).X[:, 0], ramp_inputs(system, on_class=True, **kw).X[:, 0]
    C = system.conservation_laws()
    assert np.allclose(on @ C.T, C @ system.x0, atol=1e-12)
    assert np.all(on >= 0)
    assert np.ptp(free @ C.T, axis=0).min() > 0.3  # without it the totals spread widely
    moved = np.flatnonzero(np.any(on != free, axis=0))
    assert [system.state_names[i] for i in moved] == ["x0", "x4", "x8"]  # the free species
    with pytest.raises(ValueError, match="dataset.generator.on_class: .* would be negative"):
        ramp_inputs(system, on_class=True, **{**kw, "x0_high": [1.5, 20.0, *[0.6] * 9]})


@pytest.mark.parametrize("scale", ["linear", "log"])
def test_ramp_start_and_scale_options_shape_the_input_distribution(scale):
    """start=low ramps rise from the box's lower bound to one draw (end values spread over the
    box); the default rises between two draws (ends skewed high); start=below ends where low
    does but starts anywhere below. log draws cover low doses."""
    system = CombinatorialPromoter(**{**BOX, "dt": 50.0, "max_step": 1.0})
    kw = dict(
        n_trajectories=400,
        n_steps=3,
        x0_low=0.0,
        x0_high=1.0,
        tau_low=1.0,
        tau_high=2.0,
        seed=0,
        input_scale=scale,
    )
    low = ramp_inputs(system, start="low", **kw)
    rand = ramp_inputs(system, **kw)
    slow = ramp_inputs(system, start="low", **{**kw, "tau_low": 1e7, "tau_high": 1e7})
    assert np.allclose(slow.U, 0.01, atol=1e-5)  # tau >> window: the inputs stay at the start
    ends_low, ends_rand = low.U[:, -1], rand.U[:, -1]
    assert np.all((ends_low >= 0.01) & (ends_low <= 1.0))
    assert np.all(np.diff(low.U, axis=1) >= 0)
    assert (ends_low < 0.1).mean() > (3 if scale == "linear" else 1.5) * (ends_rand < 0.1).mean()
    if scale == "log":  # log-uniform draws: about a half below 0.1
        assert 0.35 < (ends_low < 0.1).mean() < 0.65
    # below: the same end draws as start=low, but each ramp starts between input_low and them
    below = ramp_inputs(system, start="below", **kw)
    starts = ramp_inputs(system, start="below", **{**kw, "tau_low": 1e7, "tau_high": 1e7}).U[:, 0]
    assert np.allclose(below.U[:, -1], ends_low)
    assert np.all((starts >= 0.01 - 1e-9) & (starts <= below.U[:, -1] + 1e-9))
    frac = (
        np.log(starts / 0.01) / np.log(ends_low / 0.01)
        if scale == "log"
        else (starts - 0.01) / (ends_low - 0.01)
    )
    assert 0.4 < frac.mean() < 0.6 and frac.std() > 0.2  # uniform below the end, not all low
    with pytest.raises(ValueError, match="dataset.generator.start"):
        ramp_inputs(system, start="middle", **kw)
