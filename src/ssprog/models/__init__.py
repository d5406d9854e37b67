"""Koopman models with control: the common lifted linear model and the estimators that fit it."""

from ssprog.models.koopman import KoopmanModel

__all__ = ["KoopmanModel"]
