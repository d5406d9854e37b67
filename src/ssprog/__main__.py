"""``python -m ssprog`` runs the same Hydra app as the ``ssprog`` console script."""

from ssprog.cli import main

main()
