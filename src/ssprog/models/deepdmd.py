"""deepDMD with control: state-inclusive neural observables and jointly learned Kx, Ku (, Kxu)."""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import nn

from ssprog.data.trajectories import Standardizer, TrajectoryData
from ssprog.models.contract import registered
from ssprog.models.dictionaries import build_features
from ssprog.models.koopman import MIXED_FORMS, KoopmanModel, mixed_features

if TYPE_CHECKING:
    from ssprog.models.contract import TrainingSetup
    from ssprog.systems.base import System

EXPLICIT_FORMS = ("none", "sep_ux")  # steady state (I - A(u))^-1 Ku psi_u, A not state-dependent
DEFAULT_STABILITY_WEIGHT = 10.0  # sep_ux without it diverged on the IFFL at lr 1e-2
ACTIVATIONS = {
    "relu": nn.ReLU,
    "elu": nn.ELU,
    "tanh": nn.Tanh,
    "gelu": nn.GELU,
    "silu": nn.SiLU,
    "softplus": nn.Softplus,
}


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


def class_radius(Kx: torch.Tensor, basis: torch.Tensor | None = None) -> torch.Tensor:
    """The exact spectral radius of Kx (..., nL, nL), of N^T Kx N on the conservation class
    where an orthonormal ``basis`` N (nL, nL - r) is given: (...)."""
    A = Kx if basis is None else basis.to(Kx.dtype).T @ Kx @ basis.to(Kx.dtype)
    return torch.linalg.eigvals(A).abs().amax(-1)


def input_box(v: torch.Tensor) -> torch.Tensor:
    """The inputs of a batch of windows (B, H, m) and the corners of their bounding box."""
    flat = v.reshape(-1, v.shape[-1])
    lo, hi = flat.amin(0), flat.amax(0)
    corners = torch.cartesian_prod(*[torch.stack([a, b]) for a, b in zip(lo, hi, strict=True)])
    return torch.cat([v[:, 0], corners.reshape(-1, v.shape[-1])])


def rest_gap(
    A: torch.Tensor,
    drive: torch.Tensor,
    z: torch.Tensor,
    P: torch.Tensor | None = None,
    psi_z: torch.Tensor | None = None,
) -> torch.Tensor:
    """Mean squared gap between the lifted steady states psi = A psi + drive (A (R, nL, nL),
    drive (R, nL)) and the rest states z (R, n); with the conserved projector P, (I - P) of
    that balance and P psi = P psi_x(z) (``psi_z``: the rest states' own totals)."""
    eye = torch.eye(A.shape[-1], dtype=drive.dtype, device=drive.device)
    M = eye - A
    if P is not None:
        P = P.to(drive.dtype)
        M = (eye - P) @ M + P
        drive = drive - drive @ P + psi_z @ P
    psi = torch.linalg.solve(M, drive.unsqueeze(-1)).squeeze(-1)
    return (psi[:, : z.shape[-1]] - z).pow(2).mean()


def _checked_options(
    mixed: str,
    horizon: int,
    stability_weight: float | None,
    stability_penalty: str,
    rest_weight: float,
) -> float:
    """Validate `DeepKoopman`'s form options; the stability weight (None: auto) to use."""
    if mixed not in MIXED_FORMS:
        raise ValueError(f"model.mixed: unknown form {mixed!r} (known: {MIXED_FORMS})")
    if horizon < 1:
        raise ValueError(f"model.horizon must be >= 1, got {horizon}")
    if stability_weight is None:  # auto: the penalty is what keeps sep_ux stable
        stability_weight = DEFAULT_STABILITY_WEIGHT if mixed == "sep_ux" else 0.0
    if stability_weight > 0 and mixed not in EXPLICIT_FORMS:
        raise ValueError(
            f"model.stability_weight: only for model.mixed in "
            f"{EXPLICIT_FORMS}, whose transition does not depend on the state"
        )
    if rest_weight < 0 or (rest_weight > 0 and mixed not in EXPLICIT_FORMS):
        raise ValueError(
            f"model.rest_weight: >= 0, and > 0 only for model.mixed in "
            f"{EXPLICIT_FORMS} (explicit steady states), got {rest_weight} "
            f"with {mixed!r}"
        )
    if stability_penalty not in ("squared", "linear"):
        raise ValueError(
            f"model.stability_penalty: 'squared' or 'linear', got {stability_penalty!r}"
        )
    return stability_weight


@registered
class DeepKoopman(nn.Module):
    """Observables psi_x(z) = [z; d(z); phi_x(z)], psi_u(v) = [v; d_u(v); phi_u(v) (; 1)] (phi:
    networks) and the Koopman blocks Kx, Ku (and Kxu for mixed forms), with the paper's loss
    plus an optional multi-step state-prediction term. d and d_u are fixed EDMD dictionaries
    (``x_observables``, ``u_observables``: specs of `ssprog.models.dictionaries.build_features`,
    e.g. Hill functions of the physical state, monomials of the input; fitted by
    `fit_observables`), empty by default.

    ``mixed`` (see `ssprog.models.koopman`): ``sep_ux`` adds K_xu M_u(u) psi_x (bilinear in
    the propagated lifted state), ``sep_xu`` adds K_xu M_x(x) psi_u with M_x on the re-lifted
    state, ``full`` adds K_xu phi_xu(x, u) (a network of ``n_lift_xu`` outputs). For the
    separable forms ``mixed_inputs`` keeps only the first k lifted input features in the mixed
    term (k = n_inputs: u itself; None: all of psi_u); K_xu starts at zero, so training starts
    from the additive model. For ``sep_ux``, ``stability_weight`` adds a penalty on a smooth
    upper bound of rho(A(u)) above ``stability_radius``, at the batch's inputs and the corners
    of their box, so that the bilinear model stays stable on unseen inputs (None: on, with
    weight `DEFAULT_STABILITY_WEIGHT`, for ``sep_ux``; off otherwise). For the additive form
    the penalty is on the exact spectral radius of Kx (on the class, with ``conserve``).
    ``stability_penalty``: the excess squared (default) or as is (``linear``, an exact
    penalty: the bound holds at the optimum once the weight is large enough).
    ``rest_weight`` adds the gap between the model's steady state and the rest states seen in
    the data (`set_rest_states`): it trains the map u -> x_e that the program uses.

    ``conserve``: the system's conserved totals W z (rows given by `set_conserved`, on the
    scaled state) are kept exactly by every lifted step: with P the orthogonal projector onto
    the rows' span in the lifted space, psi+ = (I - P) step(psi) + P psi, i.e. the effective
    blocks are (I - P) Kx + P, (I - P) Ku, (I - P) Kxu, so W Kx = W and W Ku = W Kxu = 0
    (the conserved directions are eigenvectors of eigenvalue 1, left for the class solve)."""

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
        horizon: int = 20,
        multistep_weight: float = 1.0,
        lambda1: float = 0.0,
        lambda2: float = 0.0,
        stability_weight: float | None = None,
        stability_radius: float = 0.98,
        stability_penalty: str = "squared",
        conserve: bool = False,
        rest_weight: float = 0.0,
        rest_tol: float = 1e-6,
        x_observables: Sequence[Mapping] = (),
        u_observables: Sequence[Mapping] = (),
    ) -> None:
        super().__init__()
        stability_weight = _checked_options(
            mixed, horizon, stability_weight, stability_penalty, rest_weight
        )
        self.n_states, self.n_inputs = n_states, n_inputs
        self.mixed, self.horizon = mixed, horizon
        self.multistep_weight, self.lambda1, self.lambda2 = multistep_weight, lambda1, lambda2
        self.stability_weight, self.stability_radius = stability_weight, stability_radius
        self.stability_penalty = stability_penalty
        self.rest_weight, self.rest_tol = rest_weight, rest_tol
        self.input_constant = input_constant
        self._build_observables(
            n_lift_x, n_lift_u, width, depth, activation, x_observables, u_observables
        )
        self.Kx = nn.Parameter(torch.eye(self.nl) * 0.9 + 0.01 * torch.randn(self.nl, self.nl))
        self.Ku = nn.Parameter(0.01 * torch.randn(self.nl, self.ml))
        self._build_mixed(mixed, n_lift_xu, mixed_inputs, width, depth, activation)
        self.conserve = conserve
        if conserve:  # filled by set_conserved (saved with the weights); float64 always, so
            # that the float64 `to_koopman` copy conserves the totals to round-off
            self.register_buffer(
                "conserved_projector", torch.zeros(self.nl, self.nl, dtype=torch.float64)
            )

    def _build_observables(
        self,
        n_lift_x: int,
        n_lift_u: int,
        width: int,
        depth: int,
        activation: str,
        x_observables: Sequence[Mapping],
        u_observables: Sequence[Mapping],
    ) -> None:
        """Create the lifting networks and fixed dictionaries; set the lifted sizes nl, ml."""
        n_states, n_inputs = self.n_states, self.n_inputs
        self.phi_x = dense(n_states, n_lift_x, width, depth, activation) if n_lift_x else None
        self.phi_u = dense(n_inputs, n_lift_u, width, depth, activation) if n_lift_u else None
        self.dictionary = build_features(list(x_observables), n_states, "model.x_observables")
        self.u_dictionary = build_features(list(u_observables), n_inputs, "model.u_observables")
        self.nl = n_states + self.dictionary.n_features + n_lift_x
        self.ml = n_inputs + self.u_dictionary.n_features + n_lift_u + int(self.input_constant)
        if len(self.dictionary.parts) or len(self.u_dictionary.parts):  # set by fit_observables
            self.register_buffer("observables_fitted", torch.tensor(False))

    def _build_mixed(
        self,
        mixed: str,
        n_lift_xu: int,
        mixed_inputs: int | None,
        width: int,
        depth: int,
        activation: str,
    ) -> None:
        """Create the mixed term's block Kxu (zero: training starts additive) and phi_xu."""
        self.phi_xu, self.mixed_inputs = None, None
        if mixed == "none":
            self.Kxu = None
        else:
            if mixed == "full":
                self.phi_xu = dense(
                    self.n_states + self.n_inputs, n_lift_xu, width, depth, activation
                )
                n_mixed = n_lift_xu
            else:
                k = self.ml if mixed_inputs is None else mixed_inputs
                if not 1 <= k <= self.ml:
                    raise ValueError(f"model.mixed_inputs must be in [1, {self.ml}], got {k}")
                self.mixed_inputs = k
                n_mixed = self.nl * k
            self.Kxu = nn.Parameter(torch.zeros(self.nl, n_mixed))

    def set_conserved(self, rows: torch.Tensor | np.ndarray) -> None:
        """Conserve the totals ``rows @ z`` (rows (r, n) on the scaled state) exactly."""
        if not self.conserve:
            raise ValueError("model.conserve is false: this model conserves nothing")
        rows = torch.as_tensor(np.asarray(rows, float), dtype=torch.float64)
        if rows.ndim != 2 or rows.shape[1] != self.n_states or len(rows) == 0:
            raise ValueError(
                f"conserved rows must be (r >= 1, {self.n_states}), got {tuple(rows.shape)}"
            )
        W = torch.zeros(len(rows), self.nl, dtype=torch.float64)
        W[:, : self.n_states] = rows
        Q = torch.linalg.qr(W.T).Q
        self.conserved_projector.copy_(Q @ Q.T)

    def class_basis(self) -> torch.Tensor:
        """N (nL, nL - r): an orthonormal basis off the conserved directions, derived from the
        projector once and again only after it changes (`set_conserved`, loading weights)."""
        P = self._projector()
        cached = getattr(self, "_class_basis", None)
        if cached is None or cached[0] != P._version:
            lam, vec = torch.linalg.eigh(P)
            self._class_basis = (P._version, vec[:, lam < 0.5])
        return self._class_basis[1]

    def set_rest_states(self, z: torch.Tensor | np.ndarray, v: torch.Tensor | np.ndarray) -> None:
        """Scaled states z (R, n) at rest under scaled constant inputs v (R, m) (training
        trajectories' last samples), for the ``rest_weight`` term; not saved with the model."""
        z, v = (torch.as_tensor(np.asarray(a, float), dtype=self.Kx.dtype) for a in (z, v))
        if z.ndim != 2 or v.ndim != 2 or len(z) != len(v) or len(z) == 0:
            raise ValueError(
                f"rest states: need (R >= 1, n) states and (R, m) inputs, got "
                f"{tuple(z.shape)} and {tuple(v.shape)}"
            )
        self.register_buffer("rest_z", z, persistent=False)
        self.register_buffer("rest_v", v, persistent=False)

    def rest_loss(self) -> torch.Tensor:
        """Mean squared gap between the model's steady state at each rest input and the rest
        state seen in the data (scaled units): psi_e solves psi = A(v) psi + Ku psi_u(v); with
        ``conserve``, (I - P) of that and P psi_e = P psi_x(z) (the trajectory's totals)."""
        if getattr(self, "rest_z", None) is None:
            raise RuntimeError("model.rest_weight > 0 but set_rest_states was never called")
        z, v = self.rest_z, self.rest_v
        P = self._projector(self.Kx.dtype) if self.conserve else None
        psi_z = self.psi_x(z) if self.conserve else None
        return rest_gap(self.raw_transition(v), self.psi_u(v) @ self.Ku.T, z, P, psi_z)

    def _projector(self, dtype: torch.dtype = torch.float64) -> torch.Tensor:
        P = self.conserved_projector
        if float(torch.trace(P)) < 0.5:
            raise RuntimeError("model.conserve=true but set_conserved was never called")
        return P.to(dtype)

    def fit_observables(
        self, z: np.ndarray, v: np.ndarray, x_scaler: Standardizer, u_scaler: Standardizer
    ) -> None:
        """Fit the fixed dictionaries (``x_observables``, ``u_observables``) on scaled training
        states z (..., n) and inputs v (..., m); their fitted data are buffers, saved with the
        weights."""
        self.dictionary.fit(np.asarray(z, float).reshape(-1, self.n_states), x_scaler)
        self.u_dictionary.fit(np.asarray(v, float).reshape(-1, self.n_inputs), u_scaler)
        if hasattr(self, "observables_fitted"):
            self.observables_fitted.fill_(True)

    def _check_observables_fitted(self) -> None:
        if hasattr(self, "observables_fitted") and not bool(self.observables_fitted):
            raise RuntimeError(
                "model.x_observables / model.u_observables: fit_observables was "
                "never called (the fixed dictionaries need the training data)"
            )

    def psi_x(self, z: torch.Tensor) -> torch.Tensor:
        """State-inclusive state observables [z; d(z); phi_x(z)]."""
        parts = [z, self.dictionary(z)]
        if self.phi_x is not None:
            parts.append(self.phi_x(z))
        return torch.cat(parts, dim=-1)

    def psi_u(self, v: torch.Tensor) -> torch.Tensor:
        """Input-inclusive input observables."""
        parts = [v, self.u_dictionary(v)]
        if self.phi_u is not None:
            parts.append(self.phi_u(v))
        if self.input_constant:
            parts.append(torch.ones_like(v[..., :1]))
        return torch.cat(parts, dim=-1)

    def psi_xu(self, z: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """Mixed observables of the ``full`` form."""
        return self.phi_xu(torch.cat([z, v], dim=-1))

    def step(
        self, psi: torch.Tensor, v: torch.Tensor, pu: torch.Tensor | None = None
    ) -> torch.Tensor:
        """One lifted step psi+ = Kx psi + Kxu psi_xu + Ku psi_u(v) (``pu``: psi_u(v) if
        already computed)."""
        pu = self.psi_u(v) if pu is None else pu
        out = psi @ self.Kx.T + pu @ self.Ku.T
        if self.mixed == "full":
            out = out + self.psi_xu(psi[..., : self.n_states], v) @ self.Kxu.T
        elif self.mixed == "sep_xu":  # M_x on the re-lifted state (implicit steady state)
            out = (
                out
                + mixed_features(
                    "sep_xu", self.psi_x(psi[..., : self.n_states]), pu[..., : self.mixed_inputs]
                )
                @ self.Kxu.T
            )
        elif self.mixed == "sep_ux":
            out = out + mixed_features("sep_ux", psi, pu[..., : self.mixed_inputs]) @ self.Kxu.T
        if self.conserve:  # (I - P) out + P psi: the totals W psi carried over exactly
            out = out - (out - psi) @ self.conserved_projector.to(out.dtype)
        return out

    def rollout(self, z0: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """Predicted scaled states (B, T, n) for steps 1..T from z0 (B, n) under v (B, T, m)."""
        psi = self.psi_x(z0)
        out = []
        # unbind, not v[:, k]: one gradient buffer for the T slices instead of T zero-filled
        # ones (the same values: each slice's gradient lands in its own place)
        for vk, pk in zip(v.unbind(1), self.psi_u(v).unbind(1), strict=True):
            psi = self.step(psi, vk, pk)
            out.append(psi[..., : self.n_states])
        return torch.stack(out, dim=1)

    def raw_transition(self, v: torch.Tensor) -> torch.Tensor:
        """A(v) = Kx + K_xu M_u(v) of ``sep_ux`` for scaled inputs v (B, m) ((B, nL, nL);
        Kx for the additive form), before the conservation projection."""
        if self.mixed == "none":
            return self.Kx.expand(*v.shape[:-1], self.nl, self.nl)
        pu = self.psi_u(v)[..., : self.mixed_inputs]
        blocks = self.Kxu.reshape(self.nl, self.mixed_inputs, self.nl).transpose(0, 1)
        return self.Kx + torch.einsum("nj,jab->nab", pu, blocks)

    def transition(self, v: torch.Tensor) -> torch.Tensor:
        """The lifted transition at scaled inputs v (B, m): `raw_transition`, restricted to the
        directions off the conserved totals when ``conserve`` ((I - P) A (I - P))."""
        A = self.raw_transition(v)
        if self.conserve:  # the dynamics off the conserved directions: (I - P) A (I - P)
            keep = torch.eye(self.nl, dtype=A.dtype) - self._projector(A.dtype)
            A = keep @ A @ keep
        return A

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

    def _lifted_rollout(
        self, psi: torch.Tensor, v: torch.Tensor, pu: torch.Tensor, drive: torch.Tensor | None
    ) -> torch.Tensor:
        """`rollout` from the lifted state psi (B, nL) with psi_u(v) ``pu`` (B, T, mL) given;
        ``drive``: Ku psi_u (B, T, nL) of the additive form, if computed (one matmul, not T)."""
        out = []
        if drive is None:
            for vk, pk in zip(v.unbind(1), pu.unbind(1), strict=True):
                psi = self.step(psi, vk, pk)
                out.append(psi[..., : self.n_states])
        else:
            for dk in drive.unbind(1):
                psi = psi @ self.Kx.T + dk
                out.append(psi[..., : self.n_states])
        return torch.stack(out, dim=1)

    def loss(
        self, z: torch.Tensor, v: torch.Tensor, reuse_lifts: bool = False
    ) -> dict[str, torch.Tensor]:
        """Loss terms on windows z (B, H + 1, n), v (B, H, m) of scaled data.

        ``reuse_lifts``: the multi-step rollout starts from the one-step term's psi_x(z_0) and
        psi_u(v) (and, additive without ``conserve``, its Ku psi_u) instead of lifting again:
        the same loss up to round-off, fewer network evaluations (off: the original path)."""
        psi = self.psi_x(z)
        pu = drive = None
        if not reuse_lifts:
            pred = self.step(psi[:, :-1], v)
        elif self.mixed == "none" and not self.conserve:
            pu = self.psi_u(v)
            drive = pu @ self.Ku.T
            pred = psi[:, :-1] @ self.Kx.T + drive
        else:
            pu = self.psi_u(v)
            pred = self.step(psi[:, :-1], v, pu)
        one_step = (psi[:, 1:] - pred).pow(2).mean()
        terms = {"one_step": one_step}
        total = one_step
        self._check_observables_fitted()
        if self.conserve:
            self._projector()  # refuse to train a conserving model without its rows
        if self.multistep_weight > 0:
            h = min(self.horizon, v.shape[1])
            if reuse_lifts:
                d = None if drive is None else drive[:, :h]
                roll = self._lifted_rollout(psi[:, 0], v[:, :h], pu[:, :h], d)
            else:
                roll = self.rollout(z[:, 0], v[:, :h])
            multi = (roll - z[:, 1 : h + 1]).pow(2).mean()
            terms["multistep"] = multi
            total = total + self.multistep_weight * multi
        if self.stability_weight > 0:
            if self.mixed == "sep_ux":  # A(u) at the batch's inputs and its box corners
                excess = torch.relu(
                    spectral_bound(self.transition(input_box(v))) - self.stability_radius
                )
            else:  # one matrix, Kx (N^T Kx N on the class): its exact spectral radius
                rho = class_radius(self.Kx, self.class_basis() if self.conserve else None)
                excess = torch.relu(rho - self.stability_radius)
            # linear: an exact penalty (a large enough weight keeps rho <= radius exactly);
            # squared: smooth, but the optimum always leaves an O(1/weight) violation
            terms["stability"] = (
                excess if self.stability_penalty == "linear" else excess.pow(2)
            ).mean()
            total = total + self.stability_weight * terms["stability"]
        if self.rest_weight > 0:
            terms["rest"] = self.rest_loss()
            total = total + self.rest_weight * terms["rest"]
        if self.lambda1 > 0:
            mats = [self.Kx, self.Ku] + ([self.Kxu] if self.Kxu is not None else [])
            total = total + self.lambda1 * sum(torch.linalg.matrix_norm(k, ord=2) for k in mats)
        if self.lambda2 > 0:
            nets = [p for name, p in self.named_parameters() if name.startswith("phi")]
            total = total + self.lambda2 * sum(p.abs().sum() for p in nets)
        terms["loss"] = total
        return terms

    iterative = True  # trained by epochs (`ssprog.models.contract.Estimator`)

    def prepare(
        self, train: TrajectoryData, x_scaler: Standardizer, u_scaler: Standardizer, system: System
    ) -> dict[str, float]:
        """Fit the fixed dictionaries, take the conserved totals (``conserve``) and the rest
        states of the training trajectories (``rest_weight``); returns facts to log."""
        self.fit_observables(
            x_scaler.transform(train.X), u_scaler.transform(train.U), x_scaler, u_scaler
        )
        if self.conserve:  # the totals, on the scaled state
            self.set_conserved(system.conservation_laws() * x_scaler.std)
        if self.rest_weight <= 0:
            return {}
        x_rest, u_rest = train.rest_states(self.rest_tol)
        self.set_rest_states(x_scaler.transform(x_rest), u_scaler.transform(u_rest))
        return {"n_rest_trajectories": len(x_rest)}

    def fit(
        self,
        train: TrajectoryData,
        x_scaler: Standardizer,
        u_scaler: Standardizer,
        *,
        val: TrajectoryData | None = None,
        test: TrajectoryData | None = None,
        setup: TrainingSetup | None = None,
    ) -> dict[str, Any]:
        """Train in place with Lightning on windows of ``horizon`` transitions (validation on
        whole ``val`` trajectories); the best-validation weights are kept."""
        from ssprog.data.datamodule import TrajectoryDataModule
        from ssprog.training.fit import fit_deepdmd

        if val is None or setup is None:
            raise ValueError("deepDMD needs validation trajectories and a TrainingSetup")
        s = setup
        dm = TrajectoryDataModule(
            train,
            val,
            test if test is not None else val,
            x_scaler,
            u_scaler,
            window=self.horizon,
            batch_size=s.batch_size,
            seed=s.seed,
            windows_per_epoch=s.trainer.get("windows_per_epoch"),
            tensor_batches=bool(s.trainer.get("tensor_batches")),
        )
        return fit_deepdmd(
            self,
            dm,
            s.optimizer,
            s.scheduler,
            s.trainer,
            ckpt_dir=s.ckpt_dir,
            logger=s.logger,
            resume_from=s.resume_from,
            extra_callbacks=s.callbacks,
            upload_checkpoint=s.upload_checkpoint,
            upload_every=s.upload_every,
        )

    def to_koopman(self, x_scaler: Standardizer, u_scaler: Standardizer) -> KoopmanModel:
        """A float64 `KoopmanModel` copy of this network (detached from training)."""
        self._check_observables_fitted()
        net = copy.deepcopy(self).double().eval()
        for p in net.parameters():
            p.requires_grad_(False)
        Kx, Ku = net.Kx.detach().clone(), net.Ku.detach().clone()
        Kxu = None if net.Kxu is None else net.full_mixed_matrix().detach().clone()
        if self.conserve:  # the effective blocks of `step`
            P = net._projector()
            Kx, Ku = Kx - P @ Kx + P, Ku - P @ Ku
            Kxu = None if Kxu is None else Kxu - P @ Kxu
        return KoopmanModel(
            Kx=Kx,
            Ku=Ku,
            Kxu=Kxu,
            lift_x=net.psi_x,
            lift_u=net.psi_u,
            lift_xu=net.psi_xu if self.mixed == "full" else None,
            x_scaler=x_scaler,
            u_scaler=u_scaler,
            n_states=self.n_states,
            n_inputs=self.n_inputs,
            mixed=self.mixed,
            info={"estimator": "deepdmd"},
        )
