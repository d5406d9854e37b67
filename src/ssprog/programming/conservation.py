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
The model is additive (K_xu = 0), the paper's form.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from scipy.linalg import null_space

from ssprog.models.koopman import KoopmanModel
from ssprog.programming.steady_state import check_assumption2, spectral_facts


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
    """u (physical, (..., m)) -> the additive model's steady state on the class of ``x0``,
    differentiable in float64 (same interface as `SteadyStateMap`)."""

    model: KoopmanModel
    C: np.ndarray
    x0: np.ndarray
    _M: torch.Tensor = field(init=False, repr=False)
    _NtKu: torch.Tensor = field(init=False, repr=False)
    _fixed: torch.Tensor = field(init=False, repr=False)

    def __post_init__(self) -> None:
        m = self.model
        if m.mixed != "none":
            raise NotImplementedError(
                f"model.mixed={m.mixed!r}: steady states on a conservation class are only "
                "available for the additive model (mixed: none)")
        W = conserved_rows(m, self.C)
        N = null_space(W)
        Q, R = np.linalg.qr(W.T)
        totals = np.asarray(self.C, float) @ (np.asarray(self.x0, float) - m.x_scaler.mean)
        Kx, Ku = m.Kx.numpy(), m.Ku.numpy()
        self._M = torch.as_tensor(np.vstack([N.T @ (np.eye(len(Kx)) - Kx), Q.T]))
        self._NtKu = torch.as_tensor(N.T @ Ku)
        self._fixed = torch.as_tensor(np.linalg.solve(R.T, totals))

    def check_assumptions(self, max_spectral_radius: float = 1.0) -> dict[str, float]:
        """Assumption 2 and stability for A = N^T Kx N (raising `AssumptionViolation`), plus
        the spectral facts of the full Kx and how well the model conserves the totals."""
        facts = check_assumption2(class_operator(self.model, self.C), max_spectral_radius)
        full = spectral_facts(self.model.Kx)
        return {**{f"class_{k}": v for k, v in facts.items()}, **full,
                **conservation_facts(self.model, self.C)}

    def constraints(self, margin: float | None = None) -> list:
        """No constraints: the additive model's transition is checked once."""
        return []

    def solution_report(self, u: np.ndarray | torch.Tensor,
                        margin: float | None = None) -> dict[str, float]:
        """Facts to log for u*: re-lift gap and the spectral radius on the class."""
        rho = float(np.abs(np.linalg.eigvals(class_operator(self.model, self.C))).max())
        return {"relift_gap": self.relift_gap(torch.as_tensor(np.asarray(u, float))),
                "spectral_radius_at_u_star": rho}

    def _scaled_input(self, u: torch.Tensor) -> torch.Tensor:
        return self.model.u_scaler.transform(torch.as_tensor(u, dtype=torch.float64))

    def lifted(self, u: torch.Tensor) -> torch.Tensor:
        """psi_x(x_e) on the class, for inputs u (..., m)."""
        top = self.model.lift_u(self._scaled_input(u)) @ self._NtKu.T
        rhs = torch.cat([top, self._fixed.expand(*top.shape[:-1], -1)], dim=-1)
        M = self._M.expand(*rhs.shape[:-1], *self._M.shape)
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
