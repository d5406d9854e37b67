defaults:
  - cosine_schema
  - _self_

_target_: torch.optim.lr_scheduler.CosineAnnealingLR
_partial_: true
T_max: ${trainer.max_epochs}
eta_min: 0.0
