"""deepDMD training constraints: exact conserved totals (`model.conserve`), the rest-state
loss (`model.rest_weight`) and the spectral-radius penalty of the additive form."""

from __future__ import annotations

import mlflow
import numpy as np
import pytest
import torch
from conftest import compose_config
from test_promoter import PROMOTER_TINY

from ssprog.config.validate import ConfigError, validate
from ssprog.data.trajectories import Standardizer
from ssprog.models.deepdmd import DeepKoopman
from ssprog.pipeline import run_job
from ssprog.programming.conservation import conservation_facts
from ssprog.systems.combinatorial_promoter import CONSERVATION

STD = np.linspace(0.5, 3.0, 11)


def _model(mixed: str = "none", conserve: bool = True) -> DeepKoopman:
    torch.manual_seed(0)
    net = DeepKoopman(
        11,
        2,
        n_lift_x=6,
        n_lift_u=3,
        width=16,
        depth=1,
        mixed=mixed,
        mixed_inputs=2,
        conserve=conserve,
    ).double()
    with torch.no_grad():  # a non-trivial K_xu, as after training
        if net.Kxu is not None:
            net.Kxu.normal_(0, 0.05)
    if conserve:
        net.set_conserved(CONSERVATION * STD)
    return net


def _totals(z: torch.Tensor) -> torch.Tensor:
    return z @ torch.as_tensor(CONSERVATION * STD).T


@pytest.mark.parametrize("mixed", ["none", "sep_ux", "full"])
def test_rollouts_and_koopman_blocks_keep_the_totals(mixed):
    net = _model(mixed)
    z0 = torch.randn(4, 11, dtype=torch.float64)
    v = torch.randn(4, 30, 2, dtype=torch.float64)
    z = net.rollout(z0, v)
    assert torch.allclose(_totals(z), _totals(z0)[:, None].expand(-1, 30, -1), atol=1e-12)
    km = net.to_koopman(Standardizer(np.zeros(11), STD), Standardizer.identity(2))
    facts = conservation_facts(km, CONSERVATION)
    assert facts["conservation_leak_Kx"] < 1e-12 and facts["conservation_leak_Ku"] < 1e-12
    assert facts["conserved_eig_max_distance_to_1"] < 1e-9
    pred = km.predict(np.random.default_rng(0).uniform(0, 1, (3, 11)), np.full((3, 20, 2), 0.4))
    assert np.allclose(pred @ CONSERVATION.T, (pred[:, :1] @ CONSERVATION.T), atol=1e-10)
    if mixed == "sep_ux":  # the stability penalty sees only the dynamics off the totals
        A = net.transition(torch.randn(5, 2, dtype=torch.float64))
        assert torch.allclose(A @ net.conserved_projector, torch.zeros_like(A), atol=1e-12)


def test_an_unconstrained_model_leaks_the_totals():
    net = _model(conserve=False)
    km = net.to_koopman(Standardizer(np.zeros(11), STD), Standardizer.identity(2))
    assert conservation_facts(km, CONSERVATION)["conservation_leak_Kx"] > 1e-3


def test_a_conserving_model_without_its_rows_is_refused():
    net = DeepKoopman(11, 2, n_lift_x=4, n_lift_u=2, width=8, depth=1, conserve=True)
    with pytest.raises(RuntimeError, match="set_conserved"):
        net.loss(torch.zeros(2, 3, 11), torch.zeros(2, 2, 2))
    with pytest.raises(ValueError, match="conserved rows"):
        net.set_conserved(np.ones((3, 5)))
    with pytest.raises(ValueError, match="model.conserve is false"):
        DeepKoopman(11, 2, n_lift_x=4, n_lift_u=2).set_conserved(CONSERVATION)


def test_conserve_on_a_system_without_conservation_laws_names_the_key():
    with pytest.raises(ConfigError, match="model.conserve"):
        validate(compose_config(["model.conserve=true"]))


@pytest.mark.slow
def test_tiny_promoter_pipeline_with_a_conserving_model(store):
    cfg = compose_config([*PROMOTER_TINY, "model.conserve=true", f"tracking.tracking_uri={store}"])
    run_job(cfg)
    client = mlflow.MlflowClient(store)
    (run,) = client.search_runs([client.get_experiment_by_name("ssprog").experiment_id])
    assert run.info.status == "FINISHED"
    m = run.data.metrics
    assert m["Kx_conservation_leak_Kx"] < 1e-10 and m["Kx_conservation_leak_Ku"] < 1e-10
    assert np.isfinite(m["regret"])
    assert 1 <= m["n_rest_trajectories"] <= 6 and m["train_rest"] > 0  # the preset's rest loss


@pytest.mark.slow
def test_no_training_trajectory_at_rest_fails_the_run_naming_the_key(store):
    cfg = compose_config([*PROMOTER_TINY, "model.rest_tol=1e-9", f"tracking.tracking_uri={store}"])
    with pytest.raises(ValueError, match="model.rest_tol"):
        run_job(cfg)
    client = mlflow.MlflowClient(store)
    (run,) = client.search_runs([client.get_experiment_by_name("ssprog").experiment_id])
    assert run.info.status == "FAILED" and "model.rest_tol" in run.data.tags["error"]


def _linear_rest_data(n: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """Rest states of x+ = 0.5 x + B u (z_e = 2 B u) and their inputs."""
    v = np.random.default_rng(1).uniform(-1, 1, (n, 2))
    B = np.array([[1.0, 0.0], [0.5, -0.5], [0.0, 1.0]])
    return 2 * v @ B.T, v


@pytest.mark.parametrize("mixed", ["none", "sep_ux"])
def test_rest_loss_is_zero_at_the_true_steady_states_and_trains_them(mixed):
    z, v = _linear_rest_data()
    torch.manual_seed(0)
    net = DeepKoopman(
        3,
        2,
        n_lift_x=0,
        n_lift_u=0,
        input_constant=False,
        mixed=mixed,
        mixed_inputs=2,
        rest_weight=1.0,
    ).double()
    net.set_rest_states(z, v)
    with torch.no_grad():
        net.Kx.copy_(0.5 * torch.eye(3))
        net.Ku.copy_(torch.tensor([[1.0, 0.0], [0.5, -0.5], [0.0, 1.0]]))
    assert float(net.rest_loss()) < 1e-24
    with torch.no_grad():
        net.Ku.mul_(0.7)  # steady states now 0.7 of the data's
    before = float(net.rest_loss())
    assert before > 1e-3
    opt = torch.optim.Adam([net.Ku], lr=1e-2)
    for _ in range(300):
        opt.zero_grad()
        net.rest_loss().backward()
        opt.step()
    assert float(net.rest_loss()) < 1e-3 * before
    assert "rest" in net.loss(
        torch.as_tensor(z)[:, None].expand(-1, 3, -1), torch.as_tensor(v)[:, None].expand(-1, 2, -1)
    )


def test_rest_loss_of_a_conserving_model_keeps_each_trajectorys_totals():
    """On the promoter's class: the rest loss solves with the rest state's own totals, so a
    model whose steady state matches the data's scores 0 whatever the totals."""
    net = _model()
    z = torch.randn(3, 11, dtype=torch.float64)
    v = torch.randn(3, 2, dtype=torch.float64)
    net.set_rest_states(z, v)
    loss = net.rest_loss()
    assert torch.isfinite(loss) and loss > 0
    psi = net.psi_x(z)
    A = net.raw_transition(v)
    eye = torch.eye(net.nl, dtype=torch.float64)
    P = net.conserved_projector
    M = (eye - P) @ (eye - A) + P
    psi_e = torch.linalg.solve(M, ((net.psi_u(v) @ net.Ku.T) @ (eye - P) + psi @ P)[..., None])
    assert torch.allclose(_totals(psi_e[..., :11, 0]), _totals(z), atol=1e-10)
    # the steady state of the effective (conserving) model from those totals is a fixed point
    km = net.to_koopman(Standardizer(np.zeros(11), STD), Standardizer.identity(2))
    step = psi_e[..., 0] @ km.Kx.T + km.lift_u(v) @ km.Ku.T
    assert torch.allclose(step, psi_e[..., 0], atol=1e-9)


def test_rest_states_and_their_errors():
    from ssprog.data.trajectories import TrajectoryData

    X = np.ones((3, 5, 2))
    X[1, -1] += 0.1  # still moving
    U = np.ones((3, 4, 1))
    data = TrajectoryData(X, U, 1.0, ("a", "b"), ("u",))
    xr, ur = data.rest_states(1e-6)
    assert xr.shape == (2, 2) and ur.shape == (2, 1)
    with pytest.raises(ValueError, match="model.rest_tol"):
        TrajectoryData(X[1:2], U[1:2], 1.0, ("a", "b"), ("u",)).rest_states(1e-6)
    with pytest.raises(ValueError, match="model.rest_weight"):
        DeepKoopman(3, 2, mixed="full", rest_weight=1.0)
    with pytest.raises(RuntimeError, match="set_rest_states"):
        DeepKoopman(3, 2, rest_weight=1.0).rest_loss()


def test_additive_stability_penalty_pulls_the_spectral_radius_under_its_bound():
    torch.manual_seed(0)
    net = DeepKoopman(
        3,
        2,
        n_lift_x=2,
        n_lift_u=1,
        width=8,
        depth=1,
        stability_weight=1.0,
        stability_radius=0.9,
        multistep_weight=0.0,
    )
    with torch.no_grad():
        net.Kx.copy_(torch.diag(torch.tensor([1.05, 0.5, 0.3, 0.2, 0.1])))
    z, v = torch.zeros(4, 2, 3), torch.zeros(4, 1, 2)
    assert float(net.loss(z, v)["stability"]) > 0
    opt = torch.optim.SGD([net.Kx], lr=0.5)
    for _ in range(200):
        opt.zero_grad()
        net.loss(z, v)["stability"].backward()
        opt.step()
    assert float(torch.linalg.eigvals(net.Kx).abs().max()) < 0.9 + 1e-3


def test_additive_stability_penalty_on_the_class_ignores_the_conserved_directions():
    net = _model()
    z, v = torch.zeros(2, 2, 11, dtype=torch.float64), torch.zeros(2, 1, 2, dtype=torch.float64)
    net.stability_weight, net.stability_radius = 1.0, 0.3
    km = net.to_koopman(Standardizer(np.zeros(11), STD), Standardizer.identity(2))
    assert np.abs(km.eigenvalues()).max() > 0.999  # the totals: eigenvalue 1
    from ssprog.programming.conservation import class_operator

    rho = np.abs(np.linalg.eigvals(class_operator(km, CONSERVATION))).max()
    terms = net.loss(z, v)
    assert 0.5 < rho < 0.999
    assert np.isclose(float(terms["stability"]), (rho - 0.3) ** 2, atol=1e-12)
    net.stability_penalty = "linear"  # the exact penalty: the excess itself
    assert np.isclose(float(net.loss(z, v)["stability"]), rho - 0.3, atol=1e-12)


def test_linear_stability_penalty_holds_the_bound_where_the_squared_one_leaves_a_gap():
    """Fit Kx of a tiny net to data from a system with radius 1.05 under a bound of 0.95: the
    squared penalty (weight 1) settles above the bound, the linear one (same weight) at it."""
    radii = {}
    for penalty in ("squared", "linear"):
        torch.manual_seed(0)
        net = DeepKoopman(
            2,
            1,
            n_lift_x=0,
            n_lift_u=0,
            width=4,
            depth=1,
            horizon=1,
            multistep_weight=0.0,
            stability_weight=1.0,
            stability_radius=0.95,
            stability_penalty=penalty,
        ).double()
        A = torch.tensor([[1.05, 0.0], [0.0, 0.5]], dtype=torch.float64)
        x = torch.randn(256, 2, dtype=torch.float64)
        z = torch.stack([x, x @ A.T], 1)
        v = torch.zeros(256, 1, 1, dtype=torch.float64)
        opt = torch.optim.Adam(net.parameters(), lr=1e-2)
        for _ in range(1500):
            opt.zero_grad()
            net.loss(z, v)["loss"].backward()
            opt.step()
        radii[penalty] = float(torch.linalg.eigvals(net.Kx.detach()).abs().max())
    assert radii["squared"] > 0.97  # the quadratic penalty trades the bound for the fit
    assert radii["linear"] < 0.955


def test_an_unknown_stability_penalty_names_the_key():
    with pytest.raises(ValueError, match="model.stability_penalty"):
        DeepKoopman(2, 1, stability_penalty="cubic")
