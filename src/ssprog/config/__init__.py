"""Structured-config schemas and validation for the Hydra config tree in ``conf/``.

Importing this package registers the schemas with Hydra's ConfigStore (the yaml files extend
them), so that every app or helper that composes the tree can do so."""

from ssprog.config.schema import register

register()
