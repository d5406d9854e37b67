"""Equilibria of a `KoopmanModel` as differentiable float64 functions of the input u.

For K_xu = 0 (the paper's last constraint form): psi_x(x_e) = (I - Kx)^{-1} Ku psi_u(u).
For ``sep_ux``: psi_x(x_e) = (I - Kx - K_xu M_u(u))^{-1} Ku psi_u(u).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ssprog.models.koopman import KoopmanModel


class AssumptionViolation(RuntimeError):
    """The learned model breaks the paper's Assumption 2 (I - Kx singular) or is unstable."""


def check_assumption2(Kx: np.ndarray | torch.Tensor, max_spectral_radius: float = 1.0,
                      min_distance: float = 1e-6) -> dict[str, float]:
    """Spectral facts of Kx; raise `AssumptionViolation` when I - Kx is (numerically) singular
    or the spectral radius is not below ``max_spectral_radius``."""
    K = np.asarray(torch.as_tensor(Kx).detach().cpu().numpy(), float)
    eig = np.linalg.eigvals(K)
    closest = eig[np.argmin(np.abs(eig - 1))]
    sv = np.linalg.svd(np.eye(len(K)) - K, compute_uv=False)
    facts = {
        "spectral_radius": float(np.abs(eig).max()),
        "eig_closest_to_1_real": float(closest.real),
        "eig_closest_to_1_imag": float(closest.imag),
        "eig_distance_to_1": float(abs(closest - 1)),
        "I_minus_Kx_min_singular_value": float(sv.min()),
        "I_minus_Kx_condition": float(sv.max() / max(sv.min(), 1e-300)),
    }
    if facts["eig_distance_to_1"] < min_distance or sv.min() < min_distance * sv.max():
        raise AssumptionViolation(
            f"Assumption 2 fails: Kx has an eigenvalue at {closest:.6g} (distance to 1: "
            f"{facts['eig_distance_to_1']:.3g}), so I - Kx is singular and the steady state is "
            "not determined by u; no u* is reported"
        )
    if facts["spectral_radius"] >= max_spectral_radius:
        raise AssumptionViolation(
            f"learned model is unstable: spectral radius of Kx is {facts['spectral_radius']:.6g} "
            f">= {max_spectral_radius}; its equilibria are not attracting, no u* is reported"
        )
    return facts


@dataclass
class SteadyStateMap:
    """u (physical, (..., m)) -> predicted steady state, differentiable in float64."""

    model: KoopmanModel

    def __post_init__(self) -> None:
        if self.model.mixed not in ("none", "sep_ux"):
            raise NotImplementedError(
                f"steady state of mixed form {self.model.mixed!r} is not available in this map"
            )

    def _scaled_input(self, u: torch.Tensor) -> torch.Tensor:
        return self.model.u_scaler.transform(torch.as_tensor(u, dtype=torch.float64))

    def transition(self, u: torch.Tensor) -> torch.Tensor:
        """A(u): Kx for the additive model, Kx + K_xu M_u(u) for ``sep_ux`` ((..., nL, nL))."""
        m = self.model
        if m.mixed == "none":
            return m.Kx
        pu = m.lift_u(self._scaled_input(u))
        blocks = m.Kxu.reshape(m.n_lift, pu.shape[-1], m.n_lift).transpose(0, 1)
        return m.Kx + torch.einsum("...j,jab->...ab", pu, blocks)

    def lifted(self, u: torch.Tensor) -> torch.Tensor:
        """psi_x(x_e) for inputs u (..., m)."""
        m = self.model
        b = m.lift_u(self._scaled_input(u)) @ m.Ku.T
        eye = torch.eye(m.n_lift, dtype=torch.float64)
        return torch.linalg.solve(eye - self.transition(u), b.unsqueeze(-1)).squeeze(-1)

    def __call__(self, u: torch.Tensor) -> torch.Tensor:
        """Predicted steady state x_e (..., n) in physical units."""
        psi = self.lifted(u)
        return self.model.x_scaler.inverse(psi[..., : self.model.n_states])

    def relift_gap(self, u: torch.Tensor) -> float:
        """max |psi_x(z_e) - psi_e|: how far the solved lifted state is from re-lifting its
        own state part (0 for an exactly consistent model)."""
        with torch.no_grad():
            psi = self.lifted(u)
            return float((self.model.lift_x(psi[..., : self.model.n_states]) - psi).abs().max())

    def numpy(self, u: np.ndarray) -> np.ndarray:
        """Predicted steady states for a batch of inputs, as numpy."""
        with torch.no_grad():
            return self(torch.as_tensor(np.asarray(u, float))).numpy()
