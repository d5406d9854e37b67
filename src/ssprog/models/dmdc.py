"""DMD with control: x+ = A x + B u (+ c), [A B] = Xf [Xp; Up]^+ by least squares.

Fitted in physical units, as in the paper, and returned as a `KoopmanModel` in standardised
coordinates (identity lifting; the input lifting is [v; 1], whose constant carries the offset
the change of coordinates creates). The steady state (I - A)^-1 (B u + c) is affine in u, so a
linear objective is optimal at a vertex of the input box (paper, Sec. III-A).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from ssprog.data.trajectories import Standardizer, TrajectoryData
from ssprog.models.contract import ClosedForm, registered
from ssprog.models.koopman import KoopmanModel

VERTEX_NOTE = (
    "DMDc: the predicted steady state is affine in u, so a linear objective is "
    "optimal at a vertex of the input box (paper, Sec. III-A)"
)


def solve_lstsq(
    G: np.ndarray, Y: np.ndarray, rank: int | None = None, alpha: float | np.ndarray = 0.0
) -> np.ndarray:
    """W minimising ||G W - Y||_F (rows are samples) with numpy's least squares.

    ``rank`` keeps the leading singular directions of G (truncated SVD); ``alpha`` > 0 adds
    the Tikhonov term alpha ||W||_F^2 by solving the augmented system [G; sqrt(alpha) I]
    (an array: one weight per regressor, i.e. per row of W).
    """
    alpha = np.asarray(alpha, float)
    if rank is not None and np.any(alpha > 0):
        raise ValueError("model.rank and model.alpha: use rank truncation or Tikhonov, not both")
    if np.any(alpha < 0):
        raise ValueError(f"model.alpha: must be >= 0, got {alpha.min()}")
    if rank is not None:
        if not 1 <= rank <= min(G.shape):
            raise ValueError(f"model.rank: must be in 1..{min(G.shape)}, got {rank}")
        U, s, Vt = np.linalg.svd(G, full_matrices=False)
        return Vt[:rank].T @ ((U[:, :rank].T @ Y) / s[:rank, None])
    if np.any(alpha > 0):
        p = G.shape[1]
        G = np.vstack([G, np.diag(np.sqrt(np.broadcast_to(alpha, (p,))))])
        Y = np.vstack([Y, np.zeros((p, Y.shape[1]))])
    return np.linalg.lstsq(G, Y, rcond=None)[0]


def fit_facts(G: np.ndarray, Y: np.ndarray, W: np.ndarray) -> dict[str, float]:
    """Size, conditioning and relative residual of a least-squares fit (for logging)."""
    s = np.linalg.svd(G, compute_uv=False)
    tol = s.max() * max(G.shape) * np.finfo(float).eps
    return {
        "fit_n_samples": float(G.shape[0]),
        "fit_n_regressors": float(G.shape[1]),
        "fit_regressor_rank": float((s > tol).sum()),
        "fit_regressor_condition": float(s.max() / max(s.min(), 1e-300)),
        "fit_rel_residual": float(np.linalg.norm(G @ W - Y) / np.linalg.norm(Y)),
    }


@registered
class DMDc(ClosedForm, nn.Module):
    """DMDc with optional offset (``affine``), rank truncation and the two-stage variant
    (A, c from unforced trajectories first, then B with them fixed)."""

    def __init__(
        self,
        n_states: int,
        n_inputs: int,
        affine: bool = False,
        rank: int | None = None,
        two_stage: bool = False,
    ) -> None:
        super().__init__()
        if rank is not None and not 1 <= rank <= n_states + n_inputs + int(affine):
            raise ValueError(
                f"model.rank: must be in 1..{n_states + n_inputs + int(affine)}, got {rank}"
            )
        self.n_states, self.n_inputs = n_states, n_inputs
        self.affine, self.rank, self.two_stage = affine, rank, two_stage
        self.register_buffer("A", torch.zeros(n_states, n_states, dtype=torch.float64))
        self.register_buffer("B", torch.zeros(n_states, n_inputs, dtype=torch.float64))
        self.register_buffer("c", torch.zeros(n_states, dtype=torch.float64))
        self.register_buffer("fitted", torch.tensor(False))

    def _design(self, xp: np.ndarray, up: np.ndarray | None) -> np.ndarray:
        cols = [xp] + ([up] if up is not None else [])
        if self.affine:
            cols.append(np.ones((len(xp), 1)))
        return np.hstack(cols)

    def fit(
        self,
        train: TrajectoryData,
        x_scaler: Standardizer | None = None,
        u_scaler: Standardizer | None = None,
        **unused: object,
    ) -> dict[str, float]:
        """Least-squares fit on the snapshot matrices of ``train`` (physical units; the
        scalers, validation data and training setup are not used). Returns facts to log."""
        n, m = self.n_states, self.n_inputs
        unforced = np.all(train.U == 0, axis=(1, 2))
        if not self.two_stage:
            xp, xf, up = (a.T for a in train.snapshots())
            G = self._design(xp, up)
            W = solve_lstsq(G, xf, self.rank)
            A, B = W[:n].T, W[n : n + m].T
            c = W[n + m].T if self.affine else np.zeros(n)
            facts = fit_facts(G, xf, W)
        else:
            if not unforced.any() or unforced.all():
                raise ValueError(
                    "model.two_stage: needs both unforced (u = 0) and forced training "
                    f"trajectories, got {int(unforced.sum())} of {len(unforced)} unforced "
                    "(set dataset.generator.n_unforced > 0)"
                )
            xp0, xf0, _ = (a.T for a in train.subset(np.flatnonzero(unforced)).snapshots())
            G0 = self._design(xp0, None)
            W0 = solve_lstsq(G0, xf0, self.rank)
            A = W0[:n].T
            c = W0[n].T if self.affine else np.zeros(n)
            xp, xf, up = (a.T for a in train.subset(np.flatnonzero(~unforced)).snapshots())
            Wb = solve_lstsq(up, xf - xp @ A.T - c)
            B = Wb.T
            facts = {f"stage1_{k}": val for k, val in fit_facts(G0, xf0, W0).items()}
            facts.update(fit_facts(up, xf - xp @ A.T - c, Wb))
        facts["fit_n_unforced_trajectories"] = float(unforced.sum())
        facts["n_lift_x"] = float(n)
        for name, val in (("A", A), ("B", B), ("c", c)):
            getattr(self, name).copy_(torch.as_tensor(val, dtype=torch.float64))
        self.fitted.fill_(True)
        facts["fit_Kx_spectral_radius"] = float(np.abs(np.linalg.eigvals(A)).max())
        return facts

    def to_koopman(self, x_scaler: Standardizer, u_scaler: Standardizer) -> KoopmanModel:
        """The fit as a `KoopmanModel` on z = (x - mx) / sx, v = (u - mu) / su:
        z+ = S^-1 A S z + [S^-1 B Su, S^-1 (A mx + B mu + c - mx)] [v; 1]."""
        if not bool(self.fitted):
            raise RuntimeError("DMDc.to_koopman: the model has not been fitted")
        sx, mx = (torch.as_tensor(a, dtype=torch.float64) for a in (x_scaler.std, x_scaler.mean))
        su, mu = (torch.as_tensor(a, dtype=torch.float64) for a in (u_scaler.std, u_scaler.mean))
        A, B, c = self.A, self.B, self.c
        Kx = A * sx[None, :] / sx[:, None]
        offset = (A @ mx + B @ mu + c - mx) / sx
        Ku = torch.cat([B * su[None, :] / sx[:, None], offset[:, None]], dim=1)
        return KoopmanModel(
            Kx=Kx,
            Ku=Ku,
            lift_x=_identity,
            lift_u=_with_constant,
            x_scaler=x_scaler,
            u_scaler=u_scaler,
            n_states=self.n_states,
            n_inputs=self.n_inputs,
            info={"estimator": "dmdc", "steady_state_affine_in_u": True, "note": VERTEX_NOTE},
        )


def _identity(z: torch.Tensor) -> torch.Tensor:
    return z


def _with_constant(v: torch.Tensor) -> torch.Tensor:
    return torch.cat([v, torch.ones_like(v[..., :1])], dim=-1)
