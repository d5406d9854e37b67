"""The paper's incoherent feed-forward loop: 5 proteins driven by 2 inducers."""

from __future__ import annotations

import numpy as np

from ssprog.systems.base import System


class IFFL(System):
    """Feed-forward loop of the paper (its equation iffl), parameters named as printed."""

    name = "iffl"
    state_names = ("x0", "x1", "x2", "x3", "x4")
    input_names = ("u0", "u1")
    default_params = {
        "k0": 1.0, "k1": 1.0, "k2": 0.5, "k3": 0.5, "k4": 2.0, "k5": 1.0,
        "Kd1": 1.0, "Kd2": 1.0, "Kd3": 1.0, "Kd4": 5.0,
        "delta0": 0.5, "delta1": 1.0, "delta2": 0.5, "delta3": 1.0, "delta4": 1.0,
    }  # fmt: skip

    def rhs(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """dx/dt of the feed-forward loop."""
        p = self.params
        x0, x1, x2, x3, x4 = np.moveaxis(x, -1, 0)
        u0, u1 = np.moveaxis(u, -1, 0)
        return np.stack(
            [
                p["k0"] * u0 / (1 + u1 / p["Kd4"]) - p["delta0"] * x0,
                p["k1"] * u1 / (1 + x0 / p["Kd1"]) - p["delta1"] * x1,
                p["k2"] * x1 + p["k3"] * u0 - p["delta2"] * x2,
                p["k4"] * u1 / (1 + x2 / p["Kd2"]) - p["delta3"] * x3,
                p["k5"] * u0 / (1 + x3 / p["Kd3"]) - p["delta4"] * x4,
            ],
            axis=-1,
        )
