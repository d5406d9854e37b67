"""What every training loop reports, Lightning's or the plain one: the validation metric that
picks the best epoch, and the error a diverged fit raises."""

from __future__ import annotations

#: the validation metric (mean relative multi-step error of whole trajectories) that decides
MONITOR = "val_multistep_rel_err"


class TrainingDiverged(RuntimeError):
    """The loss or the predictions became NaN / inf."""
