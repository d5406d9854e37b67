"""Koopman steady states on a conservation class: the paper's Assumption 2 along conserved
directions.

If the true system conserves totals C x, a model fitted to its data carries them too:
c^T P psi+ = c^T P psi for the (scaled) rows c of C, P the state part of psi. So Kx has
eigenvalues at (or, fitted, very near) 1 with left eigenvectors W = [C diag(std_x), 0], and
(I - Kx) psi = Ku psi_u is singular, or so ill-conditioned that its solution is set by fitting
noise, along exactly those directions. The totals are not decided by u but by the initial
state.

Approach: solve on the class. The r equations W (I - Kx) psi = W Ku psi_u (0 = 0 for an exactly
conserving model) are replaced by the constraints W psi = C x0 - C mean_x; the other nL - r
equations are kept: with N an orthonormal basis of ker W and Q one of range W^T,

    [N^T (I - Kx)]        [N^T Ku psi_u(u)        ]
    [Q^T         ] psi =  [R^{-T} (C x0 - C mean)],   W^T = Q R.

Assumption 2 is then required of the model restricted to the class: the operator
A = N^T Kx N (the dynamics on ker W) must have no eigenvalue at 1 and spectral radius < 1.

Forms: the additive model (K_xu = 0, the paper's form) as above, and ``sep_ux``, whose lifted
transition A(u) = Kx + K_xu M_u(u) replaces Kx (psi_x+ = A(u) psi_x + Ku psi_u): the first block
row becomes N^T (I - A(u)), and stability is the program's constraint
rho(N^T A(u) N) <= 1 - margin on the class (Kx alone is not the transition, nothing is
required of it).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from scipy.linalg import null_space

from ssprog.models.koopman import KoopmanModel
from ssprog.programming.steady_state import (
    SteadyStateMap,
    check_assumption2,
    spectral_facts,
    spectral_radius,
)

CLASS_FORMS = ("none", "sep_ux")


def conserved_rows(model: KoopmanModel, C: np.ndarray) -> np.ndarray:
    """W (r, nL): the conservation rows C acting on the scaled state part of psi."""
    W = np.zeros((len(C), model.n_lift))
    W[:, : model.n_states] = np.asarray(C, float) * model.x_scaler.std
    return W


def class_operator(model: KoopmanModel, C: np.ndarray) -> np.ndarray:
    """A = N^T Kx N: the lifted dynamics with the conserved directions factored out."""
    N = null_space(conserved_rows(model, C))
    return N.T @ model.Kx.numpy() @ N


def conservation_facts(model: KoopmanModel, C: np.ndarray) -> dict[str, float]:
    """How well the fitted model conserves the totals, and its eigenvalues nearest 1."""
    W = conserved_rows(model, C)
    Q = np.linalg.qr(W.T)[0]
    Kx, Ku = model.Kx.numpy(), model.Ku.numpy()
    eig = np.linalg.eigvals(Kx)
    near = eig[np.argsort(np.abs(eig - 1))[: len(C)]]
    return {
        "conservation_leak_Kx": float(np.abs(Q.T @ (Kx - np.eye(len(Kx)))).max()),
        "conservation_leak_Ku": float(np.abs(Q.T @ Ku).max()),
        "conserved_eig_max_distance_to_1": float(np.abs(near - 1).max()),
    }


@dataclass
class ClassSteadyStateMap:
    """u (physical, (..., m)) -> the model's steady state on the class of ``x0`` (additive or
    ``sep_ux`` model), differentiable in float64 (same interface as `SteadyStateMap`)."""

    model: KoopmanModel
    C: np.ndarray
    x0: np.ndarray
    _M: torch.Tensor = field(init=False, repr=False)
    _NtKu: torch.Tensor = field(init=False, repr=False)
    _fixed: torch.Tensor = field(init=False, repr=False)
    _N: torch.Tensor = field(init=False, repr=False)
    _Qt: torch.Tensor = field(init=False, repr=False)
    _full: SteadyStateMap = field(init=False, repr=False)

    def __post_init__(self) -> None:
        m = self.model
        if m.mixed not in CLASS_FORMS:
            raise NotImplementedError(
                f"model.mixed={m.mixed!r}: steady states on a conservation class are only "
                f"available for the explicit forms {CLASS_FORMS}"
            )
        W = conserved_rows(m, self.C)
        N = null_space(W)
        Q, R = np.linalg.qr(W.T)
        totals = np.asarray(self.C, float) @ (np.asarray(self.x0, float) - m.x_scaler.mean)
        Kx, Ku = m.Kx.numpy(), m.Ku.numpy()
        self._N, self._Qt = torch.as_tensor(N), torch.as_tensor(Q.T)
        self._M = torch.as_tensor(np.vstack([N.T @ (np.eye(len(Kx)) - Kx), Q.T]))
        self._NtKu = torch.as_tensor(N.T @ Ku)
        self._fixed = torch.as_tensor(np.linalg.solve(R.T, totals))
        self._full = SteadyStateMap(m)

    def class_transition(self, u: torch.Tensor) -> torch.Tensor:
        """N^T A(u) N ((..., nL - r, nL - r)): the lifted transition on the class."""
        return self._N.T @ self._full.transition(torch.as_tensor(u, dtype=torch.float64)) @ self._N

    def class_spectral_radius(self, u: torch.Tensor) -> torch.Tensor:
        """rho of `class_transition` (< 1: the model's equilibrium attracts on the class)."""
        return spectral_radius(self.class_transition(u))

    def check_assumptions(self, max_spectral_radius: float = 1.0) -> dict[str, float]:
        """Additive model: Assumption 2 and stability for A = N^T Kx N (raising
        `AssumptionViolation`). Both forms: the spectral facts of the full Kx and how well the
        model conserves the totals (``sep_ux``: stability is the program's constraint)."""
        full = {**spectral_facts(self.model.Kx), **conservation_facts(self.model, self.C)}
        if self.model.mixed != "none":
            return full
        facts = check_assumption2(class_operator(self.model, self.C), max_spectral_radius)
        return {**{f"class_{k}": v for k, v in facts.items()}, **full}

    def constraints(self, margin: float | None = None) -> list:
        """``sep_ux``: g(u) = 1 - margin - rho(N^T A(u) N) >= 0 (none if ``margin`` is None);
        none for the additive model, whose transition is checked once."""
        if margin is None or self.model.mixed == "none":
            return []
        return [lambda u: 1.0 - margin - self.class_spectral_radius(u)]

    def solution_report(
        self, u: np.ndarray | torch.Tensor, margin: float | None = None
    ) -> dict[str, float]:
        """Facts to log for u*: re-lift gap and the spectral radius on the class."""
        u = torch.as_tensor(np.asarray(u, float))
        with torch.no_grad():
            rho = float(self.class_spectral_radius(u))
        out = {"relift_gap": self.relift_gap(u), "spectral_radius_at_u_star": rho}
        if margin is not None and self.model.mixed != "none":
            out["stability_constraint_slack"] = 1.0 - margin - rho
        return out

    def _scaled_input(self, u: torch.Tensor) -> torch.Tensor:
        return self.model.u_scaler.transform(torch.as_tensor(u, dtype=torch.float64))

    def lifted(self, u: torch.Tensor) -> torch.Tensor:
        """psi_x(x_e) on the class, for inputs u (..., m)."""
        u = torch.as_tensor(u, dtype=torch.float64)
        top = self.model.lift_u(self._scaled_input(u)) @ self._NtKu.T
        rhs = torch.cat([top, self._fixed.expand(*top.shape[:-1], -1)], dim=-1)
        if self.model.mixed == "none":
            M = self._M.expand(*rhs.shape[:-1], *self._M.shape)
        else:  # [N^T (I - A(u)); Q^T]
            eye = torch.eye(self.model.n_lift, dtype=torch.float64)
            top_rows = self._N.T @ (eye - self._full.transition(u))
            M = torch.cat([top_rows, self._Qt.expand(*top_rows.shape[:-2], *self._Qt.shape)], -2)
        return torch.linalg.solve(M, rhs.unsqueeze(-1)).squeeze(-1)

    def __call__(self, u: torch.Tensor) -> torch.Tensor:
        """Predicted steady state x_e (..., n) in physical units."""
        psi = self.lifted(u)
        return self.model.x_scaler.inverse(psi[..., : self.model.n_states])

    def relift_gap(self, u: torch.Tensor) -> float:
        """max |psi_x(z_e) - psi_e| (0 for an exactly consistent model)."""
        with torch.no_grad():
            psi = self.lifted(u)
            return float((self.model.lift_x(psi[..., : self.model.n_states]) - psi).abs().max())

    def numpy(self, u: np.ndarray) -> np.ndarray:
        """Predicted steady states for a batch of inputs, as numpy."""
        with torch.no_grad():
            return self(torch.as_tensor(np.asarray(u, float))).numpy()
