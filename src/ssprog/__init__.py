"""ssprog: steady-state programming of controlled nonlinear systems with deep Koopman models."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("ssprog")  # defined once, in pyproject.toml
except PackageNotFoundError:  # a source tree on sys.path without an install
    __version__ = "0+unknown"
