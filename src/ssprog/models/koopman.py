"""`KoopmanModel`: a fitted lifted linear model with control, shared by every estimator.

psi_x(z+) = Kx psi_x(z) + Kxu psi_xu(z, v) + Ku psi_u(v), in standardised coordinates
z = (x - mean_x) / std_x and v = (u - mean_u) / std_u. Observables are state-inclusive: the first
n entries of psi_x(z) are z and the first m entries of psi_u(v) are v. All arithmetic is float64.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from ssprog.data.trajectories import Standardizer

Lift = Callable[[torch.Tensor], torch.Tensor]
MIXED_FORMS = ("none", "sep_ux", "sep_xu", "full")


def mixed_features(form: str, psi_x: torch.Tensor, psi_u: torch.Tensor) -> torch.Tensor:
    """psi_xu for the separable forms: every lifted input feature times every lifted state
    feature. ``sep_ux`` orders it as M_u(u) psi_x (u-major), ``sep_xu`` as M_x(x) psi_u."""
    if form == "sep_ux":
        return (psi_u[..., :, None] * psi_x[..., None, :]).flatten(-2)
    if form == "sep_xu":
        return (psi_x[..., :, None] * psi_u[..., None, :]).flatten(-2)
    raise ValueError(f"no separable mixed features for form {form!r}")


@dataclass
class KoopmanModel:
    """A fitted Koopman model with control; the interface every estimator returns."""

    Kx: torch.Tensor
    Ku: torch.Tensor
    lift_x: Lift
    lift_u: Lift
    x_scaler: Standardizer
    u_scaler: Standardizer
    n_states: int
    n_inputs: int
    mixed: str = "none"
    Kxu: torch.Tensor | None = None
    lift_xu: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None = None
    info: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.mixed not in MIXED_FORMS:
            raise ValueError(f"model.mixed: unknown form {self.mixed!r} (known: {MIXED_FORMS})")
        self.Kx = torch.as_tensor(self.Kx, dtype=torch.float64)
        self.Ku = torch.as_tensor(self.Ku, dtype=torch.float64)
        if self.Kxu is not None:
            self.Kxu = torch.as_tensor(self.Kxu, dtype=torch.float64)
        if self.mixed != "none" and self.Kxu is None:
            raise ValueError(f"mixed form {self.mixed!r} needs Kxu")

    @property
    def n_lift(self) -> int:
        """Number of state observables n_L."""
        return self.Kx.shape[0]

    def psi_xu(
        self, psi_x: torch.Tensor, psi_u: torch.Tensor, z: torch.Tensor, v: torch.Tensor
    ) -> torch.Tensor:
        """Mixed observables for this model's form: ``sep_ux`` uses the propagated psi_x,
        ``sep_xu`` re-lifts the state part z (so its steady state is implicit in x_e)."""
        if self.mixed == "full":
            return self.lift_xu(z, v)
        if self.mixed == "sep_xu":
            return mixed_features("sep_xu", self.lift_x(z), psi_u)
        return mixed_features(self.mixed, psi_x, psi_u)

    def step(self, psi_x: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """One step of the lifted model from psi_x (..., n_L) under scaled input v (..., m)."""
        psi_u = self.lift_u(v)
        out = psi_x @ self.Kx.T + psi_u @ self.Ku.T
        if self.mixed != "none":
            out = out + self.psi_xu(psi_x, psi_u, psi_x[..., : self.n_states], v) @ self.Kxu.T
        return out

    @torch.no_grad()
    def predict(self, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Multi-step prediction from x0 (N, n) under inputs U (N, T, m), no re-feeding of
        true states: the lifted state is propagated and its state part read out.
        Returns (N, T + 1, n) in physical units."""
        z = torch.as_tensor(self.x_scaler.transform(np.atleast_2d(x0)), dtype=torch.float64)
        v = torch.as_tensor(self.u_scaler.transform(np.asarray(U, float)), dtype=torch.float64)
        psi = self.lift_x(z)
        states = [z]
        for k in range(v.shape[1]):
            psi = self.step(psi, v[:, k])
            states.append(psi[:, : self.n_states])
        return self.x_scaler.inverse(torch.stack(states, dim=1).numpy())

    def eigenvalues(self) -> np.ndarray:
        """Eigenvalues of Kx."""
        return np.linalg.eigvals(self.Kx.numpy())
