"""Design requirements of a program (issue 20): state bounds on the steady state (exact
gradients, active constraints give the projected optimum, every ensemble member bound), fixed
inputs held, the input cost shifting u*, the true optimum's search under them, the swept
input-output function's table, and the config errors naming their key."""

from __future__ import annotations

import json
from pathlib import Path

import mlflow
import numpy as np
import pandas as pd
import pytest
import torch
from conftest import compose_config
from omegaconf import OmegaConf

from ssprog.config.validate import ConfigError, validate
from ssprog.pipeline import run_job
from ssprog.programming.objectives import TargetState
from ssprog.programming.spec import (
    ProgramSpec,
    build_spec,
    parse_bound,
    solve_robust_spec,
    solve_spec,
)
from ssprog.programming.steady_state import AssumptionViolation
from ssprog.stages.program import Programmed
from ssprog.stages.sweep_input import sweep_columns, sweep_input
from ssprog.stages.verify import VerifySettings
from ssprog.systems.base import System
from ssprog.verification import true_optimum

BOX = [(0.0, 10.0), (0.0, 10.0)]
NAMES = ("x0", "x1", "x2")


def bowl(u: torch.Tensor, shift: float = 0.0) -> torch.Tensor:
    """A hand-built steady-state map: x0 = 100 - (u0 - 8)^2 - (u1 - 3)^2 (best at (8, 3)),
    x1 = u0 + u1 + shift, x2 = u0 u1."""
    u = torch.as_tensor(u, dtype=torch.float64)
    u0, u1 = u[..., 0], u[..., 1]
    return torch.stack([100 - (u0 - 8) ** 2 - (u1 - 3) ** 2, u0 + u1 + shift, u0 * u1], -1)


def spec(**kw) -> ProgramSpec:
    return build_spec(NAMES, ("u0", "u1"), BOX, **kw)


def test_parse_bound_by_name_or_index():
    b = parse_bound("x1<=6", NAMES)
    assert (b.index, b.op, b.value, b.describe()) == (1, "<=", 6.0, "x1 <= 6")
    assert parse_bound(" 2 >= -0.5 ", NAMES).index == 2
    x = np.array([[0.0, 5.0, 0.0], [0.0, 7.0, 0.0]])
    assert b.slack(x).tolist() == [1.0, -1.0]


def test_constraint_gradients_are_exact_through_fixed_inputs():
    s = spec(constraints=["x2 <= 4", "x0 >= 50"], fixed_inputs={"u1": 2.5})
    (g_u,) = s.state_constraints(bowl)[:1]
    u = torch.tensor([1.3, 2.7], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(g_u, (u,))
    from ssprog.programming.spec import _SpecMap

    sm = _SpecMap(bowl, s)
    v = torch.tensor([1.3], dtype=torch.float64, requires_grad=True)
    for g in [sm.on_free(c) for c in s.state_constraints(bowl)]:
        assert torch.autograd.gradcheck(g, (v,))
    (dg,) = torch.autograd.grad(sm.on_free(s.state_constraints(bowl)[0])(v), v)
    assert float(dg) == pytest.approx(-2.5)  # d(4 - u0 u1)/du0 at u1 = 2.5


def test_an_active_constraint_gives_the_projected_optimum():
    obj = TargetState(0)
    free = solve_spec(bowl, obj, BOX, spec(constraints=["x0 >= 0"]))
    assert free.u_star == pytest.approx([8, 3], abs=1e-5)  # inactive: the unconstrained best
    res = solve_spec(bowl, obj, BOX, spec(constraints=["x1 <= 6"]))
    # (8, 3) projected onto u0 + u1 = 6: (5.5, 0.5)
    assert res.u_star == pytest.approx([5.5, 0.5], abs=1e-5)
    assert res.x_pred[1] == pytest.approx(6.0, abs=1e-7)
    assert res.j_pred == pytest.approx(100 - 2 * 2.5**2, abs=1e-6)


def test_an_infeasible_bound_is_refused_naming_it():
    with pytest.raises(AssumptionViolation, match=r"^no feasible input: .*\(x1 >= 30\)"):
        solve_spec(bowl, TargetState(0), BOX, spec(constraints=["x1 >= 30"]))  # u0 + u1 <= 20


def test_every_ensemble_member_must_satisfy_the_bound():
    class Member:
        def __init__(self, shift):
            self.shift = shift
            self.model = type("M", (), {"n_states": 3, "n_inputs": 2})()

        def __call__(self, u):
            return bowl(u, self.shift)

        def check_assumptions(self, max_spectral_radius=1.0):
            return {}

        def constraints(self, margin):
            return []

    s = spec(constraints=["x1 <= 6"])
    res = solve_robust_spec([Member(0.0), Member(1.0)], TargetState(0), BOX, "mean", spec=s)
    # member 1 predicts x1 one higher: u0 + u1 <= 5 binds, (8, 3) projected: (5, 0)
    assert res.u_star == pytest.approx([5.0, 0.0], abs=1e-5)
    assert res.member_x[:, 1] == pytest.approx([5.0, 6.0], abs=1e-6)
    np.testing.assert_allclose(res.member_u_star, [[5.5, 0.5], [5.0, 0.0]], atol=1e-5)


def test_fixed_inputs_are_held():
    obj = TargetState(0)
    res = solve_spec(bowl, obj, BOX, spec(fixed_inputs={"u1": 2.0}))
    assert res.u_star[1] == 2.0 and res.u_star[0] == pytest.approx(8, abs=1e-5)
    assert all(r["u"][1] == 2.0 and r["u0"][1] == 2.0 for r in res.starts)
    held = solve_spec(bowl, obj, BOX, spec(fixed_inputs={"u1": 2.0}, constraints=["x1 <= 6"]))
    assert held.u_star == pytest.approx([4.0, 2.0], abs=1e-5)
    assert "u1=" not in " ".join(held.active_bounds)  # a held input is not an active bound


def test_input_cost_shifts_u_star():
    # max 100 - (u0 - 8)^2 - ... - 2 u0: u0 = 7; min of x2 = u0 u1 + 3 u1 cost: u1 = 0
    res = solve_spec(bowl, TargetState(0), BOX, spec(input_cost=[2.0, 0.0]))
    assert res.u_star == pytest.approx([7.0, 3.0], abs=1e-5)
    assert res.j_pred == pytest.approx(99.0, abs=1e-6)  # J without the cost
    by_name = solve_spec(bowl, TargetState(0), BOX, spec(input_cost={"u1": 4.0}))
    assert by_name.u_star == pytest.approx([8.0, 1.0], abs=1e-5)
    # minimisation: the cost is added (J + w.u); min of x1 = u0 + u1 + 2 u0 over u0 >= 1
    low = solve_spec(
        bowl, TargetState(1, sense="min"), [(1.0, 10.0), (0.0, 10.0)], spec(input_cost=[2, 0])
    )
    assert low.u_star == pytest.approx([1.0, 0.0], abs=1e-6)
    net = spec(input_cost=[2, 0]).net_value(TargetState(1, sense="min"), low.x_pred, low.u_star)
    assert net == pytest.approx(1.0 + 2.0)


class Bowl(System):
    """A true system whose steady state is `bowl`: x' = 2 (bowl(u) - x) (stable, fast)."""

    name = "bowl"
    state_names = NAMES
    input_names = ("u0", "u1")
    nonnegative = False

    def rhs(self, x, u):
        u0, u1 = u[..., 0], u[..., 1]
        dx = np.empty(np.broadcast_shapes(x.shape, (*u.shape[:-1], 3)))
        dx[..., 0] = 100 - (u0 - 8) ** 2 - (u1 - 3) ** 2
        dx[..., 1] = u0 + u1
        dx[..., 2] = u0 * u1
        dx -= x
        return 2 * dx


def _bowl_system() -> Bowl:
    return Bowl(input_low=[0, 0], input_high=[10, 10], dt=0.5, x0=[0.0, 0.0, 0.0])


def test_true_optimum_honours_the_spec():
    system, obj = _bowl_system(), TargetState(0)
    opt = true_optimum(system, obj, system.x0, n_grid=6, n_refine=1, tol=1e-6, spec=spec())
    assert opt.u == pytest.approx([8, 3], abs=1e-3)
    con = true_optimum(
        system, obj, system.x0, n_grid=6, n_refine=1, tol=1e-6, spec=spec(constraints=["x1 <= 6"])
    )
    assert con.u == pytest.approx([5.5, 0.5], abs=1e-3) and con.x[1] <= 6 + 1e-8
    held = true_optimum(
        system, obj, system.x0, n_grid=6, n_refine=1, tol=1e-6, spec=spec(fixed_inputs={"u1": 2.0})
    )
    assert held.u[1] == 2.0 and len(held.grid_u) == 6  # the held axis is not repeated
    cost = true_optimum(
        system, obj, system.x0, n_grid=6, n_refine=1, tol=1e-6, spec=spec(input_cost=[2, 0])
    )
    assert cost.u == pytest.approx([7, 3], abs=1e-3) and cost.value == pytest.approx(99, abs=1e-4)


def test_sweep_table_has_one_row_per_value_and_sees_a_wrong_model():
    system, obj = _bowl_system(), TargetState(0)
    settings = VerifySettings(1e-6, 1000.0, 5, 1, 0, 0)
    base = spec(constraints=["x1 <= 9"])

    def at(model):
        def program_at(s):
            return Programmed(None, {}, solve_spec(model, obj, BOX, s), {})

        return program_at

    values = [0.0, 2.5, 9.0]
    exact = sweep_input(system, obj, base, 0, values, at(bowl), settings)
    assert list(exact.columns) == sweep_columns(system, 0, base)
    assert exact["u0"].tolist() == values == exact["u_star_u0"].tolist()
    assert (exact["status"] == "ok").all()
    assert exact["regret"].abs().max() < 1e-6
    assert exact["u_star_u1"].to_numpy() == pytest.approx([3, 3, 0], abs=1e-4)  # 9 + u1 <= 9
    assert exact["constraint0_slack_true"].min() >= -1e-8

    def off(u):  # the model's optimum in u1 sits at 5 instead of 3
        return bowl(u) - torch.stack(
            [(u[..., 1] - 5) ** 2 - (u[..., 1] - 3) ** 2, 0 * u[..., 0], 0 * u[..., 0]], -1
        )

    wrong = sweep_input(system, obj, None, 0, [2.5], at(off), settings)
    assert wrong["u_star_u1"].iloc[0] == pytest.approx(5, abs=1e-4)
    assert wrong["regret"].iloc[0] == pytest.approx(4 / wrong["true_best"].iloc[0], rel=1e-4)


@pytest.fixture(scope="module")
def tiny_cfg():
    """The tiny job's composed config (composed once: each case below sets its keys on a
    copy, as an override would)."""
    return compose_config(["experiment=tiny"])


@pytest.mark.parametrize(
    "key, value, message",
    [
        ("constraints", ["x9 <= 2"], "program.constraints[0]: 'x9 <= 2': unknown state 'x9'"),
        ("constraints", ["x4 < 2"], "program.constraints[0]: 'x4 < 2': operator '<' is not"),
        ("constraints", ["x4 <= two"], "program.constraints[0]: 'x4 <= two': bound 'two'"),
        ("constraints", ["x4"], "program.constraints[0]: 'x4' is not of the form"),
        ("fixed_inputs", {"u1": 11}, "program.fixed_inputs.u1: 11 is outside the input box"),
        ("fixed_inputs", {"u7": 1}, "program.fixed_inputs.u7: unknown input"),
        ("fixed_inputs", [1, 2], "program.fixed_inputs: must be a mapping input -> value"),
        ("input_cost", [1, 2, 3], "program.input_cost: needs one weight per input (2"),
        ("input_cost", {"u5": 1}, "program.input_cost.u5: unknown input"),
        ("input_cost", 0.5, "program.input_cost: must be a list of 2 weights"),
        ("input_cost", ["a", 1], "program.input_cost[0]: must be a number, got 'a'"),
        ("sweep_input.input", "u9", "program.sweep_input.input: unknown input 'u9'"),
        ("sweep_input", {"input": "u1", "values": [20]}, "program.sweep_input.values[0]: 20"),
        ("sweep_input", {"input": "u1", "n": 1}, "program.sweep_input.n: must be >= 2"),
    ],
)
def test_bad_spec_settings_are_refused_naming_the_key(tiny_cfg, store, key, value, message):
    cfg = tiny_cfg.copy()
    OmegaConf.update(cfg, "tracking.tracking_uri", store)
    OmegaConf.update(cfg, f"program.{key}", value, merge=True)
    with pytest.raises(ConfigError) as err:
        validate(cfg)
    assert str(err.value).startswith(message), str(err.value)


def test_a_swept_input_cannot_be_held(store):
    ov = ["experiment=tiny", "program.fixed_inputs={u1:2}", "program.sweep_input.input=u1"]
    with pytest.raises(ConfigError, match=r"^program.sweep_input.input: u1 is also in"):
        validate(compose_config([*ov, f"tracking.tracking_uri={store}"]))


def test_no_spec_keys_leave_the_plain_program(tiny_cfg, store):
    cfg = tiny_cfg.copy()
    OmegaConf.update(cfg, "tracking.tracking_uri", store)
    v = validate(cfg)
    assert v.spec is None and v.sweep is None


@pytest.mark.slow
def test_a_job_with_a_constraint_and_a_sweep_logs_both(store, tmp_path):
    run_job(
        compose_config(
            [
                "experiment=tiny",
                'program.constraints=["x4 <= 0.5"]',
                "program.sweep_input={input:u1,values:[5,10]}",
                "program.verify.n_refine=0",
                "tracking.run_name=spec",
                f"tracking.tracking_uri={store}",
            ]
        )
    )
    client = mlflow.MlflowClient(store)
    exp = client.get_experiment_by_name("ssprog").experiment_id
    (run,) = client.search_runs([exp])
    m, rid = run.data.metrics, run.info.run_id
    assert run.info.status == "FINISHED"
    prog = json.loads(
        Path(client.download_artifacts(rid, "programming.json", str(tmp_path))).read_text()
    )
    (c,) = prog["spec"]["constraints_at_u_star"]
    assert c["constraint"] == "x4 <= 0.5"
    assert c["slack_true"] == pytest.approx(0.5 - prog["true_steady_state_at_u_star"][4])
    assert m["constraint0_slack_true"] == pytest.approx(c["slack_true"])
    assert m["constraints_satisfied"] == float(c["slack_true"] >= 0)
    assert prog["true_optimum_steady_state"][4] <= 0.5  # the true optimum is constrained too
    table = pd.read_csv(client.download_artifacts(rid, "sweep_input.csv", str(tmp_path)))
    assert table["u1"].tolist() == [5.0, 10.0]
    assert table["status"].str.match(r"^(ok$|refused: |no steady state: )").all()
    ok = table["status"] == "ok"  # the tiny model may find no feasible u0 at some u1
    assert ok.any() and (table.loc[ok, "u_star_u1"] == table.loc[ok, "u1"]).all()
    assert m["sweep_input_points_ok"] == ok.sum()
    assert m["sweep_input_max_regret"] == pytest.approx(table.loc[ok, "regret"].max())
    figs = {a.path for a in client.list_artifacts(rid, "figures")}
    assert "figures/sweep_input.png" in figs
    assert "x4 <= 0.5" in run.data.tags["mlflow.note.content"]
