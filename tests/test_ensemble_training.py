"""Grouped (batched) training of K deepDMD members against each member's own loss and fit."""

from __future__ import annotations

import copy

import pytest
import torch

from ssprog.data import Standardizer
from ssprog.models.deepdmd import DeepKoopman
from ssprog.models.ensemble import GroupedDeepKoopman, ensemble_epoch

SMALL = {"n_lift_x": 3, "n_lift_u": 2, "width": 8, "depth": 2, "horizon": 4}


def members(k: int = 3, **kw) -> list[DeepKoopman]:
    out = []
    for i in range(k):
        torch.manual_seed(i)
        net = DeepKoopman(2, 1, **{**SMALL, **kw}).double()
        if net.Kxu is not None:  # sep_ux starts at K_xu = 0: give the mixed term a value
            with torch.no_grad():
                net.Kxu.normal_(0.0, 0.3)
        if net.conserve:  # z0 + z1 conserved
            net.set_conserved(torch.tensor([[1.0, 1.0]]))
        if net.rest_weight > 0:  # each member its own rest states (as on its own bootstrap)
            gen = torch.Generator().manual_seed(10 + i)
            net.set_rest_states(torch.randn(4, 2, generator=gen), torch.randn(4, 1, generator=gen))
        out.append(net)
    return out


def windows(b: int = 6, h: int = 5, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    z = torch.randn(b, h + 1, 2, generator=gen, dtype=torch.float64)
    return z, torch.randn(b, h, 1, generator=gen, dtype=torch.float64)


OPTIONS = [
    {},
    {"stability_weight": 1.0, "stability_radius": 0.5, "lambda1": 0.1, "lambda2": 1e-3},
    {"stability_weight": 2.0, "stability_radius": 0.5, "stability_penalty": "linear"},
    {"depth": 0, "n_lift_u": 0, "input_constant": False, "multistep_weight": 0.0},
    {"activation": "tanh", "n_lift_x": 0},
    {"mixed": "sep_ux", "stability_radius": 0.5},  # the smooth bound on A(u), auto weight
    {"mixed": "sep_ux", "mixed_inputs": 2, "stability_weight": 0.0, "lambda1": 0.1},
    {
        "mixed": "sep_ux",
        "stability_weight": 3.0,
        "stability_radius": 0.3,
        "stability_penalty": "linear",
    },
    {"conserve": True},
    # the promoter preset's terms: conservation, the exact penalty on the class, rest states
    {
        "conserve": True,
        "rest_weight": 0.7,
        "stability_weight": 2.0,
        "stability_radius": 0.5,
        "stability_penalty": "linear",
    },
    {"rest_weight": 1.0, "n_lift_u": 0},
]


@pytest.mark.parametrize("share_lifts", [True, False])
@pytest.mark.parametrize("kw", OPTIONS)
def test_grouped_terms_and_gradients_are_each_members_own(kw, share_lifts):
    nets = members(**kw)
    grouped = GroupedDeepKoopman(copy.deepcopy(nets), share_lifts=share_lifts)
    z, v = windows()
    terms = grouped.loss_terms(z, v)
    for k, net in enumerate(nets):
        own = net.loss(z, v)
        for name in ("one_step", "multistep", "stability", "rest"):
            if name in own:
                assert float(terms[name][k]) == pytest.approx(float(own[name]), rel=1e-12)
        assert float(terms["loss"][k]) == pytest.approx(float(own["loss"]), rel=1e-12)
        own["loss"].backward()
    terms["loss"].sum().backward()
    for k, net in enumerate(nets):
        torch.testing.assert_close(grouped.Kx.grad[k], net.Kx.grad, rtol=1e-10, atol=1e-12)
        torch.testing.assert_close(grouped.Ku.grad[k], net.Ku.grad, rtol=1e-10, atol=1e-12)
        if net.Kxu is not None:
            torch.testing.assert_close(grouped.Kxu.grad[k], net.Kxu.grad, rtol=1e-10, atol=1e-12)
        if net.phi_u is not None:
            got = grouped.phi_u.weight[0].grad[k].mT
            torch.testing.assert_close(got, net.phi_u[0].weight.grad, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("kw", [{}, {"mixed": "sep_ux", "stability_radius": 0.5}])
def test_per_member_windows(kw):
    nets = members(**kw)
    grouped = GroupedDeepKoopman(copy.deepcopy(nets))
    data = [windows(seed=s) for s in range(3)]
    z, v = torch.stack([d[0] for d in data]), torch.stack([d[1] for d in data])
    own = torch.stack([n.loss(*d)["loss"] for n, d in zip(nets, data, strict=True)])
    torch.testing.assert_close(grouped.losses(z, v), own, rtol=1e-12, atol=0)


@pytest.mark.parametrize("kw", [{}, {"mixed": "sep_ux", "stability_radius": 0.5}])
def test_grouped_epochs_equal_sequential_adam_fits(kw):
    """Adam is elementwise: one Adam on the grouped weights is K separate Adams."""
    nets = members(**kw)
    grouped = GroupedDeepKoopman(copy.deepcopy(nets))
    z, v = windows(b=24)
    batches = list(torch.randperm(24, generator=torch.Generator().manual_seed(1)).split(8))
    opt = torch.optim.Adam(grouped.parameters(), lr=1e-2)
    for _ in range(3):
        means = ensemble_epoch(grouped, opt, z, v, batches)
    for k, net in enumerate(nets):
        seq_opt = torch.optim.Adam(net.parameters(), lr=1e-2)
        for _ in range(3):
            total = 0.0
            for idx in batches:
                loss = net.loss(z[idx], v[idx])["loss"]
                seq_opt.zero_grad()
                loss.backward()
                seq_opt.step()
                total += float(loss) * len(idx)
        assert float(means[k]) == pytest.approx(total / 24, rel=1e-9)
    back = grouped.write_back()
    for mine, ref in zip(back, nets, strict=True):
        for p, q in zip(mine.parameters(), ref.parameters(), strict=True):
            torch.testing.assert_close(p, q, rtol=1e-9, atol=1e-11)
    km = back[0].to_koopman(Standardizer.identity(2), Standardizer.identity(1))
    torch.testing.assert_close(km.Kx, nets[0].Kx.detach(), rtol=1e-9, atol=1e-11)


def test_ungroupable_members_are_refused_naming_member_and_option():
    nets = members(2)
    with pytest.raises(ValueError, match="member 1: .*model.mixed=full"):
        GroupedDeepKoopman([nets[0], DeepKoopman(2, 1, mixed="full", **SMALL).double()])
    with pytest.raises(ValueError, match="member 1: its architecture or loss differs"):
        GroupedDeepKoopman([nets[0], DeepKoopman(2, 1, mixed="sep_ux", **SMALL).double()])
    with pytest.raises(ValueError, match="member 1: its architecture or loss differs"):
        GroupedDeepKoopman([nets[0], DeepKoopman(2, 1, **{**SMALL, "width": 9}).double()])
    with pytest.raises(ValueError, match="member 1: its architecture or loss differs"):
        GroupedDeepKoopman([nets[0], DeepKoopman(2, 1, **{**SMALL, "lambda1": 0.5}).double()])
    with pytest.raises(ValueError, match="at least one member"):
        GroupedDeepKoopman([])


def test_non_finite_member_loss_stops_the_epoch_naming_it():
    nets = members()
    with torch.no_grad():
        nets[2].Kx.fill_(float("nan"))
    grouped = GroupedDeepKoopman(nets)
    z, v = windows()
    opt = torch.optim.Adam(grouped.parameters())
    with pytest.raises(FloatingPointError, match=r"member\(s\) \[2\]"):
        ensemble_epoch(grouped, opt, z, v, [torch.arange(6)])
