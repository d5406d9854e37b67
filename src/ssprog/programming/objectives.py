"""Objectives on the steady state x_e: one state, a ratio of two states, or a target point."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence

import numpy as np
import torch

Array = np.ndarray | torch.Tensor


class Objective(ABC):
    """A scalar J(x_e) to maximise (``sense="max"``) or minimise (``sense="min"``)."""

    sense: str = "max"

    @abstractmethod
    def value(self, x: Array) -> Array:
        """J for steady states x (..., n), numpy or torch."""

    def loss(self, x: Array) -> Array:
        """The quantity to minimise: -J for maximisation, J for minimisation."""
        return -self.value(x) if self.sense == "max" else self.value(x)

    def scale(self, j: float) -> float:
        """What a difference of J near ``j`` is measured against (regret, interval width):
        ``|j|``, at least 1e-12."""
        return max(abs(float(j)), 1e-12)

    def regret(self, j_opt: float, j_star: float) -> float:
        """(J(u_opt) - J(u*)) / |J(u_opt)|, sign-adjusted so that 0 is optimal, > 0 worse."""
        gap = j_opt - j_star if self.sense == "max" else j_star - j_opt
        return float(gap / self.scale(j_opt))

    def describe(self) -> str:
        """A short human-readable form."""
        return f"{self.sense} {type(self).__name__}"


def _check_sense(sense: str) -> str:
    if sense not in ("max", "min"):
        raise ValueError(f"program.sense: must be 'max' or 'min', got {sense!r}")
    return sense


class TargetState(Objective):
    """J = x_e[index]: the paper's e_i^T x_e."""

    def __init__(self, index: int, sense: str = "max", name: str | None = None) -> None:
        self.index, self.sense, self.name = index, _check_sense(sense), name or f"x{index}"

    def value(self, x: Array) -> Array:
        return x[..., self.index]

    def describe(self) -> str:
        return f"{self.sense} {self.name}"


class Ratio(Objective):
    """J = x_e[num] / (x_e[den] + eps)."""

    def __init__(self, num: int, den: int, sense: str = "max", eps: float = 1e-6) -> None:
        self.num, self.den, self.sense, self.eps = num, den, _check_sense(sense), eps

    def value(self, x: Array) -> Array:
        return x[..., self.num] / (x[..., self.den] + self.eps)

    def describe(self) -> str:
        return f"{self.sense} x{self.num}/x{self.den}"


class TargetPoint(Objective):
    """J = sum_i w_i (x_e[i] - target_i)^2 over the given states, minimised."""

    def __init__(
        self,
        indices: Sequence[int],
        target: Sequence[float],
        weights: Sequence[float] | None = None,
    ) -> None:
        if len(indices) != len(target):
            raise ValueError("program.target_point: indices and values differ in length")
        self.indices, self.sense = list(indices), "min"
        self.target = np.asarray(target, float)
        self.weights = np.ones(len(indices)) if weights is None else np.asarray(weights, float)

    def value(self, x: Array) -> Array:
        sel = x[..., self.indices]
        if isinstance(x, torch.Tensor):
            t = torch.as_tensor(self.target, dtype=x.dtype)
            w = torch.as_tensor(self.weights, dtype=x.dtype)
            return ((sel - t) ** 2 * w).sum(-1)
        return ((sel - self.target) ** 2 * self.weights).sum(-1)

    def scale(self, j: float) -> float:
        """Distance objectives can have J = 0: the weighted squared target norm instead."""
        return max(float(np.sum(self.weights * self.target**2)), 1e-12)

    def regret(self, j_opt: float, j_star: float) -> float:
        """The excess squared distance, scaled by the squared target norm (`scale`)."""
        return float((j_star - j_opt) / self.scale(j_opt))

    def describe(self) -> str:
        return f"reach x[{self.indices}] = {self.target.tolist()}"
