"""DMDc and EDMDc baselines: exact recovery, equality with plain least squares, dictionaries,
save / load, config errors and a short pipeline run with model=dmdc."""

from __future__ import annotations

import json

import mlflow
import numpy as np
import pytest
import torch
from conftest import compose_config
from numpy.polynomial import hermite_e, legendre

from ssprog.comparison import job_model, parent_run, program_target
from ssprog.config.validate import ConfigError, validate
from ssprog.data.generators import step_inputs
from ssprog.data.trajectories import Standardizer, TrajectoryData
from ssprog.models.dictionaries import RBF, Hill, Polynomial, StateInclusive, build_features
from ssprog.models.dmdc import DMDc, solve_lstsq
from ssprog.models.edmdc import EDMDc
from ssprog.models.serialize import load_model, save_model
from ssprog.programming.steady_state import SteadyStateMap
from ssprog.systems.iffl import IFFL

RNG = np.random.default_rng(0)


def simulate(step, x0: np.ndarray, U: np.ndarray) -> TrajectoryData:
    """Roll a discrete map x+ = step(x, u) over inputs U (N, T, m)."""
    X = [x0]
    for k in range(U.shape[1]):
        X.append(step(X[-1], U[:, k]))
    X = np.stack(X, axis=1)
    return TrajectoryData(
        X,
        U,
        1.0,
        tuple(f"x{i}" for i in range(X.shape[-1])),
        tuple(f"u{j}" for j in range(U.shape[-1])),
    )


def linear_system(n: int = 4, m: int = 2):
    A = RNG.normal(size=(n, n))
    A *= 0.9 / np.abs(np.linalg.eigvals(A)).max()
    return A, RNG.normal(size=(n, m))


def scalers(data: TrajectoryData) -> tuple[Standardizer, Standardizer]:
    return Standardizer.fit(data.X), Standardizer.fit(data.U)


def test_dmdc_recovers_linear_system_and_predicts_like_it():
    A, B = linear_system()
    data = simulate(
        lambda x, u: x @ A.T + u @ B.T, RNG.uniform(-1, 1, (6, 4)), RNG.uniform(0, 3, (6, 20, 2))
    )
    est = DMDc(4, 2)
    facts = est.fit(data)
    assert np.allclose(est.A.numpy(), A, atol=1e-10) and np.allclose(est.B.numpy(), B, atol=1e-10)
    assert facts["fit_rel_residual"] < 1e-12
    # the standardised KoopmanModel is the same map in other coordinates
    model = est.to_koopman(*scalers(data))
    assert np.allclose(model.predict(data.X[:, 0], data.U), data.X, atol=1e-9)
    u = torch.tensor([[1.0, 2.0]], dtype=torch.float64)
    x_e = np.linalg.solve(np.eye(4) - A, B @ u[0].numpy())
    assert np.allclose(SteadyStateMap(model)(u).numpy()[0], x_e, atol=1e-9)


def test_dmdc_equals_plain_lstsq_on_iffl_data():
    system = IFFL(input_low=0, input_high=10, dt=0.2, x0=[0] * 5)
    data = step_inputs(system, n_trajectories=8, n_steps=20, seed=3)
    xp, xf, up = data.snapshots()
    W = np.linalg.lstsq(np.vstack([xp, up]).T, xf.T, rcond=None)[0].T
    est = DMDc(5, 2)
    est.fit(data)
    assert np.abs(est.A.numpy() - W[:, :5]).max() < 1e-8
    assert np.abs(est.B.numpy() - W[:, 5:]).max() < 1e-8
    plain = [data.X[:, 0]]
    for k in range(data.n_steps):
        plain.append(np.hstack([plain[-1], data.U[:, k]]) @ W.T)
    pred = est.to_koopman(*scalers(data)).predict(data.X[:, 0], data.U)
    assert np.abs(pred - np.stack(plain, 1)).max() < 1e-8 * np.abs(data.X).max()


def test_two_stage_dmdc_uses_unforced_trajectories():
    A, B = linear_system()
    forced = simulate(
        lambda x, u: x @ A.T + u @ B.T, RNG.uniform(-1, 1, (4, 4)), RNG.uniform(0, 3, (4, 10, 2))
    )
    free = simulate(
        lambda x, u: x @ A.T + u @ B.T, RNG.uniform(-1, 1, (3, 4)), np.zeros((3, 10, 2))
    )
    both = TrajectoryData(
        np.concatenate([forced.X, free.X]),
        np.concatenate([forced.U, free.U]),
        1.0,
        forced.state_names,
        forced.input_names,
    )
    est = DMDc(4, 2, two_stage=True)
    facts = est.fit(both)
    assert facts["fit_n_unforced_trajectories"] == 3
    assert np.allclose(est.A.numpy(), A, atol=1e-10) and np.allclose(est.B.numpy(), B, atol=1e-10)
    with pytest.raises(ValueError, match="model.two_stage"):
        DMDc(4, 2, two_stage=True).fit(forced)
    system = IFFL(input_low=0, input_high=10, dt=0.2, x0=[0] * 5)
    gen = step_inputs(system, n_trajectories=3, n_steps=5, n_unforced=2, seed=0)
    assert gen.n_trajectories == 5 and np.all(gen.U[3:] == 0) and np.all(gen.U[:3] > 0)
    assert np.allclose(gen.X[:3], step_inputs(system, n_trajectories=3, n_steps=5, seed=0).X)


def test_solve_lstsq_options():
    G, Y = RNG.normal(size=(30, 5)), RNG.normal(size=(30, 2))
    assert np.allclose(solve_lstsq(G, Y, rank=5), np.linalg.lstsq(G, Y, rcond=None)[0])
    ridge = np.linalg.solve(G.T @ G + 0.3 * np.eye(5), G.T @ Y)
    assert np.allclose(solve_lstsq(G, Y, alpha=0.3), ridge)
    assert np.linalg.matrix_rank(solve_lstsq(G, Y, rank=1)) == 1
    w = np.array([0.0, 0.1, 1.0, 10.0, 0.5])  # one Tikhonov weight per regressor
    assert np.allclose(solve_lstsq(G, Y, alpha=w), np.linalg.solve(G.T @ G + np.diag(w), G.T @ Y))
    with pytest.raises(ValueError, match="model.rank"):
        solve_lstsq(G, Y, rank=9)


def test_edmdc_recovers_polynomial_system():
    """x1+ = a x1, x2+ = c x2 + d x1^2 + e u + f u^2: {x1, x2, x1^2} is invariant, so
    degree-2 monomials in x and u make the multi-step prediction exact."""
    a, c, d, e, f = 0.8, 0.6, 0.5, 0.3, -0.2

    def step(x, u):
        return np.stack(
            [a * x[:, 0], c * x[:, 1] + d * x[:, 0] ** 2 + e * u[:, 0] + f * u[:, 0] ** 2], -1
        )

    data = simulate(step, RNG.uniform(-2, 2, (6, 2)), RNG.uniform(-1, 2, (6, 15, 1)))
    mono = [{"kind": "monomials", "degree": 2}]
    est = EDMDc(2, 1, mono, mono)
    est.fit(data, Standardizer.identity(2), Standardizer.identity(1))
    model = est.to_koopman(Standardizer.identity(2), Standardizer.identity(1))
    # psi_x = [x1, x2, x1^2, x1 x2, x2^2], psi_u = [u, u^2, 1]
    assert np.allclose(
        model.Kx[:3].numpy(), [[a, 0, 0, 0, 0], [0, c, d, 0, 0], [0, 0, a * a, 0, 0]], atol=1e-9
    )
    assert np.allclose(model.Ku[:3].numpy(), [[0, 0, 0], [e, f, 0], [0, 0, 0]], atol=1e-9)
    fresh = simulate(step, RNG.uniform(-2, 2, (3, 2)), RNG.uniform(-1, 2, (3, 30, 1)))
    xs, us = scalers(data)  # also exact in standardised coordinates
    est.fit(data, xs, us)
    assert np.allclose(est.to_koopman(xs, us).predict(fresh.X[:, 0], fresh.U), fresh.X, atol=1e-8)
    # a dictionary without the nonlinearity cannot do it
    lin = EDMDc(2, 1, [{"kind": "identity"}], mono)
    lin.fit(data, xs, us)
    assert np.abs(lin.to_koopman(xs, us).predict(fresh.X[:, 0], fresh.U) - fresh.X).max() > 1e-3


def test_bilinear_edmdc_recovers_bilinear_system_and_its_steady_state():
    """x1+ = a x1 + b u, x2+ = c x2 + d x1 u: exact in the sep_ux form, identity dictionaries."""
    a, b, c, d = 0.7, 0.5, 0.6, 0.2

    def step(x, u):
        return np.stack([a * x[:, 0] + b * u[:, 0], c * x[:, 1] + d * x[:, 0] * u[:, 0]], -1)

    data = simulate(step, RNG.uniform(0, 2, (5, 2)), RNG.uniform(0, 2, (5, 12, 1)))
    ident = [{"kind": "identity"}]
    est = EDMDc(2, 1, ident, ident, mixed="sep_ux")
    xs, us = scalers(data)
    facts = est.fit(data, xs, us)
    assert facts["fit_rel_residual"] < 1e-10
    model = est.to_koopman(xs, us)
    assert model.mixed == "sep_ux" and model.Kxu.shape == (2, 2 * 2)
    assert torch.all(model.Kxu[:, 2:] == 0)  # products with the constant are left out
    fresh = simulate(step, RNG.uniform(0, 2, (2, 2)), RNG.uniform(0, 2, (2, 25, 1)))
    assert np.allclose(model.predict(fresh.X[:, 0], fresh.U), fresh.X, atol=1e-8)
    u = 1.5
    x1 = b * u / (1 - a)
    x_e = SteadyStateMap(model)(torch.tensor([[u]], dtype=torch.float64)).numpy()[0]
    assert np.allclose(x_e, [x1, d * x1 * u / (1 - c)], atol=1e-8)


@pytest.mark.parametrize("n_in,degree,n_feat", [(5, 2, 15), (5, 3, 50), (2, 4, 12), (1, 3, 2)])
def test_polynomial_feature_counts(n_in, degree, n_feat):
    for family in ("monomials", "hermite", "legendre"):
        p = Polynomial(n_in, degree, family)
        assert p.n_features == n_feat
        assert p(torch.zeros(3, 7, n_in, dtype=torch.float64)).shape == (3, 7, n_feat)


def test_polynomial_families_match_numpy():
    z = torch.linspace(-2, 2, 9, dtype=torch.float64)[:, None]
    for family, val in (("hermite", hermite_e.hermeval), ("legendre", legendre.legval)):
        out = Polynomial(1, 4, family)(z).numpy()
        for k in (2, 3, 4):
            assert np.allclose(out[:, k - 2], val(z[:, 0].numpy(), np.eye(5)[k]))
    mono = Polynomial(2, 2)(torch.tensor([[2.0, 3.0]], dtype=torch.float64)).numpy()
    assert sorted(mono[0].tolist()) == [4.0, 6.0, 9.0]


def test_state_inclusive_lifting_and_rbf():
    z = np.random.default_rng(1).normal(size=(200, 3))
    feats = build_features(
        [
            {"kind": "monomials", "degree": 2},
            {"kind": "rbf", "n_centres": 4, "rbf": "thinplate"},
            {"kind": "rbf", "n_centres": 3, "centres": "random"},
        ],
        3,
    )
    lift = StateInclusive(feats, constant=True).fit(z)
    out = lift(torch.as_tensor(z))
    assert out.shape == (200, 3 + 6 + 4 + 3 + 1) == (200, lift.n_out)
    assert torch.equal(out[:, :3], torch.as_tensor(z)) and torch.all(out[:, -1] == 1)
    # seeded centres are reproducible; the Gaussian is 1 and the thin plate 0 at a centre
    r1, r2 = RBF(3, 4, seed=5).fit(z), RBF(3, 4, seed=5).fit(z)
    assert torch.equal(r1.centres, r2.centres)
    assert torch.allclose(r1(r1.centres).diagonal(), torch.ones(4, dtype=torch.float64))
    tps = RBF(3, 4, rbf="thinplate").fit(z)
    assert torch.allclose(tps(tps.centres).diagonal(), torch.zeros(4, dtype=torch.float64))
    with pytest.raises(ValueError, match=r"x_obs\[0\]\.kind"):
        build_features([{"kind": "fourier"}], 3, "x_obs")


def test_univariate_polynomials_and_hill_features():
    uni = Polynomial(5, 4, interactions=False)
    assert uni.n_features == 5 * 3
    z = torch.tensor([[2.0, -1.0, 0.5, 3.0, 1.0]], dtype=torch.float64)
    assert torch.allclose(uni(z)[0, :5], z[0] ** 2)  # no cross terms: z_i^2, then z_i^3, ...
    assert torch.allclose(uni(z)[0, 10:], z[0] ** 4)
    # Hill functions act on physical x = z * std + mean, coordinate-major, clipped at x = 0
    xs = Standardizer(mean=np.array([1.0, 2.0]), std=np.array([2.0, 0.5]))
    rep = build_features([{"kind": "hill", "K": [1.0, 4.0]}], 2).fit(np.zeros((3, 2)), xs)
    act = Hill(2, K=[1.0, 4.0], hill=2.0, form="activating").fit(np.zeros((3, 2)), xs)
    x = np.array([[1.0, 4.0], [-3.0, 0.0]])
    out_r, out_a = (f(torch.as_tensor(xs.transform(x))).numpy() for f in (rep, act))
    assert out_r.shape == out_a.shape == (2, 4)
    assert np.allclose(out_r[0], [1 / 2, 4 / 5, 1 / 5, 1 / 2])  # K / (K + x)
    assert np.allclose(out_a[0], [1 / 2, 1 / 17, 16 / 17, 1 / 2])  # x^2 / (K^2 + x^2)
    assert np.allclose(out_r[1], 1.0) and np.allclose(out_a[1], 0.0)  # x <= 0 counts as 0
    lift = StateInclusive(Hill(2, K=[1.0]), constant=True)
    zz = torch.randn(4, 3, 2, dtype=torch.float64)
    assert lift(zz).shape == (4, 3, 2 + 2 + 1) and torch.equal(lift(zz)[..., :2], zz)
    for spec, key in (
        ({"kind": "hill", "form": "both"}, "form"),
        ({"kind": "hill", "K": [0.0]}, "K"),
    ):
        with pytest.raises(ValueError, match=rf"x_obs\[0\]\.{key}"):
            build_features([spec], 2, "x_obs")


def test_bilinear_edmdc_with_hill_dictionary_recovers_hill_system():
    """x0+ = x0, x1+ = c x1 + d u K/(K + x0) + e u^2 with K = 2: the Hill grid contains the
    true nonlinearity and ``mixed_inputs=1`` puts u (not u^2) in the products, so the state
    rows of the blocks are recovered and multi-step predictions are exact."""
    c, d, e, K = 0.7, 0.4, -0.05, 2.0

    def step(x, u):
        return np.stack(
            [x[:, 0], c * x[:, 1] + d * u[:, 0] * K / (K + x[:, 0]) + e * u[:, 0] ** 2], -1
        )

    data = simulate(step, RNG.uniform(0, 5, (8, 2)), RNG.uniform(0, 3, (8, 12, 1)))
    hill = [{"kind": "hill", "K": [0.5, 2.0, 8.0]}]
    mono = [{"kind": "monomials", "degree": 2}]
    ident = Standardizer.identity(2), Standardizer.identity(1)
    est = EDMDc(2, 1, hill, mono, mixed="sep_ux", mixed_inputs=1)
    est.fit(data, *ident)
    model = est.to_koopman(*ident)
    # psi_x = [x0, x1, g_.5(x0), g_.5(x1), g_2(x0), ...] (coordinate-major: x0's three first)
    assert model.Kxu.shape == (8, 8 * 3) and torch.all(model.Kxu[:, 8:] == 0)
    kxu_u = np.zeros(8)
    kxu_u[3] = d  # g_2(x0) times u
    assert np.allclose(model.Kxu[1, :8].numpy(), kxu_u, atol=1e-8)
    assert np.allclose(model.Kx[:2].numpy(), np.eye(8)[:2] * [[1], [c]], atol=1e-8)
    assert np.allclose(model.Ku[:2].numpy(), [[0, 0, 0], [0, e, 0]], atol=1e-8)
    fresh = simulate(step, RNG.uniform(0, 5, (3, 2)), RNG.uniform(0, 3, (3, 30, 1)))
    xs, us = scalers(data)  # also exact in standardised coordinates
    est.fit(data, xs, us)
    assert np.allclose(est.to_koopman(xs, us).predict(fresh.X[:, 0], fresh.U), fresh.X, atol=1e-7)
    poly = EDMDc(2, 1, mono, mono, mixed="sep_ux", mixed_inputs=1)  # no Hill: not exact
    poly.fit(data, xs, us)
    assert np.abs(poly.to_koopman(xs, us).predict(fresh.X[:, 0], fresh.U) - fresh.X).max() > 1e-3
    with pytest.raises(ValueError, match="model.mixed_inputs"):
        EDMDc(2, 1, hill, mono, mixed="sep_ux", mixed_inputs=4)


def test_edmdc_alpha_mixed_penalises_only_the_bilinear_block():
    system = IFFL(input_low=0, input_high=10, dt=0.2, x0=[0] * 5)
    data = step_inputs(system, n_trajectories=6, n_steps=15, seed=2)
    xs, us = scalers(data)
    mono = [{"kind": "monomials", "degree": 2}]
    additive = EDMDc(5, 2, mono, mono)
    additive.fit(data, xs, us)
    tied = EDMDc(5, 2, mono, mono, mixed="sep_ux", mixed_inputs=2, alpha=1e-3)
    tied.fit(data, xs, us)
    frozen = EDMDc(5, 2, mono, mono, mixed="sep_ux", mixed_inputs=2, alpha_mixed=1e12)
    frozen.fit(data, xs, us)
    assert tied.alpha_mixed == 1e-3 and torch.abs(tied.Kxu).max() > 1e-2
    assert torch.abs(frozen.Kxu).max() < 1e-8  # Kxu pinned to 0: the additive fit remains
    for name in ("Kx", "Ku"):
        assert torch.allclose(getattr(frozen, name), getattr(additive, name), atol=1e-6)
    with pytest.raises(ValueError, match="model.alpha_mixed"):
        EDMDc(5, 2, mono, mono, alpha_mixed=1.0)  # no bilinear block to penalise


def test_edmdc_save_load_roundtrip(tmp_path):
    system = IFFL(input_low=0, input_high=10, dt=0.2, x0=[0] * 5)
    data = step_inputs(system, n_trajectories=6, n_steps=15, seed=1)
    xs, us = scalers(data)
    kwargs = {
        "n_states": 5,
        "n_inputs": 2,
        "x_observables": [{"kind": "rbf", "n_centres": 4}, {"kind": "hill", "K": [1.0]}],
        "u_observables": [{"kind": "legendre", "degree": 2}],
        "mixed": "sep_ux",
        "mixed_inputs": 2,
    }
    est = EDMDc(**kwargs)
    est.fit(data, xs, us)
    save_model(est, xs, us, tmp_path / "m.pt", kwargs)
    a = est.to_koopman(xs, us).predict(data.X[:, 0], data.U)
    b = load_model(tmp_path / "m.pt").predict(data.X[:, 0], data.U)
    assert np.array_equal(a, b)


@pytest.mark.parametrize(
    "overrides,key",
    [
        (
            ["model=edmdc", "model.x_observables=[{kind: fourier}]"],
            r"model\.x_observables\[0\]\.kind",
        ),
        (["model=edmdc_bilinear", "model.mixed=full"], r"model\.mixed"),
        (["model=dmdc", "model.rank=0"], r"model\.rank"),
        (["model=edmdc_bilinear", "model.mixed_inputs=0"], r"model\.mixed_inputs"),
        (
            ["model=edmdc_bilinear_hill", "model.x_observables.0.K=[-1.0]"],
            r"model\.x_observables\[0\]\.K",
        ),
    ],
)
def test_bad_baseline_config_names_the_key(overrides, key):
    with pytest.raises(ConfigError, match=rf"^{key}"):
        validate(compose_config(overrides))


@pytest.mark.slow
def test_dmdc_pipeline_run_notes_the_vertex(store, tmp_path):
    """A short model=dmdc job run as a nested child: u* is a vertex and the run says so."""
    small = [
        "model=dmdc",
        "torch_threads=1",
        "dataset.generator.n_trajectories=12",
        "dataset.generator.n_steps=30",
        "dataset.n_val=2",
        "dataset.n_test=4",
        "program.n_grid=5",
        "program.verify.true_grid=9",
        "program.verify.n_refine=1",
        "program.verify.n_random=2",
        "tracking.log_model=false",
    ]
    with parent_run(store, "baselines", "parent") as parent:
        status, run = parent.run_job(small, "dmdc")
        other = program_target(compose_config(small), job_model(store, run.info.run_id), "x0")
    assert status == "ok" and run.info.status == "FINISHED"
    client = mlflow.MlflowClient(store)
    assert client.get_run(parent.run_id).info.status == "FINISHED"
    assert run.data.tags["mlflow.parentRunId"] == parent.run_id
    path = mlflow.artifacts.download_artifacts(
        run_id=run.info.run_id,
        artifact_path="programming.json",
        tracking_uri=store,
        dst_path=str(tmp_path),
    )
    with open(path) as fh:
        prog = json.load(fh)
    u = np.array(prog["u_star"])
    assert prog["at_vertex"] and np.all(np.isclose(u, 0, atol=1e-6) | np.isclose(u, 10, atol=1e-6))
    assert "vertex" in prog["model_note"] and "NOT" not in prog["model_note"]
    assert run.data.tags["u_star_at_vertex"] == "True" and "model_note" in run.data.tags
    assert "fit_rel_residual" in run.data.metrics
    assert other["at_vertex"] and other["regret"] >= -1e-9  # x0 programmed on the same model


def test_parent_run_is_marked_failed(store):
    with pytest.raises(RuntimeError, match="boom"), parent_run(store, "baselines", "p") as parent:
        raise RuntimeError("boom")
    run = mlflow.MlflowClient(store).get_run(parent.run_id)
    assert run.info.status == "FAILED" and "boom" in run.data.tags["error"]
