"""deepDMD with control: state-inclusive neural observables and jointly learned Kx, Ku (, Kxu)."""

from __future__ import annotations

import copy

import torch
from torch import nn

from ssprog.data.trajectories import Standardizer
from ssprog.models.koopman import MIXED_FORMS, KoopmanModel, mixed_features

DEFAULT_STABILITY_WEIGHT = 10.0  # sep_ux without it diverged on the IFFL at lr 1e-2
ACTIVATIONS = {"relu": nn.ReLU, "elu": nn.ELU, "tanh": nn.Tanh, "gelu": nn.GELU,
               "silu": nn.SiLU, "softplus": nn.Softplus}


def dense(n_in: int, n_out: int, width: int, depth: int, activation: str) -> nn.Sequential:
    """A dense network with ``depth`` hidden layers of ``width`` units."""
    if activation not in ACTIVATIONS:
        raise ValueError(f"model.activation: unknown {activation!r} (known: {list(ACTIVATIONS)})")
    layers: list[nn.Module] = []
    for i in range(depth):
        layers += [nn.Linear(n_in if i == 0 else width, width), ACTIVATIONS[activation]()]
    layers.append(nn.Linear(width if depth else n_in, n_out))
    return nn.Sequential(*layers)


def spectral_bound(A: torch.Tensor, squarings: int = 6) -> torch.Tensor:
    """||A^p||_F^(1/p) >= rho(A) for p = 2^squarings (Gelfand's formula; tends to rho as p
    grows), by repeated squaring with renormalisation: smooth, unlike eigenvalues."""
    scale = torch.linalg.matrix_norm(A).clamp_min(1e-12)
    B, log_norm = A / scale[..., None, None], torch.zeros_like(scale)
    for _ in range(squarings):
        B = B @ B
        c = torch.linalg.matrix_norm(B).clamp_min(1e-30)
        B, log_norm = B / c[..., None, None], 2 * log_norm + torch.log(c)
    return scale * torch.exp(log_norm / 2**squarings)


def input_box(v: torch.Tensor) -> torch.Tensor:
    """The inputs of a batch of windows (B, H, m) and the corners of their bounding box."""
    flat = v.reshape(-1, v.shape[-1])
    lo, hi = flat.amin(0), flat.amax(0)
    corners = torch.cartesian_prod(*[torch.stack([a, b]) for a, b in zip(lo, hi, strict=True)])
    return torch.cat([v[:, 0], corners.reshape(-1, v.shape[-1])])


class DeepKoopman(nn.Module):
    """Neural observables psi_x(z) = [z; phi_x(z)], psi_u(v) = [v; phi_u(v) (; 1)] and the
    Koopman blocks Kx, Ku (and Kxu for mixed forms), with the paper's loss plus an optional
    multi-step state-prediction term.

    ``mixed`` (see `ssprog.models.koopman`): ``sep_ux`` adds K_xu M_u(u) psi_x (bilinear in
    the propagated lifted state), ``sep_xu`` adds K_xu M_x(x) psi_u with M_x on the re-lifted
    state, ``full`` adds K_xu phi_xu(x, u) (a network of ``n_lift_xu`` outputs). For the
    separable forms ``mixed_inputs`` keeps only the first k lifted input features in the mixed
    term (k = n_inputs: u itself; None: all of psi_u); K_xu starts at zero, so training starts
    from the additive model. For ``sep_ux``, ``stability_weight`` adds a penalty on a smooth
    upper bound of rho(A(u)) above ``stability_radius``, at the batch's inputs and the corners
    of their box, so that the bilinear model stays stable on unseen inputs (None: on, with
    weight `DEFAULT_STABILITY_WEIGHT`, for ``sep_ux``; off otherwise)."""

    def __init__(
        self,
        n_states: int,
        n_inputs: int,
        n_lift_x: int = 20,
        n_lift_u: int = 10,
        width: int = 64,
        depth: int = 2,
        activation: str = "elu",
        input_constant: bool = True,
        mixed: str = "none",
        n_lift_xu: int = 10,
        mixed_inputs: int | None = None,
        horizon: int = 30,
        multistep_weight: float = 1.0,
        lambda1: float = 0.0,
        lambda2: float = 0.0,
        stability_weight: float | None = None,
        stability_radius: float = 0.98,
    ) -> None:
        super().__init__()
        if mixed not in MIXED_FORMS:
            raise ValueError(f"model.mixed: unknown form {mixed!r} (known: {MIXED_FORMS})")
        if horizon < 1:
            raise ValueError(f"model.horizon must be >= 1, got {horizon}")
        self.n_states, self.n_inputs = n_states, n_inputs
        self.mixed, self.horizon = mixed, horizon
        self.multistep_weight, self.lambda1, self.lambda2 = multistep_weight, lambda1, lambda2
        if stability_weight is None:  # auto: the penalty is what keeps sep_ux stable
            stability_weight = DEFAULT_STABILITY_WEIGHT if mixed == "sep_ux" else 0.0
        if stability_weight > 0 and mixed != "sep_ux":
            raise ValueError("model.stability_weight: only for model.mixed=sep_ux, whose "
                             "transition A(u) does not depend on the state")
        self.stability_weight, self.stability_radius = stability_weight, stability_radius
        self.input_constant = input_constant
        self.phi_x = dense(n_states, n_lift_x, width, depth, activation) if n_lift_x else None
        self.phi_u = dense(n_inputs, n_lift_u, width, depth, activation) if n_lift_u else None
        self.nl = n_states + n_lift_x
        self.ml = n_inputs + n_lift_u + int(input_constant)
        self.Kx = nn.Parameter(torch.eye(self.nl) * 0.9 + 0.01 * torch.randn(self.nl, self.nl))
        self.Ku = nn.Parameter(0.01 * torch.randn(self.nl, self.ml))
        self.phi_xu, self.mixed_inputs = None, None
        if mixed == "none":
            self.Kxu = None
        else:
            if mixed == "full":
                self.phi_xu = dense(n_states + n_inputs, n_lift_xu, width, depth, activation)
                n_mixed = n_lift_xu
            else:
                k = self.ml if mixed_inputs is None else mixed_inputs
                if not 1 <= k <= self.ml:
                    raise ValueError(f"model.mixed_inputs must be in [1, {self.ml}], got {k}")
                self.mixed_inputs = k
                n_mixed = self.nl * k
            self.Kxu = nn.Parameter(torch.zeros(self.nl, n_mixed))

    def psi_x(self, z: torch.Tensor) -> torch.Tensor:
        """State-inclusive state observables."""
        return z if self.phi_x is None else torch.cat([z, self.phi_x(z)], dim=-1)

    def psi_u(self, v: torch.Tensor) -> torch.Tensor:
        """Input-inclusive input observables."""
        parts = [v] if self.phi_u is None else [v, self.phi_u(v)]
        if self.input_constant:
            parts.append(torch.ones_like(v[..., :1]))
        return torch.cat(parts, dim=-1)

    def psi_xu(self, z: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """Mixed observables of the ``full`` form."""
        return self.phi_xu(torch.cat([z, v], dim=-1))

    def step(self, psi: torch.Tensor, v: torch.Tensor,
             pu: torch.Tensor | None = None) -> torch.Tensor:
        """One lifted step psi+ = Kx psi + Kxu psi_xu + Ku psi_u(v) (``pu``: psi_u(v) if
        already computed)."""
        pu = self.psi_u(v) if pu is None else pu
        out = psi @ self.Kx.T + pu @ self.Ku.T
        if self.mixed == "full":
            out = out + self.psi_xu(psi[..., : self.n_states], v) @ self.Kxu.T
        elif self.mixed == "sep_xu":  # M_x on the re-lifted state (implicit steady state)
            out = out + mixed_features("sep_xu", self.psi_x(psi[..., : self.n_states]),
                                       pu[..., : self.mixed_inputs]) @ self.Kxu.T
        elif self.mixed == "sep_ux":
            out = out + mixed_features("sep_ux", psi,
                                       pu[..., : self.mixed_inputs]) @ self.Kxu.T
        return out

    def rollout(self, z0: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """Predicted scaled states (B, T, n) for steps 1..T from z0 (B, n) under v (B, T, m)."""
        psi = self.psi_x(z0)
        pu = self.psi_u(v)
        out = []
        for k in range(v.shape[1]):
            psi = self.step(psi, v[:, k], pu[:, k])
            out.append(psi[..., : self.n_states])
        return torch.stack(out, dim=1)

    def transition(self, v: torch.Tensor) -> torch.Tensor:
        """A(v) = Kx + K_xu M_u(v) of ``sep_ux`` for scaled inputs v (B, m): (B, nL, nL)."""
        pu = self.psi_u(v)[..., : self.mixed_inputs]
        blocks = self.Kxu.reshape(self.nl, self.mixed_inputs, self.nl).transpose(0, 1)
        return self.Kx + torch.einsum("nj,jab->nab", pu, blocks)

    def full_mixed_matrix(self) -> torch.Tensor | None:
        """K_xu over all psi_u features (zero columns for those left out by
        ``mixed_inputs``), in the column order of `mixed_features`."""
        if self.mixed in ("none", "full") or self.mixed_inputs == self.ml:
            return self.Kxu
        k, nl, ml = self.mixed_inputs, self.nl, self.ml
        if self.mixed == "sep_ux":  # u-major: the first k * nl columns
            blocks = self.Kxu.reshape(nl, k, nl)
            pad = torch.zeros(nl, ml - k, nl, dtype=self.Kxu.dtype)
            return torch.cat([blocks, pad], 1).reshape(nl, ml * nl)
        blocks = self.Kxu.reshape(nl, nl, k)  # x-major
        pad = torch.zeros(nl, nl, ml - k, dtype=self.Kxu.dtype)
        return torch.cat([blocks, pad], 2).reshape(nl, nl * ml)

    def loss(self, z: torch.Tensor, v: torch.Tensor) -> dict[str, torch.Tensor]:
        """Loss terms on windows z (B, H + 1, n), v (B, H, m) of scaled data."""
        psi = self.psi_x(z)
        pred = self.step(psi[:, :-1], v)
        one_step = (psi[:, 1:] - pred).pow(2).mean()
        terms = {"one_step": one_step}
        total = one_step
        if self.multistep_weight > 0:
            h = min(self.horizon, v.shape[1])
            multi = (self.rollout(z[:, 0], v[:, :h]) - z[:, 1 : h + 1]).pow(2).mean()
            terms["multistep"] = multi
            total = total + self.multistep_weight * multi
        if self.stability_weight > 0:
            excess = torch.relu(spectral_bound(self.transition(input_box(v))) -
                                self.stability_radius)
            terms["stability"] = excess.pow(2).mean()
            total = total + self.stability_weight * terms["stability"]
        if self.lambda1 > 0:
            mats = [self.Kx, self.Ku] + ([self.Kxu] if self.Kxu is not None else [])
            total = total + self.lambda1 * sum(torch.linalg.matrix_norm(k, ord=2) for k in mats)
        if self.lambda2 > 0:
            nets = [p for name, p in self.named_parameters() if name.startswith("phi")]
            total = total + self.lambda2 * sum(p.abs().sum() for p in nets)
        terms["loss"] = total
        return terms

    def to_koopman(self, x_scaler: Standardizer, u_scaler: Standardizer) -> KoopmanModel:
        """A float64 `KoopmanModel` copy of this network (detached from training)."""
        net = copy.deepcopy(self).double().eval()
        for p in net.parameters():
            p.requires_grad_(False)
        return KoopmanModel(
            Kx=net.Kx.detach().clone(), Ku=net.Ku.detach().clone(),
            Kxu=None if net.Kxu is None else net.full_mixed_matrix().detach().clone(),
            lift_x=net.psi_x, lift_u=net.psi_u,
            lift_xu=net.psi_xu if self.mixed == "full" else None,
            x_scaler=x_scaler, u_scaler=u_scaler, n_states=self.n_states,
            n_inputs=self.n_inputs, mixed=self.mixed, info={"estimator": "deepdmd"},
        )
