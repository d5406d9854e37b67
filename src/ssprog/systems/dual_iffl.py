"""Two incoherent feed-forward loops sharing a reporter: the 4-inducer benchmark circuit.

Module A is the paper's IFFL front (x0..x3 driven by u0, u1, its parameters as printed);
module B is a second IFFL with its own parameters (x4..x7 driven by u2, u3). Both outputs
(x3, x7) activate the shared reporter x8, whose expression is slowed by the burden of the
two modules' middle nodes (x2, x6):

    dx8 = kr (x3 / (Kr + x3) + x7 / (Kr + x7)) / (1 + (x2 + x6) / Kb) - delta_r x8.

Every production term depends only on upstream states, so the Jacobian is triangular with a
negative diagonal: one globally attracting steady state for every input (monostable, no
conservation law). Maximising the reporter x8 has an interior optimum in all four inputs
(near u = (0.93, 3.73, 1.63, 1.65) in the box [0, 10]^4), coupled through the burden.
`DualIFFL3` holds u3 and `DualIFFL2` holds u2 and u3 at the parameters ``u2_held`` /
``u3_held``, so m = 2, 3, 4 run on the same circuit.
"""

from __future__ import annotations

import numpy as np

from ssprog.systems.base import System


class DualIFFL(System):
    """Two IFFLs (inducers u0, u1 and u2, u3) sharing the reporter x8; m = 4."""

    name = "dual_iffl"
    state_names = tuple(f"x{i}" for i in range(9))
    input_names = ("u0", "u1", "u2", "u3")
    state_descriptions = (
        "A activator", "A x1", "A middle", "A output", "B activator", "B x1", "B middle",
        "B output", "reporter",
    )  # fmt: skip
    default_params = {
        "k0": 1.0, "k1": 1.0, "k2": 0.5, "k3": 0.5, "k4": 2.0, "Kd1": 1.0, "Kd2": 1.0,
        "Kd4": 5.0, "k0b": 1.0, "k1b": 2.0, "k2b": 0.5, "k3b": 0.25, "k4b": 1.0, "Kd1b": 2.0,
        "Kd2b": 1.0, "Kd4b": 5.0, "delta0": 0.5, "delta1": 1.0, "delta2": 0.5, "delta3": 1.0,
        "kr": 2.0, "Kr": 2.0, "Kb": 10.0, "delta_r": 1.0,
        "u2_held": 2.0, "u3_held": 2.0,  # the held inducers of the m = 2, 3 variants
    }  # fmt: skip

    def inducers(self, u: np.ndarray) -> tuple[np.ndarray, ...]:
        """(u0, u1, u2, u3): the free inputs of ``u`` (..., m) and the held ones."""
        free = list(np.moveaxis(np.asarray(u, float), -1, 0))
        held = [np.full_like(free[0], self.params[f"u{j}_held"]) for j in range(len(free), 4)]
        return tuple(free + held)

    def rhs(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """dx/dt of the two loops and the shared reporter."""
        p = self.params
        x0, x1, x2, x3, x4, x5, x6, x7, x8 = np.moveaxis(x, -1, 0)
        u0, u1, u2, u3 = self.inducers(u)

        def module(a, b, y0, y1, y2, y3, s=""):
            return [
                p["k0" + s] * a / (1 + b / p["Kd4" + s]) - p["delta0"] * y0,
                p["k1" + s] * b / (1 + y0 / p["Kd1" + s]) - p["delta1"] * y1,
                p["k2" + s] * y1 + p["k3" + s] * a - p["delta2"] * y2,
                p["k4" + s] * b / (1 + y2 / p["Kd2" + s]) - p["delta3"] * y3,
            ]

        drive = x3 / (p["Kr"] + x3) + x7 / (p["Kr"] + x7)
        reporter = p["kr"] * drive / (1 + (x2 + x6) / p["Kb"]) - p["delta_r"] * x8
        return np.stack(
            [*module(u0, u1, x0, x1, x2, x3), *module(u2, u3, x4, x5, x6, x7, "b"), reporter],
            axis=-1,
        )


class DualIFFL3(DualIFFL):
    """`DualIFFL` with u3 held at ``u3_held``; m = 3."""

    name = "dual_iffl3"
    input_names = ("u0", "u1", "u2")


class DualIFFL2(DualIFFL):
    """`DualIFFL` with u2, u3 held at ``u2_held``, ``u3_held``; m = 2."""

    name = "dual_iffl2"
    input_names = ("u0", "u1")
