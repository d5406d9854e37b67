"""Sweeps and search at the edge: a Hydra callback that nests a multirun's jobs under one MLflow
parent run, the sweep report (table, figures, best child; also ``ssprog-report``) and the Optuna
search (``ssprog-search``). Numerics never import this package."""
