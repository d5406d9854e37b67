"""Structured-config schemas and validation for the Hydra config tree in ``conf/``."""
