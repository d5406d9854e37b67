"""ssprog: steady-state programming of controlled nonlinear systems with deep Koopman models."""

__version__ = "0.1.0"
