"""Controlled ODE systems: right-hand sides, dimensions, input boxes, names and parameters."""

from ssprog.systems.base import System
from ssprog.systems.combinatorial_promoter import (
    CombinatorialPromoter,
    CombinatorialPromoterPrinted,
)
from ssprog.systems.dual_iffl import DualIFFL, DualIFFL2, DualIFFL3
from ssprog.systems.iffl import IFFL

__all__ = [
    "System",
    "IFFL",
    "CombinatorialPromoter",
    "CombinatorialPromoterPrinted",
    "DualIFFL",
    "DualIFFL2",
    "DualIFFL3",
]
