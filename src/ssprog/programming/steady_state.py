"""Equilibria of a `KoopmanModel` as differentiable float64 functions of the input u.

The paper's program (its equation ssOptFinal) for each form of the mixed term, with
psi_u = psi_u(u), P the projection onto the state part and M(.) the separable mixed features:

* ``none`` (K_xu = 0): psi_e = (I - Kx)^{-1} Ku psi_u.
* ``sep_ux``: psi_x+ = A(u) psi_x + Ku psi_u with A(u) = Kx + K_xu M_u(u), so
  psi_e = (I - A(u))^{-1} Ku psi_u, explicit. It is only meaningful where A(u) is stable:
  the program adds the constraint rho(A(u)) <= 1 - margin (`stability_constraint`), which
  keeps the optimiser away from the poles of (I - A(u))^{-1}.
* ``sep_xu``: the mixed term M_x(x) psi_u is evaluated on the re-lifted state psi_x(x), so
  psi_e = (I - Kx)^{-1} [K_xu M_x(x_e) psi_u + Ku psi_u] is implicit in x_e.
* ``full``: a network psi_xu(x, u): psi_e = (I - Kx)^{-1} [K_xu psi_xu(x_e, u) + Ku psi_u].

For the two implicit forms the unknown is the state part z_e (standardised, n entries): it is
a root of F(z) = z - P (I - Kx)^{-1} [K_xu psi_xu(z, v) + Ku psi_u(v)], found by damped Newton
with exact (autograd) Jacobians. Well posedness: the root problem needs I - Kx invertible
(Assumption 2) and, at the root, an invertible J = dF/dz = I - dG/dz. Then by the implicit
function theorem z_e(u) is locally unique and smooth, and its gradient is
dz_e/du = -J^{-1} dF/du; it is obtained exactly by differentiating one Newton step taken from
the (detached) converged root. The root is globally unique when G(., u) is a contraction
(||dG/dz|| < 1 everywhere); `implicit_facts` reports ||dG/dz|| and the smallest singular value
of J at a solution. Where Newton does not converge, a single input raises `NotConverged`; in
a batch of inputs the failed rows are NaN (so grid scans treat them as infeasible). The same holds
for the explicit forms where I - A(u) is singular (`NoEquilibrium`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ssprog.models.koopman import KoopmanModel, mixed_features

IMPLICIT_FORMS = ("sep_xu", "full")


class AssumptionViolation(RuntimeError):
    """The learned model breaks the paper's Assumption 2 (I - Kx singular) or is unstable."""


class NoEquilibrium(RuntimeError):
    """The model has no (unique) equilibrium at this input."""


class NotConverged(NoEquilibrium):
    """The implicit steady-state solve (Newton) did not converge."""


def spectral_facts(K: np.ndarray | torch.Tensor) -> dict[str, float]:
    """Spectral radius of K and how close I - K is to singular."""
    K = np.asarray(torch.as_tensor(K).detach().cpu().numpy(), float)
    eig = np.linalg.eigvals(K)
    closest = eig[np.argmin(np.abs(eig - 1))]
    sv = np.linalg.svd(np.eye(len(K)) - K, compute_uv=False)
    return {
        "spectral_radius": float(np.abs(eig).max()),
        "eig_closest_to_1_real": float(closest.real),
        "eig_closest_to_1_imag": float(closest.imag),
        "eig_distance_to_1": float(abs(closest - 1)),
        "I_minus_Kx_min_singular_value": float(sv.min()),
        "I_minus_Kx_condition": float(sv.max() / max(sv.min(), 1e-300)),
    }


def check_assumption2(
    Kx: np.ndarray | torch.Tensor, max_spectral_radius: float = 1.0, min_distance: float = 1e-6
) -> dict[str, float]:
    """Spectral facts of Kx; raise `AssumptionViolation` when I - Kx is (numerically) singular
    or the spectral radius is not below ``max_spectral_radius``."""
    facts = spectral_facts(Kx)
    if (
        facts["eig_distance_to_1"] < min_distance
        or facts["I_minus_Kx_condition"] > 1 / min_distance
    ):
        closest = complex(facts["eig_closest_to_1_real"], facts["eig_closest_to_1_imag"])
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


def rowwise_jacobian(fn, z: torch.Tensor, create_graph: bool = False) -> torch.Tensor:
    """d fn(z)[b] / d z[b] ((B, k, n)) for a map of independent rows (B, n) -> (B, k), by
    one reverse pass per output; with ``create_graph`` the result stays differentiable."""
    with torch.enable_grad():
        if not z.requires_grad:
            z = z.detach().requires_grad_(True)
        out = fn(z)
        cols = [
            torch.autograd.grad(
                out[:, i].sum(), z, retain_graph=True, create_graph=create_graph, allow_unused=True
            )[0]
            for i in range(out.shape[-1])
        ]
    cols = [torch.zeros_like(z) if c is None else c for c in cols]
    return torch.stack(cols, -2)


def spectral_radius(A: torch.Tensor) -> torch.Tensor:
    """max |eig(A)| over the last two axes, differentiable (simple eigenvalues); inf for
    matrices with non-finite entries (LAPACK must never see those)."""
    finite = torch.isfinite(A).all(-1).all(-1)
    safe = torch.where(finite[..., None, None], A, torch.zeros_like(A))
    rho = torch.linalg.eigvals(safe).abs().amax(-1)
    return torch.where(finite, rho, torch.full_like(rho, float("inf")))


@dataclass
class SteadyStateMap:
    """u (physical, (..., m)) -> predicted steady state, differentiable in float64.

    ``newton_tol`` / ``newton_maxiter`` control the implicit solve of ``sep_xu`` and ``full``.
    """

    model: KoopmanModel
    newton_tol: float = 1e-10
    newton_maxiter: int = 50

    def __post_init__(self) -> None:
        m = self.model
        self._eye = torch.eye(m.n_lift, dtype=torch.float64)
        if m.mixed in IMPLICIT_FORMS:
            self._lu = torch.linalg.lu_factor(self._eye - m.Kx)

    @property
    def implicit(self) -> bool:
        """Whether the steady state is a root problem (``sep_xu``, ``full``)."""
        return self.model.mixed in IMPLICIT_FORMS

    def _scaled_input(self, u: torch.Tensor) -> torch.Tensor:
        return self.model.u_scaler.transform(torch.as_tensor(u, dtype=torch.float64))

    # ---- assumptions and stability ---------------------------------------------------------
    def check_assumptions(self, max_spectral_radius: float = 1.0) -> dict[str, float]:
        """Spectral facts of Kx, raising `AssumptionViolation` where the form needs it.

        ``none``: Assumption 2 and rho(Kx) < ``max_spectral_radius``. ``sep_xu`` / ``full``:
        I - Kx invertible (their equilibrium formula inverts it); Kx alone is not their
        linearisation, so its radius is only reported. ``sep_ux``: Kx is never the transition
        matrix (psi_u has a constant), nothing is required of it; stability is the program's
        constraint on rho(A(u)).
        """
        form = self.model.mixed
        if form == "none":
            return check_assumption2(self.model.Kx, max_spectral_radius)
        if form in IMPLICIT_FORMS:
            return check_assumption2(self.model.Kx, float("inf"))
        return spectral_facts(self.model.Kx)

    def transition(self, u: torch.Tensor) -> torch.Tensor:
        """The lifted model's linearisation d psi+/d psi at its equilibrium ((..., nL, nL)):
        Kx (``none``), A(u) = Kx + K_xu M_u(u) (``sep_ux``, independent of the state), or the
        Jacobian of the step at psi_e(u) for the implicit forms."""
        m = self.model
        if m.mixed == "none":
            return m.Kx.expand(*torch.as_tensor(u).shape[:-1], -1, -1)
        v = self._scaled_input(u)
        pu = m.lift_u(v)
        if m.mixed == "sep_ux":
            blocks = m.Kxu.reshape(m.n_lift, pu.shape[-1], m.n_lift).transpose(0, 1)
            return m.Kx + torch.einsum("...j,jab->...ab", pu, blocks)
        z = self.lifted(u)[..., : m.n_states]
        jac = self._mixed_jacobian(z, v)  # (..., nL, n)
        pad = torch.zeros(*jac.shape[:-1], m.n_lift - m.n_states, dtype=jac.dtype)
        return m.Kx + torch.cat([jac, pad], -1)

    def spectral_radius(self, u: torch.Tensor) -> torch.Tensor:
        """rho of `transition` (< 1: the model's equilibrium attracts)."""
        return spectral_radius(self.transition(u))

    def stability_constraint(self, margin: float):
        """g(u) = 1 - margin - rho(A(u)) >= 0, for `solve_program`'s ``constraints``."""

        def g(u: torch.Tensor) -> torch.Tensor:
            return 1.0 - margin - self.spectral_radius(u)

        return g

    def constraints(self, margin: float | None) -> list:
        """The program's constraints for this form: the stability constraint for the mixed
        forms (none for ``none``, whose transition Kx is checked once), or none if ``margin``
        is None."""
        if margin is None or self.model.mixed == "none":
            return []
        return [self.stability_constraint(margin)]

    # ---- equilibria ------------------------------------------------------------------------
    def _mixed(self, z: torch.Tensor, v: torch.Tensor, pu: torch.Tensor) -> torch.Tensor:
        """psi_xu of the implicit forms on the re-lifted state z."""
        m = self.model
        if m.mixed == "full":
            return m.lift_xu(z, v)
        return mixed_features("sep_xu", m.lift_x(z), pu)

    def _fixed_map(self, z: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """psi = (I - Kx)^{-1} [K_xu psi_xu(z, v) + Ku psi_u(v)] for the implicit forms."""
        m = self.model
        pu = m.lift_u(v)
        rhs = self._mixed(z, v, pu) @ m.Kxu.T + pu @ m.Ku.T
        return torch.linalg.lu_solve(*self._lu, rhs.unsqueeze(-1)).squeeze(-1)

    def _residual(self, z: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        return z - self._fixed_map(z, v)[..., : self.model.n_states]

    def _residual_jacobian(self, z: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """dF/dz per row ((B, n, n)) for a batch z (B, n), without a graph."""
        return rowwise_jacobian(lambda zz: self._residual(zz, v.detach()), z.detach())

    def _mixed_jacobian(self, z: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """d (K_xu psi_xu) / dz per row ((..., nL, n)), differentiable in z and v."""
        shape = z.shape[:-1]
        z2, v2 = z.reshape(-1, z.shape[-1]), v.reshape(-1, v.shape[-1])
        pu = self.model.lift_u(v2)
        jac = rowwise_jacobian(
            lambda zz: self._mixed(zz, v2, pu) @ self.model.Kxu.T, z2, create_graph=True
        )
        return jac.reshape(*shape, *jac.shape[-2:])

    def _initial_guess(self, v: torch.Tensor) -> torch.Tensor:
        """The bilinear (frozen-lift) equilibrium for ``sep_xu``, the additive one for
        ``full``; rows where that is not finite start at the training mean (z = 0)."""
        m = self.model
        pu = m.lift_u(v)
        b = pu @ m.Ku.T
        if m.mixed == "sep_xu":
            blocks = m.Kxu.reshape(m.n_lift, m.n_lift, pu.shape[-1]).permute(2, 0, 1)
            A = m.Kx + torch.einsum("...j,jab->...ab", pu, blocks)
            psi = torch.linalg.solve_ex(self._eye - A, b.unsqueeze(-1))[0].squeeze(-1)
        else:
            psi = torch.linalg.lu_solve(*self._lu, b.unsqueeze(-1)).squeeze(-1)
        z = psi[..., : m.n_states]
        return torch.where(torch.isfinite(z).all(-1, keepdim=True), z, torch.zeros_like(z))

    def solve_state(self, v: torch.Tensor) -> tuple[torch.Tensor, dict]:
        """Damped Newton for the implicit forms on a batch of scaled inputs v (B, m), without
        gradients. Returns z (B, n) (NaN rows where it failed) and facts about the solve."""
        with torch.no_grad():
            z = self._initial_guess(v)
            res = self._residual(z, v)
            norm = res.abs().amax(-1).nan_to_num(nan=float("inf"))
            done = norm <= self.newton_tol * (1 + z.abs().amax(-1))
            it = 0
            while not bool(done.all()) and it < self.newton_maxiter:
                it += 1
                idx = (~done).nonzero().squeeze(-1)
                zi, vi = z[idx], v[idx]
                try:
                    step = torch.linalg.solve(
                        self._residual_jacobian(zi, vi), res[idx].unsqueeze(-1)
                    ).squeeze(-1)
                except RuntimeError:  # singular Jacobian somewhere: gradient-like fallback
                    step = torch.linalg.lstsq(
                        self._residual_jacobian(zi, vi), res[idx].unsqueeze(-1)
                    ).solution.squeeze(-1)
                t = torch.ones(len(idx), 1, dtype=z.dtype)
                for _ in range(30):  # backtracking on the residual's max norm
                    trial = zi - t * step
                    r_trial = self._residual(trial, vi)
                    n_trial = r_trial.abs().amax(-1).nan_to_num(nan=float("inf"))
                    better = n_trial < norm[idx]
                    if bool(better.all()):
                        break
                    t = torch.where(better[:, None], t, t / 2)
                z[idx] = torch.where(better[:, None], trial, zi)
                res[idx] = torch.where(better[:, None], r_trial, res[idx])
                norm[idx] = torch.where(better, n_trial, norm[idx])
                stuck = ~better
                done[idx] = (norm[idx] <= self.newton_tol * (1 + z[idx].abs().amax(-1))) | stuck
            ok = norm <= self.newton_tol * (1 + z.abs().amax(-1))
        facts = {"newton_iterations": it, "max_residual": float(norm.max()), "converged": ok}
        return torch.where(ok[:, None], z, torch.full_like(z, float("nan"))), facts

    def _implicit_lifted(self, u: torch.Tensor) -> torch.Tensor:
        m = self.model
        u = torch.as_tensor(u, dtype=torch.float64)
        single = u.ndim == 1
        v = self._scaled_input(u).reshape(-1, m.n_inputs)
        z_star, facts = self.solve_state(v.detach())
        if single and not bool(facts["converged"].all()):
            raise NotConverged(
                f"implicit steady state ({m.mixed}) did not converge at "
                f"u={np.round(u.detach().numpy(), 6).tolist()}: residual "
                f"{facts['max_residual']:.3g} > tol {self.newton_tol:g} after "
                f"{facts['newton_iterations']} Newton steps (model.mixed={m.mixed})"
            )
        ok = facts["converged"]
        zs = torch.where(ok[:, None], z_star, torch.zeros_like(z_star))
        # one Newton step from the detached root: its derivative in u is -J^{-1} dF/du
        # (implicit function theorem); its value is the root itself
        J = self._residual_jacobian(zs, v.detach()).detach()
        well_posed = torch.linalg.svdvals(J).amin(-1) > 1e-12
        if single and not bool(well_posed.all()):
            raise NotConverged(
                f"implicit steady state ({m.mixed}) is not well posed at u="
                f"{np.round(u.detach().numpy(), 6).tolist()}: dF/dz is singular "
                "at the root (implicit function theorem does not apply)"
            )
        ok = ok & well_posed
        J = torch.where(ok[:, None, None], J, torch.eye(m.n_states, dtype=J.dtype))
        z = zs - torch.linalg.solve(J, self._residual(zs, v).unsqueeze(-1)).squeeze(-1)
        psi = self._fixed_map(z, v)
        psi = torch.where(ok[:, None], psi, torch.full_like(psi, float("nan")))
        return psi.reshape(*u.shape[:-1], m.n_lift)

    def lifted(self, u: torch.Tensor) -> torch.Tensor:
        """psi_x(x_e) for inputs u (..., m)."""
        m = self.model
        if self.implicit:
            return self._implicit_lifted(u)
        u = torch.as_tensor(u, dtype=torch.float64)
        b = m.lift_u(self._scaled_input(u)) @ m.Ku.T
        psi, info = torch.linalg.solve_ex(self._eye - self.transition(u), b.unsqueeze(-1))
        singular = info != 0
        if bool(singular.any()):
            if u.ndim == 1:
                raise NoEquilibrium(
                    f"I - A(u) is singular at u="
                    f"{np.round(u.detach().numpy(), 6).tolist()}: no unique "
                    f"equilibrium (model.mixed={m.mixed})"
                )
            psi = torch.where(singular[..., None, None], torch.nan, psi)
        return psi.squeeze(-1)

    def __call__(self, u: torch.Tensor) -> torch.Tensor:
        """Predicted steady state x_e (..., n) in physical units."""
        psi = self.lifted(u)
        return self.model.x_scaler.inverse(psi[..., : self.model.n_states])

    # ---- diagnostics -----------------------------------------------------------------------
    def relift_gap(self, u: torch.Tensor) -> float:
        """max |psi_x(z_e) - psi_e|: how far the solved lifted state is from re-lifting its
        own state part (0 for an exactly consistent model)."""
        with torch.no_grad():
            psi = self.lifted(u)
            return float((self.model.lift_x(psi[..., : self.model.n_states]) - psi).abs().max())

    def implicit_facts(self, u: np.ndarray | torch.Tensor) -> dict[str, float]:
        """Well-posedness facts of the implicit solve at one input: Newton iterations and
        residual, ||dG/dz||_2 (< 1: locally a contraction) and the smallest singular value of
        J = I - dG/dz (> 0: locally unique, differentiable root). Empty for explicit forms."""
        if not self.implicit:
            return {}
        v = self._scaled_input(torch.as_tensor(u, dtype=torch.float64)).reshape(1, -1)
        z, facts = self.solve_state(v)
        if not bool(facts["converged"].all()):
            return {
                "newton_iterations": facts["newton_iterations"],
                "newton_residual": facts["max_residual"],
                "newton_converged": 0.0,
            }
        with torch.no_grad():
            J = self._residual_jacobian(z, v)[0]
        G = torch.eye(len(J), dtype=J.dtype) - J
        return {
            "newton_iterations": float(facts["newton_iterations"]),
            "newton_residual": facts["max_residual"],
            "newton_converged": 1.0,
            "implicit_dG_dz_norm": float(torch.linalg.matrix_norm(G, ord=2)),
            "implicit_jacobian_min_singular_value": float(torch.linalg.svdvals(J).min()),
        }

    def solution_report(
        self, u: np.ndarray | torch.Tensor, margin: float | None = None
    ) -> dict[str, float]:
        """Facts to log for a solution u*: re-lift gap, rho(A(u*)), the stability
        constraint's slack (mixed forms, when ``margin`` is set) and `implicit_facts`."""
        u = torch.as_tensor(np.asarray(u, float))
        with torch.no_grad():
            rho = float(self.spectral_radius(u))
        out = {"relift_gap": self.relift_gap(u), "spectral_radius_at_u_star": rho}
        if margin is not None and self.model.mixed != "none":
            out["stability_constraint_slack"] = 1.0 - margin - rho
            out["stability_constraint_active"] = float(abs(1.0 - margin - rho) < 1e-6)
        out.update(self.implicit_facts(u))
        return out

    def numpy(self, u: np.ndarray) -> np.ndarray:
        """Predicted steady states for a batch of inputs, as numpy."""
        with torch.no_grad():
            return self(torch.as_tensor(np.asarray(u, float))).numpy()
