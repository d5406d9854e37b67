"""Robust steady-state programs over model ensembles, on ensembles with known answers.

Members are hand-built `KoopmanModel`s with identity state lifts and psi_u(v) = [v, v^2, 1]
(identity scalers), so x_e = (I - Kx)^-1 Ku psi_u(u) is known in closed form. The ensemble
J_k(u) = c + (b + e_k alpha) . u - q . u^2 with e = (-1, 0, 1) has mean c + b.u - q.u^2,
std (ddof 0) sqrt(2/3) |alpha.u| and worst member e = -1, so on a box with alpha.u >= 0:
mean: u_j = b_j / (2 q_j); lcb: (b_j - kappa sqrt(2/3) alpha_j) / (2 q_j); worst:
(b_j - alpha_j) / (2 q_j).
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from ssprog.data import Standardizer
from ssprog.models.koopman import KoopmanModel
from ssprog.programming import AssumptionViolation, SteadyStateMap, TargetState, solve_program
from ssprog.programming.robust import (
    EnsembleSteadyStateMap,
    RobustObjective,
    interval_coverage,
    predicted_intervals,
    solve_robust_program,
)
from ssprog.stages.ensemble import program_ensemble, u_star_trust
from ssprog.stages.program import ProgramSettings

E = (-1.0, 0.0, 1.0)
A_MEMBERS = (0.2, 0.5, 0.8)  # each member's Kx: the steady state goes through (1 - a)^-1


def quad_member(a: float, b, q, c: float, sign: float = 1.0) -> SteadyStateMap:
    """x_e = sign * (c + b.u - q.u^2) from x+ = a x + Ku psi_u(u)."""
    b, q = np.atleast_1d(np.asarray(b, float)), np.atleast_1d(np.asarray(q, float))
    coef = sign * np.concatenate([b, -q, [c]])
    model = KoopmanModel(
        Kx=torch.tensor([[a]], dtype=torch.float64),
        Ku=torch.tensor((1 - a) * coef[None]),
        lift_x=lambda z: z,
        lift_u=lambda v: torch.cat([v, v**2, torch.ones_like(v[..., :1])], -1),
        x_scaler=Standardizer.identity(1),
        u_scaler=Standardizer.identity(len(b)),
        n_states=1,
        n_inputs=len(b),
    )
    return SteadyStateMap(model)


def quad_ensemble(b, q, alpha, c: float = 1.0, sign: float = 1.0) -> list[SteadyStateMap]:
    b, alpha = np.asarray(b, float), np.asarray(alpha, float)
    return [quad_member(a, b + e * alpha, q, c, sign) for a, e in zip(A_MEMBERS, E, strict=True)]


def expected(rule: str, b, q, alpha, kappa: float) -> np.ndarray:
    b, q, alpha = (np.asarray(x, float) for x in (b, q, alpha))
    shift = {"mean": 0.0, "lcb": kappa * np.sqrt(2 / 3), "worst": 1.0}[rule]
    return (b - shift * alpha) / (2 * q)


CASES = {  # name: (b, q, alpha, box)
    "1d": ([4.0], [1.0], [2.0], [(0.0, 4.0)]),
    "2d": ([4.0, 3.0], [1.0, 0.5], [2.0, 1.0], [(0.0, 4.0), (0.0, 4.0)]),
}


@pytest.mark.parametrize("sense", ["max", "min"])
@pytest.mark.parametrize("rule", ["mean", "lcb", "worst"])
@pytest.mark.parametrize("case", list(CASES))
def test_each_rule_finds_its_closed_form_optimum(case, rule, sense):
    """min: the members are negated and J minimised, the mirror image: the same u*."""
    b, q, alpha, box = CASES[case]
    kappa = 1.0
    sign = 1.0 if sense == "max" else -1.0
    members = quad_ensemble(b, q, alpha, sign=sign)
    res = solve_robust_program(members, TargetState(0, sense=sense), box, rule, kappa)
    np.testing.assert_allclose(res.u_star, expected(rule, b, q, alpha, kappa), atol=1e-5)
    u = res.u_star
    J = sign * np.array([1.0 + (np.array(b) + e * np.array(alpha)) @ u - q @ u**2 for e in E])
    np.testing.assert_allclose(res.member_j, J, rtol=1e-9, atol=1e-9)
    spread = np.std(J)
    robust = {
        "mean": J.mean(),
        "lcb": J.mean() - sign * kappa * spread,
        "worst": J.min() if sense == "max" else J.max(),
    }[rule]
    assert res.robust_value == pytest.approx(robust, abs=1e-9)
    assert res.interval == pytest.approx((J.min(), J.max()), abs=1e-9)
    assert res.j_mean == pytest.approx(J.mean()) and res.j_std == pytest.approx(spread)
    own = np.array([np.array(b) + e * np.array(alpha) for e in E]) / (2 * np.array(q))
    np.testing.assert_allclose(res.member_u_star, own, atol=1e-5)
    assert np.all(res.member_gap >= -1e-9)


def test_rules_give_different_optima():
    b, q, alpha, box = CASES["1d"]
    stars = [
        solve_robust_program(quad_ensemble(b, q, alpha), TargetState(0), box, r).u_star[0]
        for r in ("mean", "lcb", "worst")
    ]
    assert stars[0] > stars[1] + 0.5 > stars[2] + 0.5  # 2 > 1.18 > 1


def linear_member(slope: float, offset: float, sign: float = 1.0) -> SteadyStateMap:
    """x_e = sign * (offset + slope u) (1-D input)."""
    return quad_member(0.5, [slope], [0.0], offset, sign)


@pytest.mark.parametrize("sense", ["max", "min"])
def test_worst_case_at_a_crossing_of_two_members(sense):
    """J_1 = u, J_2 = 2 - 2u on [0, 1]: min_k J_k has its kink, and its maximum, at u = 2/3
    (the epigraph form finds it exactly); the mean 1 - u/2 is best at u = 0."""
    sign = 1.0 if sense == "max" else -1.0
    members = [linear_member(1.0, 0.0, sign), linear_member(-2.0, 2.0, sign)]
    obj = TargetState(0, sense=sense)
    worst = solve_robust_program(members, obj, [(0.0, 1.0)], "worst")
    np.testing.assert_allclose(worst.u_star, [2 / 3], atol=1e-7)
    assert worst.robust_value == pytest.approx(sign * 2 / 3, abs=1e-7)
    assert worst.interval == pytest.approx((sign * 2 / 3, sign * 2 / 3), abs=1e-6)
    assert all("level" in s for s in worst.program.starts if s["u"] is not None)
    mean = solve_robust_program(members, obj, [(0.0, 1.0)], "mean")
    np.testing.assert_allclose(mean.u_star, [0.0], atol=1e-9)
    assert mean.program.active_bounds == ["u0=low"]
    lcb = solve_robust_program(members, obj, [(0.0, 1.0)], "lcb", kappa=0.2)
    np.testing.assert_allclose(lcb.u_star, [0.0], atol=1e-9)  # slope -1/2 + 3 kappa / 2 < 0


@pytest.mark.parametrize("rule", ["mean", "lcb", "worst"])
def test_single_member_ensemble_is_the_plain_program(rule):
    b, q, alpha, box = CASES["2d"]
    member = quad_member(0.3, b, q, 1.0)
    plain = solve_program(member, TargetState(0), box)
    res = solve_robust_program([member], TargetState(0), box, rule, kappa=2.0)
    np.testing.assert_allclose(res.u_star, plain.u_star, atol=1e-6)
    assert res.robust_value == pytest.approx(plain.j_pred, abs=1e-9)
    np.testing.assert_allclose(res.member_u_star[0], plain.u_star, atol=1e-12)
    assert res.j_std == 0.0


def test_member_breaking_assumption2_is_refused_by_index():
    good = quad_member(0.5, [1.0], [0.0], 0.0)
    at_one = quad_member(0.5, [1.0], [0.0], 0.0)
    at_one.model.Kx = torch.tensor([[1.0]])
    with pytest.raises(AssumptionViolation, match=r"member 1: Assumption 2 fails") as info:
        solve_robust_program([good, at_one, good], TargetState(0), [(0.0, 1.0)])
    assert "member 0" not in str(info.value) and "member 2" not in str(info.value)
    unstable = quad_member(0.5, [1.0], [0.0], 0.0)
    unstable.model.Kx = torch.tensor([[1.2]])
    with pytest.raises(AssumptionViolation, match=r"member 0: learned model is unstable.*member 2"):
        solve_robust_program([unstable, good, at_one], TargetState(0), [(0.0, 1.0)], "worst")


def _settings(refused_members: str) -> ProgramSettings:
    return ProgramSettings(1.0, None, 11, 3, 1e-10, 50, refused_members=refused_members)


def test_a_refused_member_fails_the_ensemble_or_is_dropped_and_named():
    b, q, alpha, box = CASES["2d"]
    system = SimpleNamespace(
        input_bounds=box,
        input_low=np.array([lo for lo, _ in box]),
        input_high=np.array([hi for _, hi in box]),
        conservation_laws=lambda: None,
    )
    good = [mm.model for mm in quad_ensemble(b, q, alpha)]
    bad = quad_member(0.5, b, q, 1.0).model
    bad.Kx = torch.tensor([[1.2]], dtype=torch.float64)
    models = [good[0], bad, good[1], good[2]]
    with pytest.raises(AssumptionViolation, match=r"1 member\(s\) refused; member 1: .*unstable"):
        program_ensemble(models, system, TargetState(0), _settings("fail"), "lcb", 1.0)
    got = program_ensemble(models, system, TargetState(0), _settings("drop"), "lcb", 1.0)
    alone = solve_robust_program(quad_ensemble(b, q, alpha), TargetState(0), box, "lcb", 1.0)
    np.testing.assert_allclose(got.u_star, alone.u_star, atol=1e-9)
    np.testing.assert_allclose(got.u_star, expected("lcb", b, q, alpha, 1.0), atol=1e-4)
    assert got.robust.members == [0, 2, 3] and list(got.robust.refused) == [1]
    assert got.solution["ensemble_members_refused"] == 1.0
    assert got.solution["ensemble_size"] == 3.0
    assert got.robust.to_dict()["members"] == [0, 2, 3]
    trust = u_star_trust(got, np.inf, 0.0)  # only the refusal can make it doubtful
    assert trust.verdict == "doubtful" and "1 of 4 members refused (member 1)" in trust.tag()
    whole = program_ensemble(good, system, TargetState(0), _settings("drop"), "lcb", 1.0)
    assert not whole.robust.refused and "ensemble_members_refused" not in whole.solution
    assert u_star_trust(whole, np.inf, 0.0).verdict == "ok"
    with pytest.raises(AssumptionViolation, match=r"2 member\(s\) refused; member 0: .*member 1: "):
        program_ensemble([bad, bad], system, TargetState(0), _settings("drop"), "lcb", 1.0)


def sep_ux_member(gamma: float) -> SteadyStateMap:
    """x+ = gamma u x + u: A(u) = gamma u, x_e = u / (1 - gamma u)."""
    model = KoopmanModel(
        Kx=torch.zeros(1, 1),
        Ku=torch.tensor([[1.0, 0.0]]),
        Kxu=torch.tensor([[gamma, 0.0]], dtype=torch.float64),
        mixed="sep_ux",
        lift_x=lambda z: z,
        lift_u=lambda v: torch.cat([v, torch.ones_like(v[..., :1])], -1),
        x_scaler=Standardizer.identity(1),
        u_scaler=Standardizer.identity(1),
        n_states=1,
        n_inputs=1,
    )
    return SteadyStateMap(model)


@pytest.mark.parametrize("rule", ["mean", "worst"])
def test_every_members_stability_constraint_is_imposed(rule):
    """rho(A(u)) = gamma u <= 1 - margin: u <= 0.889 for gamma 0.9, u <= 2/3 for gamma 1.2
    (whose pole 1/1.2 lies in the box); x_e grows in u, so the robust u* is 2/3."""
    members = [sep_ux_member(0.9), sep_ux_member(1.2)]
    res = solve_robust_program(members, TargetState(0), [(0.1, 1.0)], rule, margin=0.2)
    np.testing.assert_allclose(res.u_star, [2 / 3], atol=1e-7)
    np.testing.assert_allclose(res.member_u_star[:, 0], [0.8 / 0.9, 2 / 3], atol=1e-7)
    np.testing.assert_allclose(res.member_j, [(2 / 3) / 0.4, (2 / 3) / 0.2], rtol=1e-6)


def test_ensemble_map_stacks_members_and_differentiates():
    b, q, alpha, _ = CASES["1d"]
    ens = EnsembleSteadyStateMap(quad_ensemble(b, q, alpha))
    assert ens.numpy(np.array([[1.0], [2.0]])).shape == (3, 2, 1)
    obj = RobustObjective(TargetState(0), "lcb", kappa=1.5)
    u = torch.tensor([1.3], dtype=torch.float64, requires_grad=True)
    (g,) = torch.autograd.grad(obj.loss(ens(u)), u)
    slope = b[0] - 2 * q[0] * 1.3 - 1.5 * np.sqrt(2 / 3) * alpha[0]  # d lcb / du
    assert float(g) == pytest.approx(-slope, rel=1e-10)
    assert torch.autograd.gradcheck(lambda v: obj.loss(ens(v)), (u,))
    assert isinstance(obj.value(ens.numpy(np.array([1.3]))), np.ndarray)


def test_bad_rule_kappa_and_mismatched_members_are_refused():
    members = quad_ensemble([1.0], [1.0], [0.5])
    with pytest.raises(ValueError, match="program.robust"):
        solve_robust_program(members, TargetState(0), [(0.0, 1.0)], "median")
    with pytest.raises(ValueError, match="program.kappa"):
        solve_robust_program(members, TargetState(0), [(0.0, 1.0)], "lcb", kappa=-1.0)
    with pytest.raises(ValueError, match="member 1"):
        EnsembleSteadyStateMap([members[0], quad_member(0.5, [1.0, 1.0], [0.0, 0.0], 0.0)])


def test_interval_coverage_counts_true_values_inside():
    b, q, alpha, _ = CASES["1d"]
    members = quad_ensemble(b, q, alpha)
    U = np.linspace(0.5, 3.5, 7)[:, None]
    iv = predicted_intervals(members, TargetState(0), U)
    mean = 1.0 + b[0] * U[:, 0] - q[0] * U[:, 0] ** 2
    np.testing.assert_allclose(iv, mean[:, None] + np.outer(alpha[0] * U[:, 0], [-1, 1]))
    assert interval_coverage(iv, mean) == 1.0
    assert interval_coverage(iv, iv[:, 1] + 1.0) == 0.0
    truth = np.where(np.arange(7) < 3, mean, iv[:, 0] - 1e-3)
    assert interval_coverage(iv, truth) == pytest.approx(3 / 7)
    assert interval_coverage(iv, truth, atol=1e-2) == 1.0
    assert interval_coverage(iv, np.where(np.arange(7) < 3, mean, np.nan)) == 1.0
    assert np.isnan(interval_coverage(iv, np.full(7, np.nan)))
    with pytest.raises(ValueError, match="7 intervals but 6"):
        interval_coverage(iv, mean[:6])
