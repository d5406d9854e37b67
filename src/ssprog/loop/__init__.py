"""The design-test-learn loop (``ssprog-loop``), at the workflow edge: rounds of ensemble jobs
nested under one MLflow parent run, new experiments between rounds, resume, measured data."""

from ssprog.loop.run import run_loop

__all__ = ["run_loop"]
