"""Point sets over an input box: the regular grid (m <= 2 by default) and a scrambled
Sobol design (m >= 3 by default) for the multistart starts and the true optimum's search."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

#: design choices: ``auto`` is ``grid`` for m <= `GRID_MAX_INPUTS`, ``sobol`` above
DESIGNS = ("auto", "grid", "sobol")
GRID_MAX_INPUTS = 2


def resolve_design(design: str, m: int) -> str:
    """``grid`` or ``sobol`` for ``design`` (one of `DESIGNS`) at m inputs."""
    if design not in DESIGNS:
        raise ValueError(f"design: must be one of {list(DESIGNS)}, got {design!r}")
    if design == "auto":
        return "grid" if m <= GRID_MAX_INPUTS else "sobol"
    return design


def grid_points(bounds: Sequence[tuple[float, float]], n: int) -> np.ndarray:
    """A regular n^m grid over the box, corners included, shape (n^m, m)."""
    axes = [np.linspace(lo, hi, n) for lo, hi in bounds]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(bounds))


def is_power_of_two(n: int) -> bool:
    """Whether ``n`` is 1, 2, 4, 8, ..."""
    return n >= 1 and (n & (n - 1)) == 0


def sobol_points(bounds: Sequence[tuple[float, float]], n: int, seed: int) -> np.ndarray:
    """The first ``n`` (a power of two) points of a Sobol sequence scrambled with ``seed``,
    scaled to the box, shape (n, m)."""
    if not is_power_of_two(n):
        raise ValueError(f"a Sobol design needs a power of two points, got {n}")
    from scipy.stats import qmc  # here: scipy.stats takes ~0.4 s to import, grids never need it

    lo, hi = np.array(bounds, float).T
    pts = qmc.Sobol(len(lo), scramble=True, seed=seed).random_base2(int(n).bit_length() - 1)
    return lo + pts * (hi - lo)  # qmc.scale refuses degenerate (fixed) inputs, lo == hi


@dataclass(frozen=True)
class Sampling:
    """Where a search's first points come from: ``design`` (one of `DESIGNS`), the Sobol
    design's size ``n_sobol`` (a power of two) and its scrambling ``seed``; the grid's size
    is the caller's ``n_grid``."""

    design: str = "grid"
    n_sobol: int = 1024
    seed: int = 0

    def points(self, bounds: Sequence[tuple[float, float]], n_grid: int) -> np.ndarray:
        """The ``n_grid``^m grid or the ``n_sobol`` Sobol points over the box."""
        if resolve_design(self.design, len(bounds)) == "grid":
            return grid_points(bounds, n_grid)
        return sobol_points(bounds, self.n_sobol, self.seed)
