defaults:
  - adam_schema
  - _self_

_target_: torch.optim.Adam
_partial_: true
lr: 3e-3
weight_decay: 0.0
