"""EDMD with control: state-inclusive dictionaries for x and u, Kx, Ku (and Kxu for the
bilinear ``sep_ux`` / ``sep_xu`` forms) by one least-squares fit on scaled snapshots:

psi_x(z+) ~= Kx psi_x(z) + Ku psi_u(v) + Kxu psi_xu(z, v).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence

import numpy as np
import torch
from torch import nn

from ssprog.data.trajectories import Standardizer, TrajectoryData
from ssprog.models.contract import ClosedForm, registered
from ssprog.models.dictionaries import StateInclusive, build_features
from ssprog.models.dmdc import fit_facts, solve_lstsq
from ssprog.models.koopman import KoopmanModel, mixed_features

EDMDC_MIXED = ("none", "sep_ux", "sep_xu")
DEFAULT_X = ({"kind": "monomials", "degree": 2},)
DEFAULT_U = ({"kind": "monomials", "degree": 4},)


@registered
class EDMDc(ClosedForm, nn.Module):
    """EDMDc with dictionaries from config entries (see `build_features`).

    The constant observable, if any, is the last input observable (a constant state
    observable would put an eigenvalue 1 in Kx). In the bilinear forms the products with that
    constant duplicate psi_x, so they are left out of the regression and their Kxu block is 0;
    ``mixed_inputs`` = k keeps only the first k input observables in the products (k = m: u
    itself times psi_x, while Ku psi_u keeps the whole input dictionary), as in deepDMD.
    ``alpha_mixed`` is the Tikhonov weight of the Kxu block (null: ``alpha``); a larger one
    keeps A(u) = Kx + sum_j psi_u_j Kxu_j closer to Kx away from the training inputs.
    """

    def __init__(
        self,
        n_states: int,
        n_inputs: int,
        x_observables: Sequence[Mapping] = DEFAULT_X,
        u_observables: Sequence[Mapping] = DEFAULT_U,
        input_constant: bool = True,
        mixed: str = "none",
        alpha: float = 0.0,
        rank: int | None = None,
        mixed_inputs: int | None = None,
        alpha_mixed: float | None = None,
    ) -> None:
        super().__init__()
        if mixed not in EDMDC_MIXED:
            raise ValueError(
                f"model.mixed: {mixed!r} is not available for EDMDc (known: {list(EDMDC_MIXED)})"
            )
        if alpha < 0:
            raise ValueError(f"model.alpha: must be >= 0, got {alpha}")
        if alpha_mixed is not None and (alpha_mixed < 0 or mixed == "none" or rank is not None):
            raise ValueError(
                f"model.alpha_mixed: must be >= 0 and needs model.mixed != none "
                f"and no model.rank, got {alpha_mixed} (mixed={mixed!r}, "
                f"rank={rank})"
            )
        if rank is not None and (rank < 1 or alpha > 0):
            raise ValueError(
                f"model.rank: must be >= 1 and not combined with model.alpha > 0, "
                f"got rank={rank}, alpha={alpha}"
            )
        self.n_states, self.n_inputs = n_states, n_inputs
        self.mixed, self.alpha, self.rank = mixed, alpha, rank
        self.alpha_mixed = alpha if alpha_mixed is None else alpha_mixed
        self.lift_x = StateInclusive(build_features(x_observables, n_states, "model.x_observables"))
        self.lift_u = StateInclusive(
            build_features(u_observables, n_inputs, "model.u_observables"), constant=input_constant
        )
        nl, ml = self.lift_x.n_out, self.lift_u.n_out
        if mixed_inputs is not None and not 1 <= mixed_inputs <= ml:
            raise ValueError(
                f"model.mixed_inputs: must be in 1..{ml} (input observables) or "
                f"null, got {mixed_inputs}"
            )
        self.mixed_inputs = ml if mixed_inputs is None else mixed_inputs
        self.register_buffer("Kx", torch.zeros(nl, nl, dtype=torch.float64))
        self.register_buffer("Ku", torch.zeros(nl, ml, dtype=torch.float64))
        self.register_buffer(
            "Kxu", torch.zeros(nl, nl * ml if mixed != "none" else 0, dtype=torch.float64)
        )
        self.register_buffer("fitted", torch.tensor(False))

    def _mixed_mask(self) -> torch.Tensor:
        """Which mixed features enter the regression: products with the first
        ``mixed_inputs`` input observables, never with the constant."""
        nl, ml = self.lift_x.n_out, self.lift_u.n_out
        u_ok = torch.ones(ml, dtype=torch.float64)
        u_ok[self.mixed_inputs :] = 0.0
        if self.lift_u.constant:
            u_ok[-1] = 0.0
        return mixed_features(self.mixed, torch.ones(nl, dtype=torch.float64), u_ok) > 0

    def regressors(self, psi_x: torch.Tensor, psi_u: torch.Tensor) -> torch.Tensor:
        """[psi_x; psi_u; psi_xu (without constant products)] along the last axis."""
        parts = [psi_x, psi_u]
        if self.mixed != "none":
            parts.append(mixed_features(self.mixed, psi_x, psi_u)[..., self._mixed_mask()])
        return torch.cat(parts, dim=-1)

    def fit(
        self,
        train: TrajectoryData,
        x_scaler: Standardizer,
        u_scaler: Standardizer,
        **unused: object,
    ) -> dict[str, float]:
        """Fit the dictionaries (RBF centres) and the Koopman blocks on scaled training data
        (validation data and training setup are not used)."""
        z = x_scaler.transform(train.X)
        v = u_scaler.transform(train.U)
        self.lift_x.fit(z.reshape(-1, self.n_states), x_scaler)
        self.lift_u.fit(v.reshape(-1, self.n_inputs), u_scaler)
        with torch.no_grad():
            px = self.lift_x(torch.as_tensor(z, dtype=torch.float64))
            pu = self.lift_u(torch.as_tensor(v, dtype=torch.float64))
            G = self.regressors(px[:, :-1], pu).reshape(-1, self.n_regressors).numpy()
        Y = px[:, 1:].reshape(-1, self.lift_x.n_out).numpy()
        nl, ml = self.lift_x.n_out, self.lift_u.n_out
        penalty = np.full(self.n_regressors, float(self.alpha))
        penalty[nl + ml :] = self.alpha_mixed
        W = solve_lstsq(G, Y, self.rank, penalty).T  # (nL, p)
        self.Kx.copy_(torch.as_tensor(W[:, :nl]))
        self.Ku.copy_(torch.as_tensor(W[:, nl : nl + ml]))
        if self.mixed != "none":
            self.Kxu.zero_()
            self.Kxu[:, self._mixed_mask()] = torch.as_tensor(W[:, nl + ml :])
        self.fitted.fill_(True)
        facts = fit_facts(G, Y, W.T)
        facts.update(
            n_lift_x=float(nl),
            n_lift_u=float(ml),
            fit_Kx_spectral_radius=float(np.abs(np.linalg.eigvals(W[:, :nl])).max()),
        )
        return facts

    @property
    def n_regressors(self) -> int:
        """Columns of the regression: n_L + m_L (+ mixed products without the constant)."""
        nl, ml = self.lift_x.n_out, self.lift_u.n_out
        return nl + ml + (int(self._mixed_mask().sum()) if self.mixed != "none" else 0)

    def to_koopman(self, x_scaler: Standardizer, u_scaler: Standardizer) -> KoopmanModel:
        """A float64 `KoopmanModel` with copies of the fitted lifts."""
        if not bool(self.fitted):
            raise RuntimeError("EDMDc.to_koopman: the model has not been fitted")
        est = copy.deepcopy(self).double().eval()
        return KoopmanModel(
            Kx=est.Kx.clone(),
            Ku=est.Ku.clone(),
            Kxu=est.Kxu.clone() if self.mixed != "none" else None,
            lift_x=est.lift_x,
            lift_u=est.lift_u,
            x_scaler=x_scaler,
            u_scaler=u_scaler,
            n_states=self.n_states,
            n_inputs=self.n_inputs,
            mixed=self.mixed,
            info={"estimator": "edmdc", "n_lift_x": est.lift_x.n_out, "n_lift_u": est.lift_u.n_out},
        )
