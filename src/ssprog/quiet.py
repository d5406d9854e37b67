"""Third-party output a job does not need: Lightning's duplicate log lines, a torch deprecation
that Lightning triggers, MLflow's per-download progress bars. The console apps call it first."""

from __future__ import annotations

import logging
import os
import warnings


def quiet_third_party() -> None:
    """Silence that output (idempotent). A user's own ``MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR``
    is kept."""
    logging.getLogger("lightning.pytorch").propagate = False  # it has its own handler
    warnings.filterwarnings("ignore", message=".*LeafSpec.*")
    # logging a pyfunc model downloads its input example: one progress bar per job otherwise
    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
