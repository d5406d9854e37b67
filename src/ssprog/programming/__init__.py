"""Steady-state programming: equilibrium maps of Koopman models, objectives, multistart SLSQP."""

from ssprog.programming.objectives import Objective, Ratio, TargetPoint, TargetState
from ssprog.programming.solve import ProgramResult, solve_program
from ssprog.programming.steady_state import (
    AssumptionViolation,
    SteadyStateMap,
    check_assumption2,
)

__all__ = [
    "AssumptionViolation",
    "Objective",
    "ProgramResult",
    "Ratio",
    "SteadyStateMap",
    "TargetPoint",
    "TargetState",
    "check_assumption2",
    "solve_program",
]
