"""The paper's combinatorial promoter: 11 mass-action species driven by an activator inducer u0
and a repressor inducer u1 (del Vecchio & Murray's network; reaction numbers as in the paper).

States: x0 activator A, x1 repressor R, x2 A bound to u0 (active A*), x3 R bound to u1
(inactive), x4 free promoter DNA, x5 DNA:A*, x6 DNA:R, x7 DNA:A*:R, x8 RNA polymerase,
x9 DNA:A*:RNAP, x10 gene product.

As printed, dx10 = k8f x9 - delta x9^2 does not depend on x10, so x10 grows without bound and
there is no equilibrium. `CombinatorialPromoter` (the default) applies the minimal correction
dx10 = k8f x9 - delta x10 (first-order decay of the product); `CombinatorialPromoterPrinted`
keeps the literal printed form.
"""

from __future__ import annotations

import numpy as np

from ssprog.systems.base import System

#: Rows of conserved totals: activator x0+x2+x5+x7+x9, RNAP x8+x9, DNA x4+x5+x6+x7+x9.
CONSERVATION = np.array([
    [1, 0, 1, 0, 0, 1, 0, 1, 0, 1, 0],
    [0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 0],
    [0, 0, 0, 0, 1, 1, 1, 1, 0, 1, 0],
], dtype=float)  # fmt: skip


class CombinatorialPromoter(System):
    """The paper's equation combPromoter with dx10 = k8f x9 - delta x10 (corrected)."""

    name = "combinatorial_promoter"
    state_names = tuple(f"x{i}" for i in range(11))
    input_names = ("u0", "u1")
    state_descriptions = (
        "A", "R", "A*", "R:u1", "DNA", "DNA:A*", "DNA:R", "DNA:A*:R", "RNAP", "DNA:A*:RNAP",
        "product",
    )  # fmt: skip
    default_params = {
        "k1f": 0.01, "k1r": 0.09, "k2f": 0.005, "k2r": 0.2, "k3f": 0.55, "k3r": 0.1,
        "k4f": 0.184, "k4r": 0.002, "k5f": 0.092, "k5r": 0.25, "k6f": 0.82, "k6r": 0.15,
        "k7f": 0.85, "k7r": 0.1, "k8f": 0.1, "delta": 0.1,
    }  # fmt: skip

    def product_rate(self, x9: np.ndarray, x10: np.ndarray) -> np.ndarray:
        """dx10: transcription from DNA:A*:RNAP minus first-order decay of the product."""
        return self.params["k8f"] * x9 - self.params["delta"] * x10

    def rhs(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """dx/dt of the promoter network (mass action)."""
        p = self.params
        x0, x1, x2, x3, x4, x5, x6, x7, x8, x9, x10 = np.moveaxis(x, -1, 0)
        u0, u1 = np.moveaxis(u, -1, 0)
        r1 = p["k1f"] * x0 * u0 - p["k1r"] * x2  # A + u0 <-> A*
        r2 = p["k2f"] * x1 * u1 - p["k2r"] * x3  # R + u1 <-> R:u1
        r3 = p["k3f"] * x2 * x4 - p["k3r"] * x5  # A* + DNA <-> DNA:A*
        r4 = p["k4f"] * x1 * x4 - p["k4r"] * x6  # R + DNA <-> DNA:R
        r5 = p["k5f"] * x1 * x5 - p["k5r"] * x7  # R + DNA:A* <-> DNA:A*:R
        r6 = p["k6f"] * x2 * x6 - p["k6r"] * x7  # A* + DNA:R <-> DNA:A*:R
        r7 = p["k7f"] * x5 * x8 - p["k7r"] * x9  # DNA:A* + RNAP <-> DNA:A*:RNAP
        r8 = p["k8f"] * x9  # DNA:A*:RNAP -> DNA:A* + RNAP + product
        return np.stack(
            [
                -r1,
                -r2 - r4 - r5 + 0.2 * x10,
                r1 - r3 - r6,
                r2 - 0.2 * x3,
                -r3 - r4,
                r3 - r5 - r7 + r8,
                r4 - r6,
                r5 + r6,
                -r7 + r8,
                r7 - r8,
                self.product_rate(x9, x10),
            ],
            axis=-1,
        )

    def conservation_laws(self) -> np.ndarray:
        """Activator, RNAP and DNA totals (rows c with c @ f(x, u) = 0)."""
        return CONSERVATION.copy()


class CombinatorialPromoterPrinted(CombinatorialPromoter):
    """The equations exactly as printed: dx10 = k8f x9 - delta x9^2 (no equilibrium)."""

    name = "combinatorial_promoter_printed"

    def product_rate(self, x9: np.ndarray, x10: np.ndarray) -> np.ndarray:
        """dx10 as printed; independent of x10, so x10 drifts whenever x9 != k8f / delta."""
        return self.params["k8f"] * x9 - self.params["delta"] * x9**2
