defaults:
  - plateau_schema
  - _self_

_target_: torch.optim.lr_scheduler.ReduceLROnPlateau
_partial_: true
mode: min
factor: 0.5
patience: 10
