"""The verification keeps only steady states that attract: a toggle switch's symmetric saddle,
reached from x0 = (0, 0) along its stable manifold, is refused (``unstable``) and is no
candidate for the true optimum; initial states drawn around the data find both stable states
where the switch is bistable (``multistable``); the IFFL (stable and unique) is unchanged."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import mlflow
import numpy as np
import pytest
from conftest import compose_config
from omegaconf import OmegaConf

from ssprog.equilibria import class_spectrum, max_real_eigenvalues
from ssprog.pipeline import run_job
from ssprog.programming.objectives import TargetPoint, TargetState
from ssprog.recorder import programming_report, summary_lines
from ssprog.stages.ensemble import Trust
from ssprog.stages.verify import VerifySettings, verify_u_star
from ssprog.systems.base import System
from ssprog.systems.iffl import IFFL
from ssprog.verification import (
    UnstableSteadyState,
    multistability,
    probe_starts,
    steady_state_or_raise,
    true_optimum,
    true_steady_state,
)

SADDLE = 1.3787967  # x = 4 / (1 + x^2)


class Toggle(System):
    """Two mutually repressing genes with inducer inputs: dx/dt = a/(1+y^n) + u0 - x,
    dy/dt = a/(1+x^n) + u1 - y (a=4, n=2: bistable at u = 0, saddle on the diagonal)."""

    name = "toggle"
    state_names = ("x", "y")
    input_names = ("u0", "u1")
    default_params = {"a": 4.0, "n": 2.0}

    def rhs(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """dx/dt of the toggle switch."""
        a, n = self.params["a"], self.params["n"]
        return a / (1 + np.abs(x[..., ::-1]) ** n) + u - x


class AnalyticToggle(Toggle):
    """The same switch with its Jacobian in closed form (a system overriding the default)."""

    def jacobian(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """df/dx (..., 2, 2)."""
        a, n = self.params["a"], self.params["n"]
        X, Y = np.moveaxis(np.asarray(x, float), -1, 0)
        dx_dy = -a * n * Y ** (n - 1) / (1 + Y**n) ** 2
        dy_dx = -a * n * X ** (n - 1) / (1 + X**n) ** 2
        one = -np.ones_like(X)
        return np.stack([np.stack([one, dx_dy], -1), np.stack([dy_dx, one], -1)], -2)


def toggle(cls: type[Toggle] = Toggle) -> Toggle:
    return cls(input_low=0.0, input_high=2.0, dt=0.1, x0=[0.0, 0.0])


SETTINGS = VerifySettings(
    tol=1e-9, max_time=60.0, true_grid=9, n_refine=0, n_random=3, n_initial_states=8
)


def _programmed(system: System, u_star: np.ndarray, x_pred: np.ndarray) -> SimpleNamespace:
    """What the verification and the recorder read from a `Programmed` (a fixed prediction)."""
    ss_map = SimpleNamespace(numpy=lambda u: np.broadcast_to(x_pred, (len(u), len(x_pred))))
    result = SimpleNamespace(
        u_star=u_star, x_pred=x_pred, j_pred=0.0, at_vertex=False, active_bounds=[], starts=[]
    )
    return SimpleNamespace(
        u_star=u_star,
        ss_map=ss_map,
        result=result,
        solution={},
        note=None,
        plausibility=None,
        robust=None,
    )


def _verify(system: System, objective, u_star, x_pred, settings=SETTINGS):
    opt = true_optimum(
        system,
        objective,
        system.x0,
        n_grid=settings.true_grid,
        n_refine=settings.n_refine,
        tol=settings.tol,
        max_time=settings.max_time,
    )
    programmed = _programmed(system, np.asarray(u_star, float), np.asarray(x_pred, float))
    return verify_u_star(system, objective, programmed, lambda: (opt, False), settings, seed=0)


def test_the_saddle_reached_from_the_origin_is_refused_as_a_steady_state():
    system = toggle()
    starts = np.array([[0.0, 0.0], [0.0, 5.0], [5.0, 0.0]])
    r = true_steady_state(system, np.zeros((3, 2)), system.x0, polish=True, starts=starts)
    assert r.reached.all()  # the simulation stops moving at all three ...
    np.testing.assert_allclose(r.x[0], [SADDLE, SADDLE], atol=1e-6)
    assert r.max_real_eig[0] > 0.3 and r.unstable.tolist() == [True, False, False]
    np.testing.assert_allclose(r.x[1], r.x[2][::-1], atol=1e-8)  # ... two of them attract
    assert r.x[1][0] < 0.3 < 3.7 < r.x[1][1] and (r.max_real_eig[1:] < 0).all()
    with pytest.raises(UnstableSteadyState, match="unstable equilibrium") as err:
        steady_state_or_raise(system, np.zeros(2), system.x0)
    np.testing.assert_allclose(err.value.x, [SADDLE, SADDLE], atol=1e-6)


def test_a_systems_own_jacobian_is_used_and_agrees_with_finite_differences():
    x = np.array([[SADDLE, SADDLE], [0.268, 3.732], [2.0, 0.5]])
    u = np.zeros((3, 2))
    fd = max_real_eigenvalues(toggle(), x, u)
    exact = max_real_eigenvalues(toggle(AnalyticToggle), x, u)
    np.testing.assert_allclose(fd, exact, atol=1e-6)
    np.testing.assert_allclose(
        class_spectrum(toggle(AnalyticToggle), x[0], u[0]).real.max(), exact[0], atol=1e-12
    )


def test_a_target_point_at_the_saddle_is_not_the_true_optimum():
    system = toggle()
    objective = TargetPoint([0, 1], [SADDLE, SADDLE])
    opt = true_optimum(system, objective, system.x0, n_grid=5, n_refine=1, max_time=60.0)
    # the diagonal u0 = u1 stays on the diagonal from (0, 0): at u = 0 that is the saddle
    assert opt.grid_unstable[0] and not opt.grid_ok[0]
    assert not np.allclose(opt.u, 0.0)
    assert max_real_eigenvalues(system, opt.x[None], opt.u[None])[0] < 0
    assert np.abs(opt.x - SADDLE).max() > 0.1


def test_u_star_at_the_saddle_is_reported_unstable_without_a_regret():
    system = toggle()
    objective = TargetPoint([0, 1], [SADDLE, SADDLE])
    v = _verify(system, objective, [0.0, 0.0], [SADDLE, SADDLE])
    assert v.status == "unstable" and np.isnan(v.regret) and v.max_real_eig > 0
    programmed = _programmed(system, np.zeros(2), np.array([SADDLE, SADDLE]))
    report = programming_report(objective, system.x0, programmed, v)
    assert report["status"] == "unstable" and report["stable_at_u_star"] is False
    found = report["multistability"]["steady_states"]  # where the switch really goes
    assert len(found) == 2 and all(s["x"][0] < 0.3 or s["x"][1] < 0.3 for s in found)


def test_bistability_at_u_star_is_reported_with_both_steady_states():
    system = toggle()
    objective = TargetState(0, "max")
    u_star = np.array([0.1, 0.0])  # x wins from (0, 0), but y can hold it off
    v = _verify(system, objective, u_star, [3.8, 0.25])
    assert v.status == "multistable" and np.isfinite(v.regret)
    states = np.array([s["x"] for s in v.steady_states])
    assert len(states) == 2
    np.testing.assert_allclose(states[0], v.x_true)  # the answer stays the one from x0
    assert v.x_true[0] > 3.8 and states[1][0] < 0.5 and states[1][1] > 3.3
    assert v.steady_states[1]["regret"] > v.regret
    report = programming_report(objective, system.x0, _programmed(system, u_star, v.x_true), v)
    assert report["status"] == "multistable" and report["multistability"]["multistable"]
    assert len(report["multistability"]["initial_states"]) == SETTINGS.n_initial_states


def test_where_the_switch_is_monostable_the_probe_finds_one_state():
    system = toggle()
    starts = probe_starts(system, system.x0, np.zeros(2), np.full(2, 6.0), 8, seed=0)
    for u in ([1.0, 0.0], [2.0, 2.0]):
        m = multistability(system, np.array(u), system.x0, starts, max_time=60.0)
        assert not m.multistable and m.counts.tolist() == [8] and m.unsettled == 0
    m = multistability(system, np.array([0.1, 0.0]), system.x0, starts, max_time=60.0)
    assert m.multistable and m.counts.sum() == 8


def test_probe_starts_stay_on_the_conservation_class_and_non_negative():
    class Exchange(System):
        state_names = ("a", "b", "c")
        input_names = ("k",)

        def rhs(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
            a, b, c = np.moveaxis(x, -1, 0)
            flow = u[..., 0] * a - b
            return np.stack([-flow, flow, -c], -1)

        def conservation_laws(self) -> np.ndarray:
            return np.array([[1.0, 1.0, 0.0]])

    system = Exchange(x0=[1.0, 0.0, 0.0])
    starts = probe_starts(system, system.x0, np.zeros(3), np.full(3, 5.0), 20, seed=1)
    np.testing.assert_allclose(starts[:, :2].sum(axis=1), 1.0)
    assert (starts >= -1e-12).all()


def test_the_iffl_is_unchanged_stable_and_unique():
    system = IFFL(input_low=0.0, input_high=10.0, dt=0.2, x0=[0.0] * 5)
    objective = TargetState(3, "max")
    v = _verify(system, objective, [2.0, 8.0], np.zeros(5))
    assert v.status == "ok" and v.max_real_eig < 0
    assert not v.optimum.grid_unstable.any() and v.optimum.grid_ok.all()
    assert len(v.steady_states) == 1 and v.steady_states[0]["initial_states_reaching_it"] == 8
    np.testing.assert_allclose(v.steady_states[0]["x"], v.x_true, rtol=1e-6)
    assert v.regret == pytest.approx(v.steady_states[0]["regret"], abs=1e-9)
    # the same regret as without any probe
    same = _verify(
        system, objective, [2.0, 8.0], np.zeros(5), replace(SETTINGS, n_initial_states=0)
    )
    assert same.regret == v.regret and same.probe is None and same.status == "ok"


def test_the_summary_says_unstable_and_multistable():
    system = toggle()
    objective = TargetState(0, "max")
    u_star = np.array([0.1, 0.0])
    v = _verify(system, objective, u_star, [3.8, 0.25])
    trust = Trust("unknown (one model)", [], {})
    prog = _programmed(system, u_star, v.x_true)
    rows = dict(
        summary_lines(0.01, prog, v, trust, run_id="r", run_name="", experiment_id="1", uri="x")
    )
    assert rows["status"] == "finished, program multistable"
    assert "multistable at u*: 2 stable steady states" in rows["regret"]


@pytest.mark.slow
def test_a_toggle_switch_job_records_its_stability(store, tmp_path):
    """A whole job on the switch: the saddle-on-the-diagonal grid inputs are counted and never
    the true optimum; the status (ok / unstable / multistable) is the tag and the file's."""
    cfg = compose_config(
        [
            "experiment=tiny",
            "model=dmdc",
            f"tracking.tracking_uri={store}",
            "program.objective=target_point",
            "program.target_states=[x,y]",
            f"program.target_values=[{SADDLE},{SADDLE}]",
            "program.sense=min",
        ]
    )
    OmegaConf.set_struct(cfg, False)
    switch = {
        "_target_": f"{__name__}.Toggle",
        "params": {"a": 4.0, "n": 2.0},
        "input_low": [0.0, 0.0],
        "input_high": [2.0, 2.0],
        "dt": 0.1,
        "x0": [0.0, 0.0],
    }
    for key, value in switch.items():
        cfg.system[key] = value
    run_job(cfg)
    client = mlflow.MlflowClient(store)
    (run,) = client.search_runs([client.get_experiment_by_name("ssprog").experiment_id])
    assert run.info.status == "FINISHED"
    path = client.download_artifacts(run.info.run_id, "programming.json", str(tmp_path))
    prog = json.loads(Path(path).read_text())
    assert prog["status"] in ("ok", "unstable", "multistable")
    assert run.data.tags["program_status"] == prog["status"]
    assert prog["true_optimum_grid_unstable"] > 0
    assert np.abs(np.array(prog["true_optimum_steady_state"]) - SADDLE).max() > 0.1
    n_starts = cfg.program.verify.n_initial_states  # the tiny preset's probe
    assert n_starts >= 1 and len(prog["multistability"]["initial_states"]) == n_starts
