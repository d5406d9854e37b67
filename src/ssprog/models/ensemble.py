"""K `DeepKoopman` members trained as one batched model (a deep ensemble in one pass).

`GroupedDeepKoopman` holds the members' weights with a leading member axis (K, ...): every
dense layer is one batched matmul over the members and Kx, Ku are (K, nL, nL), (K, nL, mL), so
one forward / backward pass serves all K members. The members stay independent: the summed
loss has as gradient on member k's slice exactly member k's own gradient, and Adam
(elementwise) on the grouped parameters is K separate Adams. Its loss terms are those of
`DeepKoopman.loss` (checked against it in the tests), except that the multi-step rollout
reuses the one-step term's lifts psi_x(z_0), psi_u(v) instead of recomputing them (the same
values; ``share_lifts=False`` recomputes them, as `DeepKoopman.loss` does).

The additive and the bilinear form are grouped (``mixed='none'`` or ``'sep_ux'``: K_xu
(K, nL, k nL) and A(u) = Kx + sum_j u_j K_j per member; no fixed dictionaries), the additive
form also with ``conserve`` (the members' common conservation projector) and ``rest_weight``;
``stability_weight`` (sep_ux: the smooth bound on A(u) at the batch's inputs and box corners;
with ``conserve``: rho of Kx on the class), ``lambda1``, ``lambda2`` are. The job trains
ensembles with it (`ssprog.training.ensemble.fit_grouped`, ``model.ensemble_training``).
Measured on the default IFFL job against K sequential fits and against `torch.func.vmap` over
stacked parameters in ``benchmarks/ensemble_training.py``.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import torch
from torch import nn

from ssprog.models.deepdmd import (
    DeepKoopman,
    class_radius,
    input_box,
    rest_gap,
    spectral_bound,
)
from ssprog.models.koopman import mixed_features

#: the mixed forms `GroupedDeepKoopman` takes
GROUPED_FORMS = ("none", "sep_ux")

#: `GroupedDeepKoopman._net_rows` lifts only the distinct rows where they are at most this
#: fraction of a member's rows (else sorting them would cost more than it saves)
UNIQUE_FRACTION = 0.8

SHARED_SETTINGS = (
    "n_states",
    "horizon",
    "input_constant",
    "multistep_weight",
    "lambda1",
    "lambda2",
    "stability_weight",
    "stability_radius",
    "stability_penalty",
    "mixed",
    "mixed_inputs",
    "conserve",
    "rest_weight",
)


def check_groupable(members: Sequence[DeepKoopman]) -> None:
    """Raise `ValueError` naming the option or member that `GroupedDeepKoopman` cannot take."""
    if not members:
        raise ValueError("an ensemble needs at least one member")
    for k, m in enumerate(members):
        bad = [
            name
            for name, off in (
                (f"model.mixed={m.mixed}", m.mixed in GROUPED_FORMS),
                (f"model.conserve with model.mixed={m.mixed}", not m.conserve or m.mixed == "none"),
                (
                    f"model.rest_weight with model.mixed={m.mixed}",
                    not m.rest_weight or m.mixed == "none",
                ),
                ("model.x_observables", not len(m.dictionary.parts)),
                ("model.u_observables", not len(m.u_dictionary.parts)),
            )
            if not off
        ]
        if bad:
            raise ValueError(
                f"ensemble member {k}: grouped training takes the additive and sep_ux forms "
                f"(conserve and rest_weight: additive only), not {', '.join(bad)}"
            )
    shapes = [{n: tuple(p.shape) for n, p in m.named_parameters()} for m in members]
    settings = [_settings(m) for m in members]
    for k in range(1, len(members)):
        same_class = not members[0].conserve or torch.equal(
            members[k].conserved_projector, members[0].conserved_projector
        )
        if shapes[k] != shapes[0] or settings[k] != settings[0] or not same_class:
            raise ValueError(
                f"ensemble member {k}: its architecture or loss differs from member 0's"
            )


def _settings(m: DeepKoopman) -> tuple:
    """The loss settings and activation types that members must share."""
    acts = [type(layer) for net in (m.phi_x, m.phi_u) if net is not None for layer in net]
    return (*(getattr(m, name) for name in SHARED_SETTINGS), *acts)


def distinct_rows(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor] | None:
    """The distinct rows of x (..., d) and the index of each row among them (x's leading
    shape, flattened), by a hash of the rows' bits (a 1-d sort, much faster than
    ``torch.unique(dim=0)``), checked exactly: None if two distinct rows shared a hash."""
    rows = x.reshape(-1, x.shape[-1]).contiguous()
    ints = {torch.float32: torch.int32, torch.float64: torch.int64}.get(rows.dtype)
    if ints is None:
        return None
    bits = rows.view(ints).to(torch.int64)
    mult = torch.tensor(0x9E3779B97F4A7C15 - 2**64, dtype=torch.int64)  # odd: wraps in int64
    key = torch.zeros(len(rows), dtype=torch.int64)
    for j in range(bits.shape[1]):
        key = (key ^ bits[:, j]) * mult
    keys, inv = torch.unique(key, return_inverse=True)
    first = torch.full((len(keys),), len(rows), dtype=torch.int64)
    first = first.scatter_reduce(0, inv, torch.arange(len(rows)), "amin")
    uniq = rows[first]
    if not torch.equal(uniq[inv], rows):  # a collision: not worth resolving
        return None
    return uniq, inv


class GroupedDense(nn.Module):
    """K copies of one `nn.Sequential` dense network as batched matmuls: weights (K, in, out)."""

    def __init__(self, nets: Sequence[nn.Sequential]) -> None:
        super().__init__()
        idx = [i for i, layer in enumerate(nets[0]) if isinstance(layer, nn.Linear)]
        self.weight = nn.ParameterList(
            nn.Parameter(torch.stack([n[i].weight.detach().mT for n in nets]).contiguous())
            for i in idx
        )
        self.bias = nn.ParameterList(
            nn.Parameter(torch.stack([n[i].bias.detach() for n in nets])[:, None].clone())
            for i in idx
        )
        self.act = copy.deepcopy(nets[0][1]) if len(idx) > 1 else nn.Identity()
        self._idx = idx

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x (1 or K, N, in) -> (K, N, out)."""
        for j, (w, b) in enumerate(zip(self.weight, self.bias, strict=True)):
            x = torch.baddbmm(b, x.expand(w.shape[0], -1, -1), w) if j == 0 else x @ w + b
            if j < len(self.weight) - 1:
                x = self.act(x)
        return x

    @torch.no_grad()
    def write_back(self, nets: Sequence[nn.Sequential]) -> None:
        """Copy member k's slice into ``nets[k]``."""
        for k, net in enumerate(nets):
            for j, i in enumerate(self._idx):
                net[i].weight.copy_(self.weight[j][k].mT)
                net[i].bias.copy_(self.bias[j][k, 0])


class GroupedDeepKoopman(nn.Module):
    """K additive or ``sep_ux`` `DeepKoopman` members (same architecture and loss settings) as
    one module."""

    def __init__(
        self, members: Sequence[DeepKoopman], share_lifts: bool = True, unique_rows: bool = True
    ) -> None:
        super().__init__()
        check_groupable(members)
        self.members, self.share_lifts = list(members), share_lifts
        self.unique_rows = unique_rows  # `_net_rows`: each distinct row through the net once
        m0 = self.members[0]
        for name in SHARED_SETTINGS:
            setattr(self, name, getattr(m0, name))
        self.Kx = nn.Parameter(torch.stack([m.Kx.detach() for m in members]).clone())
        self.Ku = nn.Parameter(torch.stack([m.Ku.detach() for m in members]).clone())
        self.Kxu = None
        if self.mixed == "sep_ux":
            self.Kxu = nn.Parameter(torch.stack([m.Kxu.detach() for m in members]).clone())
        self.phi_x = GroupedDense([m.phi_x for m in members]) if m0.phi_x is not None else None
        self.phi_u = GroupedDense([m.phi_u for m in members]) if m0.phi_u is not None else None
        if self.conserve:  # the members' common projector onto the conserved directions
            self.register_buffer("projector", m0._projector().clone(), persistent=False)
            self.register_buffer("class_basis", m0.class_basis().clone(), persistent=False)

    def __len__(self) -> int:
        return len(self.members)

    def _lift(self, x: torch.Tensor, net: GroupedDense | None, const: bool) -> torch.Tensor:
        """[x; net(x) (; 1)] for x (B, T, d) shared or (K, B, T, d) per member: (K, B, T, .)."""
        K, lead = len(self), x.shape[-3:-1]
        flat = x.reshape(-1 if x.ndim == 4 else 1, lead.numel(), x.shape[-1]).expand(K, -1, -1)
        if net is not None:
            parts = [flat, self._net_rows(net, flat[:1] if x.ndim == 3 else flat)]
        else:
            parts = [flat]
        if const:
            parts.append(torch.ones_like(flat[..., :1]))
        return torch.cat(parts, -1).reshape(K, *lead, -1)

    def _net_rows(self, net: GroupedDense, rows: torch.Tensor) -> torch.Tensor:
        """``net`` on rows (1 or K, N, d) of data: (K, N, out). With ``unique_rows``, where
        fewer than `UNIQUE_FRACTION` of the rows (over all members) are distinct, each
        distinct row goes through the net once and the outputs are gathered back: the same
        values and gradients (up to summation order), fewer network evaluations. Windows
        overlap (each state sits in up to ``horizon`` + 1 of them) and step inputs repeat
        along a window."""
        found = None if not self.unique_rows or rows.requires_grad else distinct_rows(rows)
        if found is None or len(found[0]) > UNIQUE_FRACTION * rows.shape[1]:
            return net(rows)
        uniq, inv = found
        out = net(uniq[None])  # (K, U, out)
        inv = inv.reshape(rows.shape[:2])
        if rows.shape[0] == 1:
            return out[:, inv[0]]
        return torch.gather(out, 1, inv[..., None].expand(-1, -1, out.shape[-1]))

    def psi_x(self, z: torch.Tensor) -> torch.Tensor:
        """State observables [z; phi_x(z)] per member: (K, B, T, nL)."""
        return self._lift(z, self.phi_x, False)

    def psi_u(self, v: torch.Tensor) -> torch.Tensor:
        """Input observables [v; phi_u(v) (; 1)] per member: (K, B, T, mL)."""
        return self._lift(v, self.phi_u, self.input_constant)

    @staticmethod
    def apply_blocks(x: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
        """x (K, B, T, a) @ K^T per member (K, b, a): (K, B, T, b)."""
        k, b, t, a = x.shape
        return torch.bmm(x.reshape(k, b * t, a), K.mT).reshape(k, b, t, -1)

    def mixed_term(self, psi: torch.Tensor, pu: torch.Tensor) -> torch.Tensor:
        """``sep_ux``'s K_xu M_u(u) psi_x per member for psi (K, B, T, nL) and the lifted
        inputs pu (K, B, T, mL): (K, B, T, nL)."""
        feats = mixed_features("sep_ux", psi, pu[..., : self.mixed_inputs])
        return self.apply_blocks(feats, self.Kxu)

    def rollout(
        self, psi0: torch.Tensor, drive: torch.Tensor, pu: torch.Tensor | None = None
    ) -> torch.Tensor:
        """States (K, B, H, n) from lifted psi0 (K, B, nL) under Ku psi_u terms (K, B, H, nL)
        (``sep_ux``: and the lifted inputs pu (K, B, H, mL) of its mixed term)."""
        psi, out, KxT = psi0, [], self.Kx.mT
        # unbind, not drive[:, :, k]: one gradient buffer for the H slices, not H zero-filled
        pus = pu.unbind(2) if self.Kxu is not None else [None] * drive.shape[2]
        for dk, pk in zip(drive.unbind(2), pus, strict=True):
            nxt = torch.bmm(psi, KxT) + dk
            if pk is not None:
                nxt = nxt + self.mixed_term(psi[:, :, None], pk[:, :, None])[:, :, 0]
            psi = self._conserved(nxt, psi)
            out.append(psi[..., : self.n_states])
        return torch.stack(out, 2)

    def _conserved(self, out: torch.Tensor, psi: torch.Tensor) -> torch.Tensor:
        """``conserve``: (I - P) out + P psi, the totals of psi carried over exactly (as
        `DeepKoopman.step`); out itself otherwise."""
        if not self.conserve:
            return out
        return out - (out - psi) @ self.projector.to(out.dtype)

    def transitions(self, v: torch.Tensor) -> torch.Tensor:
        """``sep_ux``'s A(v) = Kx + K_xu M_u(v) per member at scaled inputs v (K, N, m):
        (K, N, nL, nL)."""
        K, nl, k = len(self), self.Kx.shape[-1], self.mixed_inputs
        pu = self.psi_u(v[:, :, None])[:, :, 0, :k]  # (K, N, k)
        blocks = self.Kxu.reshape(K, nl, k, nl).transpose(1, 2)  # (K, k, nL, nL)
        return self.Kx[:, None] + torch.einsum("knj,kjab->knab", pu, blocks)

    def loss_terms(self, z: torch.Tensor, v: torch.Tensor) -> dict[str, torch.Tensor]:
        """`DeepKoopman.loss`'s terms per member ((K,) each) on windows z (B, H + 1, n),
        v (B, H, m) shared by all members, or (K, B, ...) each member its own."""
        psi, pu = self.psi_x(z), self.psi_u(v)
        drive = self.apply_blocks(pu, self.Ku)
        pred = self.apply_blocks(psi[:, :, :-1], self.Kx) + drive
        if self.Kxu is not None:
            pred = pred + self.mixed_term(psi[:, :, :-1], pu)
        pred = self._conserved(pred, psi[:, :, :-1])
        terms = {"one_step": (psi[:, :, 1:] - pred).pow(2).mean((1, 2, 3))}
        total = terms["one_step"]
        if self.multistep_weight > 0:
            h = min(self.horizon, v.shape[-2])
            zt = z if z.ndim == 4 else z[None]
            if self.share_lifts:
                psi0, pu_h = psi[:, :, 0], pu[:, :, :h]
                dr = drive[:, :, :h]
            else:  # as DeepKoopman.loss: lift z_0 and v again
                psi0 = self.psi_x(zt[:, :, :1])[:, :, 0]
                pu_h = self.psi_u(v[..., :h, :])
                dr = self.apply_blocks(pu_h, self.Ku)
            err = self.rollout(psi0, dr, pu_h) - zt[:, :, 1 : h + 1]
            terms["multistep"] = err.pow(2).mean((1, 2, 3))
            total = total + self.multistep_weight * terms["multistep"]
        return self._penalties(terms, total, v)

    def _penalties(
        self, terms: dict, total: torch.Tensor, v: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """Stability (exact rho(Kx); ``sep_ux``: the smooth bound on A(u) at the batch's inputs
        and box corners), lambda1 and lambda2 terms per member, as DeepKoopman."""
        if self.stability_weight > 0:
            if self.Kxu is not None:
                vk = v if v.ndim == 4 else v[None].expand(len(self), -1, -1, -1)
                boxes = torch.stack([input_box(b) for b in vk])  # (K, N, m)
                rho = spectral_bound(self.transitions(boxes))  # (K, N)
            else:  # Kx (N^T Kx N on the class): its exact spectral radius
                rho = class_radius(self.Kx, self.class_basis if self.conserve else None)[:, None]
            excess = torch.relu(rho - self.stability_radius)
            excess = excess if self.stability_penalty == "linear" else excess.pow(2)
            terms["stability"] = excess.mean(1)
            total = total + self.stability_weight * terms["stability"]
        if self.rest_weight > 0:
            terms["rest"] = self.rest_losses()
            total = total + self.rest_weight * terms["rest"]
        if self.lambda1 > 0:
            norm = torch.linalg.matrix_norm
            mats = [self.Kx, self.Ku] + ([self.Kxu] if self.Kxu is not None else [])
            total = total + self.lambda1 * sum(norm(k, ord=2) for k in mats)
        if self.lambda2 > 0:
            nets = [n for n in (self.phi_x, self.phi_u) if n is not None]
            l1 = [p.abs().flatten(1).sum(1) for n in nets for p in n.parameters()]
            total = total + self.lambda2 * sum(l1)
        terms["loss"] = total
        return terms

    def rest_losses(self) -> torch.Tensor:
        """`DeepKoopman.rest_loss` of every member (K,), on each member's own rest states (the
        additive form: A = Kx)."""
        out = []
        nl = self.Kx.shape[-1]
        P = self.projector if self.conserve else None
        for k, m in enumerate(self.members):
            if getattr(m, "rest_z", None) is None:
                raise RuntimeError("model.rest_weight > 0 but set_rest_states was never called")
            z, v = (t.to(self.Kx.device) for t in (m.rest_z, m.rest_v))
            drive = self.psi_u(v[:, None])[k, :, 0] @ self.Ku[k].T
            psi_z = self.psi_x(z[:, None])[k, :, 0] if self.conserve else None
            out.append(rest_gap(self.Kx[k].expand(len(v), nl, nl), drive, z, P, psi_z))
        return torch.stack(out)

    def losses(self, z: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """Every member's total loss (K,)."""
        return self.loss_terms(z, v)["loss"]

    @torch.no_grad()
    def write_back(self) -> list[DeepKoopman]:
        """Copy the grouped weights into the member modules (e.g. before `to_koopman`)."""
        for k, m in enumerate(self.members):
            m.Kx.copy_(self.Kx[k])
            m.Ku.copy_(self.Ku[k])
            if self.Kxu is not None:
                m.Kxu.copy_(self.Kxu[k])
        for name in ("phi_x", "phi_u"):
            if getattr(self, name) is not None:
                getattr(self, name).write_back([getattr(m, name) for m in self.members])
        return self.members


def ensemble_epoch(
    ensemble: GroupedDeepKoopman,
    optimizer: torch.optim.Optimizer,
    z: torch.Tensor,
    v: torch.Tensor,
    batches: Sequence[torch.Tensor],
) -> torch.Tensor:
    """One epoch over index ``batches`` of the windows (z, v): each step sums the members'
    losses (independent gradients) and steps ``optimizer``. Returns the members' mean loss
    over the epoch (K, float64), weighted by batch size; a non-finite loss raises naming the
    member."""
    total = torch.zeros(len(ensemble), dtype=torch.float64)
    for idx in batches:
        losses = ensemble.losses(z[idx], v[idx])
        if not bool(torch.isfinite(losses).all()):
            bad = (~torch.isfinite(losses)).nonzero().flatten().tolist()
            raise FloatingPointError(f"non-finite training loss of ensemble member(s) {bad}")
        optimizer.zero_grad(set_to_none=True)
        losses.sum().backward()
        optimizer.step()
        total += losses.detach().double() * len(idx)
    return total / sum(len(i) for i in batches)
